"""The docs cannot drift from the results store: the generated blocks of docs/results.md and
docs/algorithms.md, emptied, are rendered again from the committed records and must come out
identical."""

from __future__ import annotations

import sys

import pytest
from conftest import REPO

sys.path.insert(0, str(REPO))
from experiments.paper_fig2 import DOC_BLOCK, render_docs


@pytest.mark.parametrize("page", ["results.md", "algorithms.md"])
def test_generated_blocks_are_rendered_from_the_store_exactly(page):
    text = (REPO / "docs" / page).read_text()
    blocks = [m["overrides"] for m in DOC_BLOCK.finditer(text)]
    assert blocks == ["profile=converged observation=paper", "profile=converged observation=rich"]
    emptied = DOC_BLOCK.sub(lambda m: m[1] + m[5], text)  # nothing of today's tables is left to copy
    assert emptied != text
    assert render_docs(emptied) == text, (
        f"docs/{page} differs from what the store renders: run python -m experiments.paper_fig2 "
        f"profile=converged observation=paper report_only=true docs=docs/{page} (and observation=rich)"
    )
