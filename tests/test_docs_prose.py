"""Every measured number in the docs' prose comes from a committed results file: it is written as a
value span (``uavbls.report.values``) that renders it from its source, or it sits in a generated
block. A page must equal its own rendering, so a number changed by hand, or a result that moved,
fails here; and no measured number may stand in the prose outside those, bar the documented
exceptions below. The generated blocks are checked elsewhere, against what renders them:
tests/test_results_docs.py re-renders the study blocks from the store, and tests/test_shortfall.py
checks the shortfall tables of docs/algorithms.md against their JSON."""

from __future__ import annotations

import hashlib
import json
import re

import pytest
from conftest import REPO

from uavbls.report import stats
from uavbls.report.values import SOURCE_NAME, SPAN, render_values

PAGES = ["README.md", *sorted(str(p.relative_to(REPO)) for p in (REPO / "docs").glob("*.md"))]

# What is not prose: generated blocks (any renderer's), value spans and source names, code fences
# and code spans, link targets. Each is blanked to spaces, so what is left keeps its lines.
GENERATED = re.compile(r"<!-- generated.*?<!-- end generated -->", re.S)
NOT_PROSE = [
    GENERATED,
    SPAN,
    SOURCE_NAME,
    re.compile(r"```.*?```", re.S),
    re.compile(r"`[^`\n]*`"),
    re.compile(r"\]\([^)]*\)"),
]

# A measured number has a sign, decimals, thousands groups or a percent sign (+246.4, −6.5, 0.60,
# 1 792 000, 89 %); a bare integer is a count, a seed or a setting (the rule of
# tests/test_results_docs.py, whose syntax the pages use: U+2212 or - for minus, a space for
# thousands). A section reference (§3.4) is not one.
GROUP = "[ \u00a0\u2009\u202f_]"
NUMBER = re.compile(rf"(?<![\w.§])([+−-]?)(\d{{1,3}}(?:{GROUP}\d{{3}})+|\d+)(\.\d+)?(?!\w|\.\d)(\s?%)?")
HEADING = re.compile(r"^#{1,6} .*$", re.M)

# Sections whose numbers are not measurements of this project but the paper's or the literature's
# parameters (the config's defaults), quoted from the source they name, or what the model's formulas
# give with them: (page, heading) → why, and the count and hash of those numbers as written
# (`fingerprint`), so that changing one fails here: check it against its source, then re-pin.
NOT_MEASURED: dict[tuple[str, str], tuple[str, int, str]] = {
    ("docs/model.md", "### `uav` (`UavConfig`, C3–C5 and propulsion)"): (
        "UavConfig's defaults (uavbls/envs/config.py): Zeng et al.'s Table I rotor constants, as shared/reference/parameters.md lists them, and the powers derived from them (P0, Pi, v0, hover, minimum and 20 m/s power: tests/test_physics.py)",
        16,
        "1e19d7ae40ff",
    ),
    ("docs/model.md", "### `wpt` (`WptConfig`, eqs. 1–2)"): (
        "WptConfig's defaults (uavbls/envs/config.py; carrier, sensitivity, saturation and the efficiency fit of shared/reference/parameters.md) and what eqs. 1–2 give with them: λ, D_max, the received power, η and harvest at 50 m (tests/test_physics.py, tests/test_env.py)",
        20,
        "b4327ce8b3c6",
    ),
    ("docs/model.md", "### `channel` (`ChannelConfig`, eqs. 3–6 and C6)"): (
        "ChannelConfig's defaults (uavbls/envs/config.py): Al-Hourani's urban S-curve and the κ, β0, α, σ² of shared/reference/parameters.md, and the SNR and rate right below the UAV that eq. 6 gives with them",
        13,
        "d3a229423b02",
    ),
    ("docs/model.md", "## 3.2 Why the power control is near bang-bang"): (
        "computed from the defaults, not measured: the harvest threshold P_min (4π d)²/λ² and one sensor's harvest, rate and reward terms at four powers (tests/reference_model.py), and the parameters behind them",
        22,
        "dfb983d0b7d7",
    ),
    ("docs/algorithms.md", "## Training regimes (`regime=parallel | per_frame`)"): (
        "the massively parallel literature's settings (FastTD3, FastSAC, PQL, Isaac-Gym PPO: envs, batch, τ, γ, α₀, noise ranges, FastSAC's arXiv number), quoted from the sources the table names; the section's own measurements are value spans and its config values code spans",
        12,
        "3de6cd7ce503",
    ),
    ("docs/algorithms.md", "## Hyperparameters and their sources"): (
        "the MuJoCo settings' warm-up (10⁴ to 2.5 × 10⁴ frames), quoted from the sources the table names; the schema defaults are code spans (uavbls/algos/*.py) and the update timings value spans",
        1,
        "b8736b999909",
    ),
}

