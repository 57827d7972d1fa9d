"""Docs that cannot drift: one renderer for every page. A page's generated blocks are each
re-rendered from the results store by the view it names (``VIEWS``), and its inline value spans
from the committed files they cite (``uavbls.report.values``)."""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uavbls.report.study_report import Reports, cached_report
from uavbls.report.tables import headline, planner_table, states_table, study_tables
from uavbls.report.values import render_values
from uavbls.study.config import Fig2Config

DOC_BLOCK = re.compile(
    r"(<!-- generated(?: (?P<view>planner|headline|states))?: python -m [\w.]+ (?P<overrides>[^>]*?) -->\n)"
    r"(?P<body>.*?)(<!-- end generated -->)",
    re.S,
)


def states_view(result: dict[str, Any], cfg: Fig2Config, overrides: list[str], reports: Reports) -> list[str]:
    """The rich-state study against its paper-state twin (the same overrides but the observation)."""
    if cfg.observation != "rich":
        raise ValueError(f"a states block compares a rich-state study with its paper twin, not {' '.join(overrides)}")
    paper = [o for o in overrides if not o.startswith("observation=")] + ["observation=paper"]
    return states_table(result, cached_report(paper, reports)[1], cfg)


# A block's view, by the word after "generated" (none: the study's own tables).
View = Callable[[dict[str, Any], Fig2Config, list[str], Reports], list[str]]
VIEWS: dict[str | None, View] = {
    None: lambda result, cfg, _overrides, _reports: study_tables(result, cfg),
    "planner": lambda result, cfg, _overrides, _reports: planner_table(result, cfg),
    "headline": lambda result, cfg, _overrides, _reports: headline(result, cfg),
    "states": states_view,
}


def render_docs(text: str, reports: Reports | None = None) -> str:
    """``text`` with every generated block re-rendered from the results store: a block opened by
    ``<!-- generated[ VIEW]: <the study's command> <overrides> -->`` holds that study's ``VIEW``.
    ``reports`` caches each study's analysis by its overrides, for pages rendered from one
    unchanged store."""
    reports = {} if reports is None else reports

    def block(match: re.Match) -> str:
        overrides = match["overrides"].split()
        cfg, result = cached_report(overrides, reports)
        if result is not None:
            body = "\n".join(VIEWS[match["view"]](result, cfg, overrides, reports))
        else:
            body = (
                f"None of this study's {len(cfg.algorithms) * len(cfg.seeds)} runs is in the store yet "
                f"(`{cfg.store_dir}`): `{cfg.command} {' '.join(overrides)}` trains them.\n"
            )
        return f"{match[1]}{body}\n{match[5]}"

    return DOC_BLOCK.sub(block, text)


def render_page(text: str, root: Path, reports: Reports | None = None) -> str:
    """A whole page re-rendered: its generated blocks from the store, then its value spans from
    the files under ``root`` (the clone) that they cite."""
    return render_values(render_docs(text, reports), root)


def main(argv: list[str] | None = None) -> int:
    """``python -m uavbls.report.docs PAGE [PAGE ...]``: re-render pages in place, from the folder
    the value spans' paths are relative to (the clone's root)."""
    parser = argparse.ArgumentParser(prog="python -m uavbls.report.docs", description=main.__doc__.splitlines()[0])
    parser.add_argument("pages", nargs="+", type=Path)
    parser.add_argument("--root", type=Path, default=Path.cwd(), help="where the spans' paths start (default: here)")
    args = parser.parse_args(argv)
    reports: Reports = {}
    for page in args.pages:
        text = page.read_text()
        rendered = render_page(text, args.root, reports)
        if rendered != text:
            page.write_text(rendered)
        print(f"{page}: {'re-rendered' if rendered != text else 'unchanged'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
