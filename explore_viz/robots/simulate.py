"""``explore-viz simulate``: the paper's Gazebo runs (§5.3) in the pymunk TurtleBot3 world.

One run (:mod:`explore_viz.robots.simulation`): a setup (Table 4) with a policy; prints the
Table 6 metrics, writes them as JSON (``--out FILE.json``), draws the Fig. 11 map (PNG), and
records the run with ``--record``. Several setups and/or policies (or ``--episodes N``) make a
table: every policy × setup, in parallel, written to ``--out DIR`` (:mod:`explore_viz.robots.table`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_text, check_writable_output
from explore_viz.robots.simulation import (SimulateArgs, SimulateResult, check_numbers, comparison_of,
                                           explored_regions_png, format_table6, policies_of, setups_of, simulate)
from explore_viz.robots.table import run_table

__all__ = ["SimulateArgs", "SimulateResult", "run_simulate", "simulate"]


def check_output_path(out: Path, folder: bool) -> None:
    """Refuse an unusable ``--out`` before any run: a folder (created if missing) or a file path
    whose folder exists; either must be writable."""
    if folder and out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: a table needs a folder, and this is a file")
    if not folder and out.is_dir():
        raise UserError(f"--out {out} is a folder; give a .json file path (or run a table)")
    try:  # tried by writing, not by permission bits (they lie for root); names a file on the way
        check_writable_output(out, "--out", kind="folder" if folder else "file")
    except ValueError as e:
        raise UserError(str(e)) from None
    if folder:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"--out {out}: cannot create the folder ({e.strerror})") from None


def is_table(args: SimulateArgs) -> bool:
    """A table run: several setups or policies, several episodes, or ``--out`` naming a folder."""
    out = Path(args.out) if args.out is not None else None
    return (len(setups_of(args)) > 1 or len(policies_of(args)) > 1 or args.episodes != 1
            or (out is not None and (out.is_dir() or out.suffix.lower() != ".json")))


def run_simulate(args: SimulateArgs, recorder_factory: Callable[[Path], Any] | None = None) -> int:
    """CLI entry. One run: print Table 6, write the JSON (``--out FILE.json``) and the Fig. 11 PNG.
    A table (several setups / policies / episodes): :func:`explore_viz.robots.table.run_table`."""
    check_numbers(args)
    if is_table(args):
        if args.out is None:
            raise UserError("several setups, policies or episodes make a table: give --out DIR")
        if args.record is not None:
            raise UserError("--record records one run: give one --setup and one --policy")
        comparison_of(args)  # policies that disagree on the environment: refused before --out is made
        check_output_path(Path(args.out), folder=True)
        return run_table(args)
    if args.out is not None:
        check_output_path(Path(args.out), folder=False)
    result = simulate(args, recorder_factory=recorder_factory)
    m = result.metrics
    print(format_table6(m))
    png = args.png or (Path(args.out).with_suffix(".png") if args.out else Path(f"simulate_setup{m['setup']}.png"))
    explored_regions_png(result.env, Path(png), title=f"setup {m['setup']}, policy {m['policy']}: "
                         f"coverage {100 * m['map_coverage']:.1f}%")
    m["png"] = str(png)
    if args.out is not None:
        try:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(args.out, json.dumps(m, indent=2) + "\n")
        except OSError as e:
            raise UserError(f"--out {args.out}: cannot write ({e.strerror})") from None
        print(f"metrics -> {args.out}")
    print(f"explored regions -> {png}")
    return 0
