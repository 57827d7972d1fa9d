"""The docs cannot drift from the results store: the generated blocks of the README,
docs/results.md and docs/algorithms.md, emptied, are rendered again from the committed records and
must come out identical."""

from __future__ import annotations

import sys

import pytest
from conftest import REPO

sys.path.insert(0, str(REPO))
from experiments.paper_fig2 import DOC_BLOCK, render_docs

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