# Sections that still hold hand-typed numbers no value span sources yet: a debt, not an exception,
# and none is left (issue [LAYERS] item 5 paid it off). A page may still be pinned here for a while:
# (page, heading) → the count and a hash of its measured numbers as written (`fingerprint`), so
# changing, adding or dropping one fails here too; convert the section to value spans (or drop the
# claims it cannot source) and delete its entry. (The paper's and the config's parameters go in
# code spans or NOT_MEASURED, not here.)
NOT_YET_SOURCED: dict[tuple[str, str], tuple[int, str]] = {}


def blank(match: re.Match) -> str:
    return re.sub(r"[^\n]", " ", match[0])


def prose_of(text: str) -> str:
    for pattern in NOT_PROSE:
        text = pattern.sub(blank, text)
    # a heading's own section number (### 3.4 Reward) is not a measurement
    return re.sub(r"(?m)^(#{1,6} )(\d+(?:\.\d+)*\.?)(?= )", lambda m: m[1] + " " * len(m[2]), text)


def measured_numbers(text: str) -> list[tuple[str, str]]:
    """(section heading, number as written) of every measured number in the prose of ``text``."""
    prose = prose_of(text)  # blanking keeps every offset: a heading reads as the page writes it
    headings = [(m.start(), text[m.start() : m.end()]) for m in HEADING.finditer(prose)]
    found = []
    for match in NUMBER.finditer(prose):
        sign, whole, fraction, percent = match.groups()
        if sign or fraction or re.search(GROUP, whole) or percent:
            section = next((h for at, h in reversed(headings) if at < match.start()), "")
            found.append((section, match[0].strip()))
    return found


def fingerprint(numbers: list[str]) -> str:
    return hashlib.sha256("\n".join(numbers).encode()).hexdigest()[:12]


def unsourced(page: str, text: str) -> list[tuple[str, str]]:
    """The measured numbers of ``text`` outside spans and blocks that no entry above accounts for;
    a NOT_YET_SOURCED section whose numbers differ from its pin counts whole."""
    by_section: dict[str, list[str]] = {}
    for section, number in measured_numbers(text):
        by_section.setdefault(section, []).append(number)
    missing = []
    for section, numbers in by_section.items():
        if (page, section) in NOT_MEASURED:
            _, count, digest = NOT_MEASURED[(page, section)]
            if (len(numbers), fingerprint(numbers)) == (count, digest):
                continue
            missing += [
                (section, f"{n} (a parameter section whose numbers changed: check, then re-pin)") for n in numbers
            ]
            continue
        pin = NOT_YET_SOURCED.get((page, section))
        if pin is not None and pin == (len(numbers), fingerprint(numbers)):
            continue
        missing += [(section, n) for n in numbers]
    return missing


@pytest.mark.parametrize("page", PAGES)
def test_every_value_span_renders_what_the_page_shows(page):
    text = (REPO / page).read_text()
    assert render_values(text, REPO) == text, (
        f"{page}: a value span shows another number than its source renders "
        "(render it with uavbls.report.values.render_values)"
    )


@pytest.mark.parametrize("page", PAGES)
def test_no_measured_number_in_the_prose_is_typed_by_hand(page):
    text = (REPO / page).read_text()
    assert not (missing := unsourced(page, text)), (
        f"{page}: measured numbers in the prose that no value span or generated block renders: {missing}"
    )


