"""Inline value spans: a number in the docs' prose rendered from the committed results file that
holds it, so that changing it by hand, or a new result moving it, fails a test.

A span is an HTML comment pair, invisible when the Markdown renders::

    <!-- value SOURCE FORMAT -->TEXT<!-- /value -->

**SOURCE** says where the number comes from: one term, or two joined by `` - ``, `` + `` or
`` / `` (spaces around the operator; a difference such as a gain between two policies, a ratio
such as a share of the planner's reward)::

    TERM   := [REDUCE ":"] [FILE] "#" KEY
    FILE   := a repository-relative path of a committed JSON file; a page may name a file or a
              folder once, <!-- source NAME = PATH -->, and write NAME or NAME/rest for it
              (left out: the file of the term before)
    KEY    := segments joined by "." : a dict key, or a list index (an integer, -1 the last);
              "\\" escapes the next character, so a key holding a dot or a space is written
              "env\\.n_sensors" or "sac_pp\\ (reference\\ code)"
    REDUCE := mean | median | min | max | sum | len | count    (of the list at KEY)

``len`` is the list's length and ``count`` the number of entries that are not null; ``median``
counts a null as +∞ (a run that never reached a level: the median is ∞ when half of them did
not), the other reductions skip nulls.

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

SPAN = re.compile(r"<!-- value (?P<spec>(?:(?!-->).)+?) -->(?P<text>.*?)<!-- /value -->", re.S)
SOURCE_NAME = re.compile(r"<!-- source (?P<name>[A-Za-z_]\w*) = (?P<path>\S+) -->")
TERM = re.compile(r"(?:(?P<reduce>[a-z]+):)?(?P<file>[^#\s]*)#(?P<key>(?:\\.|[^\s\\])+)$")
OPERATORS: dict[str, Callable[[float, float], float]] = {
    "-": lambda a, b: a - b,
    "+": lambda a, b: a + b,
    "/": lambda a, b: a / b,
}


def _median(values: list) -> float:
    return statistics.median([math.inf if v is None else v for v in values])


REDUCTIONS: dict[str, Callable[[list], float]] = {
    "mean": lambda v: statistics.fmean(x for x in v if x is not None),
    "median": _median,
    "min": lambda v: min(x for x in v if x is not None),
    "max": lambda v: max(x for x in v if x is not None),
    "sum": lambda v: math.fsum(x for x in v if x is not None),
    "len": len,
    "count": lambda v: sum(x is not None for x in v),
}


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
    """The number a span's SOURCE (one or two terms, see the module docstring) stands for."""
    names = names or {}
    tokens = re.split(r"(?<!\\)\s+", source.strip())  # an escaped space stays in its key
    if len(tokens) not in (1, 3) or (len(tokens) == 3 and tokens[1] not in OPERATORS):
        raise ValueError(f"value span {source!r}: expected TERM or TERM (- | + | /) TERM")
    values, file = [], ""
    for token in tokens[::2]:
        term = TERM.match(token)
        if term is None:
            raise ValueError(f"value span {source!r}: {token!r} is not [REDUCE:][FILE]#KEY")
        file = resolve(term["file"], names) or file
        if not file:
            raise ValueError(f"value span {source!r}: {token!r} names no file")
        value = lookup(root, file, term["key"])
        where = f"{file}#{term['key']}"
        if term["reduce"]:
            if term["reduce"] not in REDUCTIONS:
                raise ValueError(f"value span {where}: unknown reduction {term['reduce']!r}")
            if not isinstance(value, list):
                raise ValueError(f"value span {where}: {term['reduce']} needs a list there")
            value = REDUCTIONS[term["reduce"]](value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"value span {where}: {value!r} is not a number")
        values.append(float(value))
    return OPERATORS[tokens[1]](*values) if len(values) == 2 else values[0]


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
