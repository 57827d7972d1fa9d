"""Inline value spans: a number in the docs' prose rendered from the committed results file that
holds it, so that changing it by hand, or a new result moving it, fails a test.

A span is an HTML comment pair, invisible when the Markdown renders::

    <!-- value SOURCE FORMAT -->TEXT<!-- /value -->

**SOURCE** says where the number comes from: one term, or two joined by `` - ``, `` + `` or
`` / `` (spaces around the operator; a difference such as a gain between two policies, a ratio
such as a share of the planner's reward), or two or more gathered by `` & ``::

    SOURCE := TERM | TERM ("-" | "+" | "/") TERM | TERM "&" TERM ["&" TERM ...]
    TERM   := [REDUCE ":"] [FILE] "#" KEY
    FILE   := a repository-relative path of a committed JSON file; a page may name a file or a
              folder once, <!-- source NAME = PATH -->, and write NAME or NAME/rest for it
              (left out: the file of the term before)
    KEY    := segments joined by "." : a dict key, or a list index (an integer, -1 the last);
              "\\" escapes the next character, so a key holding a dot or a space is written
              "env\\.n_sensors" or "sac_pp\\ (reference\\ code)"
    REDUCE := mean | median | min | max | sum | len | count    (of the list at KEY)
            | ci_low | ci_high                               (of a list of runs' score lists)

``len`` is the list's length and ``count`` the number of entries that are not null; ``median``
counts a null as +∞ (a run that never reached a level: the median is ∞ when half of them did
not), the other reductions skip nulls.

``ci_low`` and ``ci_high`` are the ends of the 95 % interval of the mean of a (runs, episodes)
matrix that :func:`uavbls.report.stats.hierarchical_bootstrap_ci` gives (runs resampled, then
episodes within each), with exactly the parameters of the transfer study's tables
(the transfer study's ``interval``): ``confidence=0.95``, ``n_boot=2000``
(``stats.N_BOOT``) and ``rng=0``, so a span reproduces the interval the study printed. The list is
one score list per run (a flat list is one run); its lists must be of equal length and hold no
null.

`` & `` gathers the values of its terms, in order, into one list, and the REDUCE written on the
first term (the others take none) reduces that list: a cell's seeds that the JSON keeps in
separate rows, ``ci_low:T#rows.10.per_episode & #rows.21.per_episode`` (the two runs' episode
scores as one matrix), or ``mean:T#rows.10.policy & #rows.21.policy`` (the seeds' mean).

**FORMAT** is an optional scale followed by a Python format template with one field::

    FORMAT := ["*" FACTOR] TEMPLATE     e.g.  {:+.1f}   *100 {:.0f} %   *1e-6 {:.1f} Mbit   {:,.0f}

The value is multiplied by FACTOR and formatted with TEMPLATE, and then written the docs' way: a
minus sign is U+2212 (−), the thousands separator of a ``,`` spec is a plain space
(``1 792 000``, the pages' style), and an infinite value is ∞.

:func:`render_values` rewrites every span's TEXT from its source; a page is in step with its
sources when it equals its rendering. A file or key that does not exist raises a
:class:`ValueError` that names the span's file and key.
"""

from __future__ import annotations

import json
import math
import re
import statistics
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from uavbls.report.stats import N_BOOT, hierarchical_bootstrap_ci

SPAN = re.compile(r"<!-- value (?P<spec>(?:(?!-->).)+?) -->(?P<text>.*?)<!-- /value -->", re.S)
SOURCE_NAME = re.compile(r"<!-- source (?P<name>[A-Za-z_]\w*) = (?P<path>\S+) -->")
TERM = re.compile(r"(?:(?P<reduce>[a-z_]+):)?(?P<file>[^#\s]*)#(?P<key>(?:\\.|[^\s\\])+)$")
OPERATORS: dict[str, Callable[[float, float], float]] = {
    "-": lambda a, b: a - b,
    "+": lambda a, b: a + b,
    "/": lambda a, b: a / b,
}