def test_the_interval_reduction_is_the_transfer_study_s_interval():
    """``ci_low`` / ``ci_high`` over a cell's seeds give the interval that the transfer study's own
    report prints for that cell (experiments.transfer_study.interval, a separate code path)."""
    # imported here: the study module pulls in torch and the training stack (seconds), which no
    # other test of this file needs
    from experiments.transfer_study import interval

    path = "experiments/results/transfer_study.json"
    rows = json.loads((REPO / path).read_text())["rows"]
    cell = ("tokens_n20", 20, 400.0)
    index = [i for i, r in enumerate(rows) if (r["trained"], r["eval_n"], r["area_m"]) == cell]
    assert len(index) == 2  # the two seeds, in the file's order (the order interval() sees them in)

    def gathered(key: str) -> str:
        return " & ".join(f"{'' if k else path}#rows.{i}.{key}" for k, i in enumerate(index))

    episodes = gathered("per_episode")
    page = (
        f"<!-- value mean:{gathered('policy')} {{:+.1f}} -->?<!-- /value --> "
        f"[<!-- value ci_low:{episodes} {{:+.1f}} -->?<!-- /value -->, "
        f"<!-- value ci_high:{episodes} {{:+.1f}} -->?<!-- /value -->]"
    )
    rendered = SPAN.sub(lambda m: m["text"], render_values(page, REPO)).replace("−", "-")
    assert rendered == interval([rows[i] for i in index])


def test_the_exceptions_are_all_still_needed():
    """An entry whose section has no hand-typed number left (or that no longer exists) goes."""
    sections = {(page, s) for page in PAGES for s, _ in measured_numbers((REPO / page).read_text())}
    assert set(NOT_MEASURED) <= sections and set(NOT_YET_SOURCED) <= sections


# ---------------------------------------------------------------- the checks catch a change
def spanned_page() -> tuple[str, str]:
    for page in PAGES:
        text = (REPO / page).read_text()
        if SPAN.search(text):
            return page, text
    raise AssertionError("no page holds a value span")


def test_a_spanned_number_changed_by_hand_fails():
    _, text = spanned_page()
    span = SPAN.search(text)
    digit = re.search(r"\d", span["text"])
    changed = str((int(digit[0]) + 1) % 10)
    edited_span = span[0].replace(span["text"], span["text"][: digit.start()] + changed + span["text"][digit.end() :])
    edited = text[: span.start()] + edited_span + text[span.end() :]
    assert edited != text and render_values(edited, REPO) == text != edited


def test_a_measured_number_typed_into_the_prose_fails():
    page, text = spanned_page()
    assert unsourced(page, text) == []
    paragraph = re.search(r"\n\n([A-Z][^\n`<|#]+)\n", text)
    for invented in ("+123.4", "−5.5", "42 %", "1 234 567", "0.25"):
        edited = text[: paragraph.end(1)] + f" It scores {invented}." + text[paragraph.end(1) :]
        assert [number for _, number in unsourced(page, edited)] == [invented]
    counted = text[: paragraph.end(1)] + " Seeds 0 to 4, 32 episodes." + text[paragraph.end(1) :]
    assert unsourced(page, counted) == []  # counts, seeds and settings are not measurements


def test_a_span_whose_source_is_missing_names_it(tmp_path):
    (tmp_path / "r.json").write_text('{"a": {"b.c": [1.5, null, 3.0]}, "n": "x"}')
    with pytest.raises(ValueError, match=r"nope\.json#a"):
        render_values("<!-- value nope.json#a {:.1f} -->1.0<!-- /value -->", tmp_path)
    with pytest.raises(ValueError, match=r"r\.json#a\.z: no key 'z'"):
        render_values("<!-- value r.json#a.z {:.1f} -->1.0<!-- /value -->", tmp_path)
    with pytest.raises(ValueError, match="not a number"):
        render_values("<!-- value r.json#n {:.1f} -->1.0<!-- /value -->", tmp_path)


