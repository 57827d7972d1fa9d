"""docs/results.md cannot drift from the results store: its generated blocks, emptied, are
rendered again from the committed records and must come out identical."""

from __future__ import annotations

import sys

from conftest import REPO

sys.path.insert(0, str(REPO))
from experiments.paper_fig2 import DOC_BLOCK, render_docs


def test_results_md_is_rendered_from_the_store_exactly():
    text = (REPO / "docs" / "results.md").read_text()
    blocks = [m["overrides"] for m in DOC_BLOCK.finditer(text)]
    assert blocks == ["profile=converged observation=paper", "profile=converged observation=rich"]
    emptied = DOC_BLOCK.sub(lambda m: m[1] + m[4], text)  # nothing of today's tables is left to copy
    assert emptied != text
    assert render_docs(emptied) == text, (
        "docs/results.md differs from what the store renders: run python -m experiments.paper_fig2 "
        "profile=converged observation=paper report_only=true docs=docs/results.md (and observation=rich)"
    )
