"""The docs cannot drift from the results store: the generated blocks of the README,
docs/results.md and docs/algorithms.md, emptied, are rendered again from the committed records and
must come out identical, and every measured number in the prose around them must be one that a
results file renders."""

from __future__ import annotations

import json
import re
import sys

import numpy as np
import pytest
from conftest import REPO

sys.path.insert(0, str(REPO))
from experiments.paper_fig2 import DOC_BLOCK, compose_fig2, render_docs, store_report

PAPER, RICH = "profile=converged observation=paper", "profile=converged observation=rich"
BLOCKS = {
    "README.md": [("headline", "profile=readme")],
    "docs/results.md": [(None, PAPER), (None, RICH), ("states", RICH)],
    "docs/algorithms.md": [
        ("planner", "profile=readme"),
        ("planner", PAPER),
        ("planner", RICH),
        ("planner", f"{RICH} algorithms=[ppo,ppo_sb3_schedule]"),
        ("planner", "profile=held_out"),
        ("planner", f"{RICH} algorithms=[sac_pp,sac_pp_tour]"),
    ],
}


# The pages share each study's analysis (one store, read once per worker): one worker renders them.
pytestmark = pytest.mark.xdist_group("results_docs")
REPORTS: dict = {}


@pytest.mark.slow
@pytest.mark.parametrize("page", list(BLOCKS))
def test_generated_blocks_are_rendered_from_the_store_exactly(page):
    text = (REPO / page).read_text()
    assert [(m["view"], m["overrides"]) for m in DOC_BLOCK.finditer(text)] == BLOCKS[page]
    emptied = DOC_BLOCK.sub(lambda m: m[1] + m[5], text)  # nothing of today's tables is left to copy
    assert emptied != text
    assert render_docs(emptied, REPORTS) == text, (
        f"{page} differs from what the store renders: run python -m experiments.paper_fig2 "
        f"<the block's overrides> report_only=true docs={page} for each block"
    )


# ---------------------------------------------------------------- the committed figures
# Each folder is what the docs' redraw command writes (docs/results.md, "How a study runs").
FIGURES = {"docs/figures/fig2_converged_paper": PAPER, "docs/figures/fig2_converged_rich": RICH}


@pytest.mark.slow
@pytest.mark.parametrize("folder", list(FIGURES))
def test_the_committed_figures_are_drawn_from_the_store(folder):
    """A figure drawn part-way may lag the store by the runs landed since (its title says how many
    it holds), but every run it draws is a stored record, and a policy whose runs are all drawn has
    the store's statistics exactly (each policy's bootstrap has a stream of its own)."""
    overrides = FIGURES[folder]
    if overrides not in REPORTS:
        cfg = compose_fig2(overrides.split())
        REPORTS[overrides] = (cfg, store_report(cfg, overrides))
    cfg, result = REPORTS[overrides]
    drawn = json.loads((REPO / folder / "results.json").read_text())
    assert drawn["config"]["observation"] == cfg.observation and drawn["config"]["seeds"] == cfg.seeds
    stored = {p.id: p for p in result["policies"]}
    complete = set()
    for policy_id, policy in drawn["policies"].items():
        now = stored[policy_id]
        assert set(policy["seeds"]) <= set(now.seeds), f"{policy_id}: drawn runs that the store does not hold"
        for seed, mean in zip(policy["seeds"], policy["per_run_mean"]["episode_reward"]):
            assert mean == pytest.approx(now.scores["episode_reward"][now.seeds.index(seed)].mean(), abs=1e-9)
        if policy["seeds"] == now.seeds:
            complete.add(policy_id)
            assert drawn["means"][policy_id] == result["stats"]["means"][policy_id]
            assert drawn["iqm"][policy_id] == result["stats"]["iqm"][policy_id]
    for policy_id, interval in drawn["probability_of_improvement"].items():
        if {policy_id, cfg.reference} <= complete:
            assert interval == result["stats"]["probability_of_improvement"][policy_id]
    assert cfg.reference in complete