def test_the_span_grammar(tmp_path):
    (tmp_path / "r.json").write_text(
        '{"a": {"b.c": [1.5, null, 3.0, 4.0]}, "m": 0.6912, "f": 1792000, "neg": -6.54, "x y": 2}'
    )

    def render(spec: str) -> str:
        page = f"<!-- source R = r.json -->\n<!-- value {spec} -->?<!-- /value -->"
        return SPAN.search(render_values(page, tmp_path))["text"]

    assert render("R#neg {:+.1f}") == "−6.5"
    assert render("r.json#m *100 {:.0f} %") == "69 %"
    assert render("R#f {:,.0f} frames") == "1 792 000 frames"
    assert render(r"R#a.b\.c.0 {:.2f}") == "1.50"
    assert render(r"R#a.b\.c.-1 {:.0f}") == "4"
    assert render(r"R#x\ y {:.0f}") == "2"
    assert render(r"mean:R#a.b\.c {:.3f}") == "2.833"
    assert render(r"median:R#a.b\.c {:.1f}") == "3.5"  # the null counts as +∞
    assert render(r"count:R#a.b\.c {:.0f}") == "3"
    assert render(r"len:R#a.b\.c {:.0f}") == "4"
    assert render(r"min:R#a.b\.c {:.1f}") == "1.5" and render(r"max:R#a.b\.c {:.1f}") == "4.0"
    assert render("R#m - #neg {:+.2f}") == "+7.23"
    assert render("R#m / #f *1e6 {:.3f}") == "0.386"
    (tmp_path / "s.json").write_text('{"v": [null, null, 5]}')
    assert render("median:s.json#v {:,.0f}") == "∞"


def test_gathering_terms_and_the_interval_reductions(tmp_path):
    (tmp_path / "r.json").write_text(
        '{"rows": [{"e": [1.0, 2.0, 3.0], "m": 2.0}, {"e": [5.0, 7.0, 6.0], "m": 6.0}], "x": [1.0, null]}'
    )

    def render(spec: str) -> str:
        return SPAN.search(render_values(f"<!-- value {spec} -->?<!-- /value -->", tmp_path))["text"]

    assert render("mean:r.json#rows.0.m & #rows.1.m {:.1f}") == "4.0"
    assert render("len:r.json#rows.0.e & #rows.1.e & #rows.0.e {:.0f}") == "3"
    both = "r.json#rows.0.e & #rows.1.e"
    ci = stats.hierarchical_bootstrap_ci([[1.0, 2.0, 3.0], [5.0, 7.0, 6.0]], confidence=0.95, n_boot=2000, rng=0)
    assert (
        render(f"ci_low:{both} {{:.4f}}") == f"{ci.low:.4f}" and render(f"ci_high:{both} {{:.4f}}") == f"{ci.high:.4f}"
    )
    one = stats.hierarchical_bootstrap_ci([[1.0, 2.0, 3.0]], confidence=0.95, n_boot=2000, rng=0)
    assert render("ci_low:r.json#rows.0.e {:.4f}") == f"{one.low:.4f}"  # a flat list is one run
    for spec, error in [
        (f"mean:{both} {{:.1f}}", "needs a list of numbers"),
        ("ci_low:r.json#x {:.1f}", "no null"),
        ("ci_low:r.json#rows.0.e & #rows.1.m {:.1f}", "not a mix"),
        ("r.json#rows.0.m & #rows.1.m {:.1f}", "must REDUCE"),
        ("mean:r.json#rows.0.m & mean:#rows.1.e {:.1f}", "only the first term"),
        ("r.json#rows.0.m & #rows.1.m - #rows.0.m {:.1f}", "expected TERM"),
    ]:
        with pytest.raises(ValueError, match=error):
            render(spec)


def test_a_changed_parameter_in_a_parameter_section_fails():
    """Sections of the paper's parameters are not rendered from results, but they are pinned: a
    number changed there by hand is caught as surely as a spanned one."""
    (page, section), _ = next(iter(NOT_MEASURED.items()))
    text = (REPO / page).read_text()
    assert not unsourced(page, text)
    numbers = [n for s, n in measured_numbers(text) if s == section]
    start = text.index(section)
    at = text.index(numbers[0], start)
    changed = (
        text[:at]
        + numbers[0].replace(numbers[0][-1], "7" if numbers[0][-1] != "7" else "8", 1)
        + text[at + len(numbers[0]) :]
    )
    assert unsourced(page, changed)
