"""The docs cannot drift from the results store: the generated blocks of the README,
docs/results.md and docs/algorithms.md, emptied, are rendered again from the committed records and
must come out identical (the numbers in the prose around them: tests/test_docs_prose.py)."""

from __future__ import annotations

import json

import pytest
from conftest import REPO

from uavbls.report.docs import DOC_BLOCK, render_docs
from uavbls.report.study_report import cached_report

PAPER, RICH = "profile=converged observation=paper", "profile=converged observation=rich"
BLOCKS = {
    "README.md": [("headline", "profile=readme")],
    "docs/results.md": [(None, PAPER), (None, RICH), ("states", RICH)],
    "docs/algorithms.md": [
        ("headline", "profile=readme_n40"),
        ("headline", "profile=readme_area600"),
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