def _median(values: list) -> float:
    return statistics.median([math.inf if v is None else v for v in values])


# the transfer study's interval(): its tables' bootstrap intervals (the module docstring)
CI_CONFIDENCE, CI_N_BOOT, CI_RNG = 0.95, N_BOOT, 0


def _interval_end(end: str) -> Callable[[list], float]:
    """``ci_low`` / ``ci_high``: one end of the hierarchical bootstrap interval of a list of runs."""

    def reduce(runs: list) -> float:
        nested = [isinstance(run, list) for run in runs]
        if any(nested) and not all(nested):
            raise ValueError(f"ci_{end} needs a list of runs' score lists, or one run's scores, not a mix")
        scores = runs if any(nested) else [runs]
        if any(x is None or isinstance(x, bool) or not isinstance(x, (int, float)) for run in scores for x in run):
            raise ValueError(f"ci_{end} needs lists of numbers (no null)")
        if len({len(run) for run in scores}) != 1 or not scores[0]:
            raise ValueError(f"ci_{end} needs runs of one non-zero length, got {[len(run) for run in scores]}")
        ci = hierarchical_bootstrap_ci(np.asarray(scores), confidence=CI_CONFIDENCE, n_boot=CI_N_BOOT, rng=CI_RNG)
        return getattr(ci, end)

    return reduce


REDUCTIONS: dict[str, Callable[[list], float]] = {
    "mean": lambda v: statistics.fmean(x for x in v if x is not None),
    "median": _median,
    "min": lambda v: min(x for x in v if x is not None),
    "max": lambda v: max(x for x in v if x is not None),
    "sum": lambda v: math.fsum(x for x in v if x is not None),
    "len": len,
    "count": lambda v: sum(x is not None for x in v),
    "ci_low": _interval_end("low"),
    "ci_high": _interval_end("high"),
}
FLAT = {"mean", "median", "min", "max", "sum"}  # these need a list of numbers (or nulls)


def key_segments(key: str) -> list[str]:
    """``a.b\\.c.0`` → ``["a", "b.c", "0"]``: dots split, a backslash escapes the next character."""
    segments, current, chars = [], [], iter(key)
    for char in chars:
        if char == "\\":
            current.append(next(chars, ""))
        elif char == ".":
            segments.append("".join(current))
            current = []
        else:
            current.append(char)
    return [*segments, "".join(current)]


@cache
def _load(path: Path) -> Any:
    return json.loads(path.read_text())


def lookup(root: Path, file: str, key: str) -> Any:
    """The value at ``key`` (dotted, see the module docstring) in the JSON file ``root / file``."""
    path = root / file
    if not path.is_file():
        raise ValueError(f"value span {file}#{key}: no such file {file}")
    node = _load(path)
    for segment in key_segments(key):
        if isinstance(node, dict) and segment in node:
            node = node[segment]
        elif isinstance(node, list) and re.fullmatch(r"-?\d+", segment) and -len(node) <= int(segment) < len(node):
            node = node[int(segment)]
        else:
            raise ValueError(f"value span {file}#{key}: no key {segment!r} there")
    return node


def resolve(file: str, names: dict[str, str]) -> str:
    """A term's FILE with a page's source NAME expanded: ``NAME`` or ``NAME/rest`` (a folder's)."""
    head, slash, rest = file.partition("/")
    return names[head] + slash + rest if head in names else file


