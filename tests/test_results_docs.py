"""The docs cannot drift from the results store: the generated blocks of the README,
docs/results.md and docs/algorithms.md, emptied, are rendered again from the committed records and
must come out identical, and every measured number in the prose around them must be one that a
results file renders."""

from __future__ import annotations

import functools
import json
import re

import numpy as np
import pytest
from conftest import REPO

from uavbls.report.docs import DOC_BLOCK, render_docs
from uavbls.report.study_report import cached_report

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
FIGURES = {
    "docs/figures/fig2_converged_paper": PAPER,
    "docs/figures/fig2_converged_rich": RICH,
    "docs/figures/held_out_n40": "profile=held_out",
}


@pytest.mark.slow
@pytest.mark.parametrize("folder", list(FIGURES))
def test_the_committed_figures_are_drawn_from_the_store(folder):
    """A figure drawn part-way may lag the store by the runs landed since (its title says how many
    it holds), but every run it draws is a stored record, and a policy whose runs are all drawn has
    the store's statistics exactly (each policy's bootstrap has a stream of its own)."""
    cfg, result = cached_report(FIGURES[folder].split(), REPORTS)
    drawn = json.loads((REPO / folder / "results.json").read_text())
    assert drawn["config"]["observation"] == cfg.observation and drawn["config"]["seeds"] == cfg.seeds
    stored = {p.id: p for p in result["policies"]}
    assert set(drawn["policies"]) == set(stored), "the figure and the store hold other policies"
    complete = set()
    for policy_id, policy in drawn["policies"].items():
        now = stored[policy_id]
        assert set(policy["seeds"]) <= set(now.seeds), f"{policy_id}: drawn runs that the store does not hold"
        if now.kind == "learning":  # what the figure lacks, its title counts as pending
            waiting = {
                int(name.rsplit("_s", 1)[1]) for name in drawn["pending"] if name.rsplit("_s", 1)[0] == policy_id
            }
            assert set(policy["seeds"]) | waiting == set(cfg.seeds), f"{policy_id}: runs neither drawn nor pending"
        for seed, mean in zip(policy["seeds"], policy["per_run_mean"]["episode_reward"], strict=True):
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
# A number in running text is a measured one when it has a sign, decimals, thousands groups or a
# percent sign (+246.4, 0.60, 1 792 000, 89 %); a bare integer is a count, a seed or a setting.
# The unit after it says which results it may quote: kJ and Mbit the stored runs' energy and data.
GROUP = "[ \u00a0\u2009\u202f_]"  # the thousands separators the docs and the YAML use
NUMBER = re.compile(rf"(?<![\w.])([+−-]?)(\d{{1,3}}(?:{GROUP}\d{{3}})+|\d+)(\.\d+)?(?!\w|\.\d)(?:\s?(%|kJ\b|Mbit\b))?")
# Code, commands and link targets are not claims.
NOT_PROSE = re.compile(r"```.*?```|`[^`\n]*`|\]\([^)]*\)", re.S)
PROSE_PAGES = ["README.md", "docs/results.md"]
UNITS = ("", "%", "kJ", "Mbit")


def numbers(text: str):
    """(as written, value, decimals, signed?, unit, measured?) of every number in ``text``."""
    for match in NUMBER.finditer(text):
        sign, whole, fraction, unit = match.groups()
        digits = re.sub(GROUP, "", whole)
        value = float(digits + (fraction or "")) * (-1 if sign in ("-", "−") else 1)
        decimals = len(fraction) - 1 if fraction else 0
        measured = bool(sign or fraction or digits != whole or unit == "%")
        yield match[0], value, decimals, bool(sign), unit or "", measured


@functools.cache  # the committed files, read once per test process
def rendered_numbers() -> dict[str, np.ndarray]:
    """Per unit, every number a results file holds for the prose to quote: the generated blocks of
    every page (kJ and Mbit only where written so), each stored run's held-out
    reward, fairness, frames and updates, its energy in kJ and data in Mbit, the committed runs' eval
    summaries, and the study profiles' settings."""
    pools: dict[str, list[float]] = {unit: [] for unit in UNITS}
    for page in BLOCKS:
        for block in DOC_BLOCK.finditer((REPO / page).read_text()):
            for _, value, _, _, unit, _ in numbers(block["body"]):
                # a table's cells carry their unit in its header: any cell is a plain number or a share
                for pool in {"", "%", unit}:
                    pools[pool].append(value)
    summaries = [
        *(REPO / "experiments/results/store").rglob("*.json"),
        *(REPO / "docs/figures").rglob("eval_summary.json"),
    ]
    for path in summaries:
        record = json.loads(path.read_text())
        metrics = record.get("held_out", record).get("metrics", {})
        pools[""] += [metrics[key] for key in ("eval/episode_reward", "eval/fairness") if key in metrics]
        pools[""] += [record[key] for key in ("frames", "updates") if isinstance(record.get(key), (int, float))]
        if "eval/energy_J" in metrics:
            pools["kJ"].append(metrics["eval/energy_J"] / 1e3)
        if "eval/data_bits" in metrics:
            pools["Mbit"].append(metrics["eval/data_bits"] / 1e6)
    for path in (REPO / "conf/fig2").rglob("*.yaml"):
        pools[""] += [value for _, value, *_ in numbers(path.read_text())]
    return {unit: np.asarray(values, dtype=float) for unit, values in pools.items()}


def unsourced(prose: str, sources: dict[str, np.ndarray]) -> list[str]:
    """The measured numbers of ``prose`` that, to their printed precision, are none of ``sources``
    in their unit; an unsigned number is a size (a gap, a spread) and may quote a negative one."""
    missing = []
    for written, value, decimals, signed, unit, measured in numbers(NOT_PROSE.sub(" ", prose)):
        pool = sources.get(unit, np.empty(0))
        if measured and not (np.abs((pool if signed else np.abs(pool)) - value) <= 0.5 * 10.0**-decimals + 1e-9).any():
            missing.append(written)
    return missing


@pytest.mark.parametrize("page", PROSE_PAGES)
def test_every_measured_number_in_the_prose_is_one_a_results_file_renders(page):
    """The tables cannot drift (above); this holds the sentences around them to the same. A quoted
    interval that a new record moved, or a figure typed from memory, fails here."""
    prose = DOC_BLOCK.sub(" ", (REPO / page).read_text())
    assert not (missing := unsourced(prose, rendered_numbers())), (
        f"{page}: numbers in the prose that no results file renders: {missing}"
    )


def test_the_prose_check_tells_a_quoted_number_from_an_invented_one():
    found = [
        (text, unit) for text, _, _, _, unit, _ in numbers("+246.4 and −1.5 kJ, 0.6, 1\u202f792\u202f000, 69 %, 7")
    ]
    assert found == [
        ("+246.4", ""),
        ("−1.5 kJ", "kJ"),
        ("0.6", ""),
        ("1\u202f792\u202f000", ""),
        ("69 %", "%"),
        ("7", ""),
    ]
    sources = {"": np.array([246.43, -12.0]), "%": np.array([69.0]), "kJ": np.array([27.53])}
    prose = "+246.4, 69 %, 12.0 apart and 27.5 kJ in 7 runs; `+111.11` is code; +987.65, 70 %, 246.4 kJ, −246.4."
    assert unsourced(prose, sources) == ["+987.65", "70 %", "246.4 kJ", "−246.4"]
    assert unsourced("SAC-PP spends 27.53 kJ, +987.65 or 246.4 kJ", rendered_numbers()) == ["+987.65", "246.4 kJ"]
