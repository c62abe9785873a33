"""The README's result tables, generated from the committed results files.

A table stands in the Markdown between ``<!-- results:NAME -->`` and ``<!-- /results -->``; this
module rewrites what lies between from the file ``TABLES[NAME]`` reads, and nothing else::

    python -m explore_viz.experiments.results_tables            # rewrite README.md's tables
    python -m explore_viz.experiments.results_tables --check    # exit 1 naming each table that differs

To add a table: a ``Table`` under a new name in ``TABLES`` and the marker pair where it goes
(``--file docs/PAGE.md`` for a docs page). Rounding is half up on the figure as the results file
writes it (182.45 -> 182.5), as one rounds by hand.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path
from typing import Any

from explore_viz.experiments.paper import PAPER_TABLE5
from explore_viz.fileio import atomic_write_text

BLOCK = re.compile(r"(<!-- results:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /results -->)", re.S)


@dataclass(frozen=True)
class Column:
    header: str
    key: str  # a field of a summary (results.json "summary", or PAPER_TABLE5)
    digits: int


@dataclass(frozen=True)
class Table:
    source: str  # results file, relative to the Markdown file's folder
    rows: tuple[tuple[str, str], ...]  # (label, summary name; "paper case K" is PAPER_TABLE5's)
    columns: tuple[Column, ...]


MAIN = Table(
    source="policies/results/results.json",
    rows=(("policies/case1", "policies/case1"), ("policies/case2", "policies/case2"),
          ("policies/case3", "policies/case3"), ("policies/case4", "policies/case4"),
          ("frontier", "frontier"), ("coordinated", "coordinated"), ("paper, case 4", "paper case 4")),
    columns=(Column("steps to 90 %", "n_steps_mean", 1), Column("𝒥", "jaccard_mean", 3),
             Column("robustness", "robustness", 2)),
)
TABLES: dict[str, Table] = {"main": MAIN}


def cell(value: float | None, digits: int) -> str:
    """A figure rounded half up (a policy that never reached the target has none: —)."""
    if value is None:
        return "—"
    return str(Decimal(repr(float(value))).quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_UP))


def summaries_of(path: Path) -> dict[str, dict[str, Any]]:
    try:
        return json.loads(path.read_text())["summary"]
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{path}: no results summary ({e})") from None


def render(table: Table, base: Path) -> str:
    """The table as Markdown (no marker lines)."""
    summaries = {**summaries_of(base / table.source), **PAPER_TABLE5}
    lines = ["| policy | " + " | ".join(c.header for c in table.columns) + " |",
             "|---|" + "---:|" * len(table.columns)]
    for label, name in table.rows:
        if name not in summaries:
            raise ValueError(f"{table.source}: no results for {name!r}")
        s = summaries[name]
        lines.append(f"| {label} | " + " | ".join(cell(s.get(c.key), c.digits) for c in table.columns) + " |")
    return "\n".join(lines) + "\n"


def regenerate(text: str, base: Path) -> str:
    """``text`` with every marked table rewritten from its results file."""
    def one(match: re.Match[str]) -> str:
        name = match["name"]
        if name not in TABLES:
            raise ValueError(f"<!-- results:{name} -->: no such table (known: {', '.join(TABLES)})")
        return match.group(1) + render(TABLES[name], base) + match.group(4)

    return BLOCK.sub(one, text)


def stale_tables(path: Path) -> list[str]:
    """The names of the marked tables of ``path`` that differ from what their results give."""
    text = path.read_text()
    fresh = regenerate(text, path.parent)
    now = {m["name"]: m["body"] for m in BLOCK.finditer(text)}
    return [m["name"] for m in BLOCK.finditer(fresh) if now.get(m["name"]) != m["body"]]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m explore_viz.experiments.results_tables",
                                     description="Regenerate the result tables between <!-- results:NAME --> markers.")
    parser.add_argument("--file", type=Path, default=Path("README.md"), help="Markdown file (default: README.md)")
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a table differs")
    args = parser.parse_args(argv)
    try:
        text = args.file.read_text()
        if not BLOCK.search(text):
            raise ValueError(f"{args.file}: no <!-- results:NAME --> ... <!-- /results --> block")
        stale = stale_tables(args.file)
        if args.check:
            for name in stale:
                print(f"{args.file}: table {name!r} differs from its results file: run "
                      f"python -m explore_viz.experiments.results_tables --file {args.file}", file=sys.stderr)
            return 1 if stale else 0
        fresh = regenerate(text, args.file.parent)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if fresh != text:
        atomic_write_text(args.file, fresh)
    print(f"{args.file}: {len(stale)} table(s) rewritten" if stale else f"{args.file}: tables up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