def evaluate(source: str, root: Path, names: dict[str, str] | None = None) -> float:
    """The number a span's SOURCE (terms and operators, see the module docstring) stands for."""
    names = names or {}
    tokens = re.split(r"(?<!\\)\s+", source.strip())  # an escaped space stays in its key
    operators = set(tokens[1::2])
    gather = operators == {"&"}
    if len(tokens) % 2 == 0 or not (len(tokens) == 1 or gather or (len(tokens) == 3 and operators <= set(OPERATORS))):
        raise ValueError(f"value span {source!r}: expected TERM, TERM (- | + | /) TERM or TERM & TERM [& TERM ...]")
    values, file, reduce, where = [], "", None, ""
    for position, token in enumerate(tokens[::2]):
        term = TERM.match(token)
        if term is None:
            raise ValueError(f"value span {source!r}: {token!r} is not [REDUCE:][FILE]#KEY")
        file = resolve(term["file"], names) or file
        if not file:
            raise ValueError(f"value span {source!r}: {token!r} names no file")
        value = lookup(root, file, term["key"])
        if gather:  # the list is reduced after the loop, by the first term's REDUCE
            if position and term["reduce"]:
                raise ValueError(f"value span {source!r}: with &, only the first term takes a REDUCE")
            if not position:
                reduce, where = term["reduce"], f"{file}#{term['key']}"
            values.append(value)
            continue
        where = f"{file}#{term['key']}"
        values.append(_reduced(value, term["reduce"], where) if term["reduce"] else _number(value, where))
    if gather:
        if reduce is None:
            raise ValueError(f"value span {source!r}: & gathers a list, which its first term must REDUCE")
        return _reduced(values, reduce, where)
    return OPERATORS[tokens[1]](*values) if len(values) == 2 else values[0]


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"value span {where}: {value!r} is not a number")
    return float(value)


def _reduced(value: Any, reduce: str, where: str) -> float:
    """``REDUCTIONS[reduce]`` of the list ``value`` (the term at ``where``), as a number."""
    if reduce not in REDUCTIONS:
        raise ValueError(f"value span {where}: unknown reduction {reduce!r}")
    if not isinstance(value, list):
        raise ValueError(f"value span {where}: {reduce} needs a list there")
    if reduce in FLAT and any(
        x is not None and (isinstance(x, bool) or not isinstance(x, (int, float))) for x in value
    ):
        raise ValueError(f"value span {where}: {reduce} needs a list of numbers there")
    try:
        return _number(REDUCTIONS[reduce](value), where)
    except ValueError as error:  # a bootstrap reduction's own complaint: say where
        raise ValueError(f"value span {where}: {error}") from None


def format_value(value: float, fmt: str) -> str:
    """``value`` written with FORMAT (``[*FACTOR] TEMPLATE``) the docs' way."""
    scale = re.match(r"\*(\S+)\s+", fmt)
    if scale:
        value *= float(scale[1])
        fmt = fmt[scale.end() :]
    field = re.search(r"\{[^{}]*\}", fmt)
    if field is None:
        raise ValueError(f"value format {fmt!r}: no {{...}} field")
    if math.isinf(value):
        number = "−∞" if value < 0 else "∞"
    else:
        number = field[0].format(value).replace(",", " ").replace("-", "−")
    return fmt[: field.start()] + number + fmt[field.end() :]


def split_spec(spec: str) -> tuple[str, str]:
    """A span's ``SOURCE FORMAT`` → (SOURCE, FORMAT): FORMAT starts at its scale or its template."""
    match = re.search(r"(?:^|\s)(\*\S+\s+)?\{", spec)
    if match is None:
        raise ValueError(f"value span {spec!r}: no format template ({{...}})")
    return spec[: match.start()].strip(), spec[match.start() :].strip()


def source_names(text: str) -> dict[str, str]:
    """The ``<!-- source NAME = PATH -->`` definitions of a page."""
    return {m["name"]: m["path"] for m in SOURCE_NAME.finditer(text)}


def render_span(spec: str, root: Path, names: dict[str, str] | None = None) -> str:
    source, fmt = split_spec(spec)
    return format_value(evaluate(source, root, names), fmt)


def render_values(text: str, root: Path) -> str:
    """``text`` with every value span's TEXT rendered again from its source under ``root``."""
    names = source_names(text)
    return SPAN.sub(lambda m: f"<!-- value {m['spec']} -->{render_span(m['spec'], root, names)}<!-- /value -->", text)