# ---------------------------------------------------------------- the prose's numbers
# A number in running text is a measured one when it has a sign, decimals or thousands groups
# (+246.4, 0.60, 1 792 000); a bare small integer is a count, a seed or a setting.
NUMBER = re.compile(r"(?<![\w.])([+−-]?)(\d{1,3}(?:[  _]\d{3})+|\d+)(\.\d+)?(?!\w)")
# Code, commands and link targets are not claims.
NOT_PROSE = re.compile(r"```.*?```|`[^`\n]*`|\]\([^)]*\)", re.S)
PROSE_PAGES = ["README.md", "docs/results.md"]


def numbers(text: str):
    """(as written, value, decimals, measured?) of every number in ``text``."""
    for match in NUMBER.finditer(text):
        sign, whole, fraction = match.groups()
        value = float(re.sub(r"[  _]", "", whole) + (fraction or ""))
        grouped = whole != re.sub(r"[  _]", "", whole)
        decimals = len(fraction) - 1 if fraction else 0
        yield match[0], -value if sign in ("-", "−") and sign else value, decimals, bool(sign or fraction or grouped)


def rendered_numbers() -> np.ndarray:
    """Every number a results file holds for the prose to quote: the generated blocks of every page,
    each stored run's held-out means (in the units the tables use), frames and updates, the committed
    runs' eval summaries, and the study profiles' settings."""
    values: list[float] = []
    for page in BLOCKS:
        for block in DOC_BLOCK.finditer((REPO / page).read_text()):
            values += [value for _, value, _, _ in numbers(block["body"])]
    summaries = [
        *(REPO / "experiments/results/store").rglob("*.json"),
        *(REPO / "docs/figures").rglob("eval_summary.json"),
    ]
    for path in summaries:
        record = json.loads(path.read_text())
        metrics = record.get("held_out", record).get("metrics", {})
        for key, value in metrics.items():
            if isinstance(value, (int, float)) and not key.endswith("_std"):
                values += [value, value / 1e6, value / 1e3]  # as is, in Mbit, in kJ
        values += [record[key] for key in ("frames", "updates") if isinstance(record.get(key), (int, float))]
    for path in (REPO / "conf/fig2").rglob("*.yaml"):
        values += [value for _, value, _, _ in numbers(path.read_text())]
    return np.asarray(values, dtype=float)


def unsourced(prose: str, sources: np.ndarray) -> list[str]:
    """The measured numbers of ``prose`` that, to their printed precision, are none of ``sources``
    (nor one of them as a percentage, nor its size: a gap is written as a positive amount)."""
    candidates = np.concatenate([sources, 100 * sources, -sources])
    return [
        written
        for written, value, decimals, measured in numbers(NOT_PROSE.sub(" ", prose))
        if measured and not (np.abs(candidates - value) <= 0.5 * 10.0**-decimals + 1e-9).any()
    ]


@pytest.mark.parametrize("page", PROSE_PAGES)
def test_every_measured_number_in_the_prose_is_one_a_results_file_renders(page):
    """The tables cannot drift (above); this holds the sentences around them to the same. A quoted
    interval that a new record moved, or a figure typed from memory, fails here."""
    prose = DOC_BLOCK.sub(" ", (REPO / page).read_text())
    assert not (missing := unsourced(prose, rendered_numbers())), (
        f"{page}: numbers in the prose that no results file renders: {missing}"
    )


def test_the_prose_check_tells_a_quoted_number_from_an_invented_one():
    written = [text for text, *_ in numbers("+246.4 and −1.5, 0.6, 1 792 000 frames, 262_144, 7 runs")]
    assert written == ["+246.4", "−1.5", "0.6", "1 792 000", "262_144", "7"]
    # SAC-PP's mean on the paper's state is 246.43 in docs/results.md's table; 987.65 is no result.
    prose = "SAC-PP scores +246.4, or 69 %, in 7 runs; `+111.11` is code; it once scored +987.65."
    assert unsourced(prose, np.array([246.43, 0.69])) == ["+987.65"]
    assert unsourced(prose, rendered_numbers()) == ["+987.65"]
