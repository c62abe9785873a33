"""The paper's Table 6 and Fig. 11 by one command: every policy × setup (× episode) of a world.

``explore-viz simulate --setup 1 2 3 4 --policy policies/case1 ... frontier --out DIR`` runs each
policy on each setup (``--episodes N`` times, seeds ``seed .. seed+N-1``: laser noise and policy
sampling), in parallel processes; a run's result depends only on its policy, setup and seed,
never on ``--workers``. Writes into DIR:

- ``table6.md``: per setup, the map coverage and six pairwise Jaccard coefficients of every
  policy (mean ± std over episodes) with the paper's Table 6 numbers beside ours (trained
  policies, whose study case is the paper's SC column, on the paper world), how many runs ended
  by collision, and with ``--continue-after-collision`` the coverage each would have reached;
- ``table6.json``: the same, and every run's metrics;
- ``fig11_<policy>_setup<k>.png``: the regions explored by one or more agents (episode 0).
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable

import numpy as np

from explore_viz.env.config import EnvConfig
from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_text
from explore_viz.experiments.env_resolution import Comparison
from explore_viz.robots.simulation import (SimulateArgs, SimulateResult, comparison_of, explored_regions_png,
                                           policies_of, setups_of)
from explore_viz.robots.world import load_world

PAIRS = ("J_1_2", "J_1_3", "J_1_4", "J_2_3", "J_2_4", "J_3_4")
# The paper's Table 6 (Gazebo, world of Fig. 10): setup -> study case -> (map coverage, J_1_2,
# J_1_3, J_1_4, J_2_3, J_2_4, J_3_4).
PAPER_TABLE6: dict[int, dict[int, tuple[float, ...]]] = {
    1: {1: (0.768, 0.095, 0.262, 0.071, 0.308, 0.207, 0.153),
        2: (0.377, 0.0, 0.0, 0.0, 0.064, 0.105, 0.0),
        3: (0.532, 0.067, 0.062, 0.146, 0.457, 0.048, 0.044),
        4: (0.914, 0.295, 0.391, 0.294, 0.207, 0.265, 0.217)},
    2: {1: (0.337, 0.0, 0.182, 0.205, 0.114, 0.0, 0.119),
        2: (0.344, 0.0, 0.0, 0.0, 0.0, 0.0, 0.116),
        3: (0.288, 0.0, 0.0, 0.0, 0.008, 0.003, 0.169),
        4: (0.522, 0.112, 0.203, 0.116, 0.136, 0.039, 0.127)},
    3: {1: (0.646, 0.137, 0.110, 0.115, 0.117, 0.377, 0.100),
        2: (0.155, 0.0, 0.0, 0.0, 0.327, 0.0, 0.0),
        3: (0.698, 0.093, 0.093, 0.102, 0.043, 0.101, 0.069),
        4: (0.389, 0.035, 0.0, 0.0, 0.038, 0.06, 0.311)},
    4: {1: (0.633, 0.119, 0.080, 0.102, 0.056, 0.135, 0.335),
        2: (0.758, 0.126, 0.175, 0.087, 0.139, 0.161, 0.058),
        3: (0.392, 0.0, 0.0, 0.194, 0.010, 0.0, 0.145),
        4: (0.502, 0.066, 0.0, 0.0, 0.201, 0.0, 0.101)},
}
BASELINES = ("frontier", "random", "coordinated")


def policy_labels(policies: list[str]) -> list[str]:
    """Short unique names for file names and columns: a folder's name, or the baseline's."""
    labels: list[str] = []
    for p in policies:
        base = p if p in BASELINES else (Path(p).name or "policy")
        label, i = base, 2
        while label in labels:
            label, i = f"{base}-{i}", i + 1
        labels.append(label)
    return labels


def fig11_name(label: str, setup: int) -> str:
    return f"fig11_{label}_setup{setup}.png"


# One run: ``explore_viz.robots.simulate.simulate``, handed in by the command (it calls the table).
RunOne = Callable[..., SimulateResult]


def run_one(simulate: RunOne, job: dict[str, Any]) -> dict[str, Any]:
    """One run in a worker process: its metrics (and, for episode 0, its Fig. 11 image), in the
    environment the table resolved for its policy."""
    args = SimulateArgs(**job["args"])
    result = simulate(args, progress=False, config=EnvConfig.from_dict(job["env_config"]))
    m = result.metrics
    if job.get("png"):
        explored_regions_png(result.env, Path(job["png"]),
                             title=f"{job['label']}, setup {m['setup']}: coverage {100 * m['map_coverage']:.1f}%"
                             + (" (collision)" if m["outcome"] == "collision" else ""))
        m["png"] = Path(job["png"]).name
    m.pop("coverage_curve", None)  # the table keeps what it reports
    m["episode"] = job["episode"]
    m["label"] = job["label"]
    return m


def _mean_std(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std())


def summarize_cell(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and population std over a cell's episodes; counts of how the runs ended."""
    out: dict[str, Any] = {"episodes": len(runs)}
    out["map_coverage"] = _mean_std([r["map_coverage"] for r in runs])
    for p in PAIRS:
        out[p] = _mean_std([r["jaccard"][p] for r in runs])
    out["jaccard_mean"] = _mean_std([r["jaccard_mean"] for r in runs])
    out["steps"] = _mean_std([r["steps"] for r in runs])
    out["collisions"] = sum(r["first_contact_step"] is not None for r in runs)
    out["reached_target"] = sum(r["outcome"] == "coverage_target" for r in runs)
    if runs and runs[0].get("localization"):
        out["pose_error_cm"] = _mean_std([100 * r["localization"]["rms_position_m"] for r in runs])
        out["heading_error_deg"] = _mean_std([r["localization"]["rms_heading_deg"] for r in runs])
        out["map_correctness"] = _mean_std([r["map_correctness"] for r in runs])
    if runs and runs[0]["continued_after_collision"]:
        out["coverage_at_first_contact"] = _mean_std(
            [(r["at_first_contact"] or r)["map_coverage"] for r in runs])
        out["contacts"] = _mean_std([r["contacts"] for r in runs])
    return out


def _fmt(ms: tuple[float, float], episodes: int, scale: float = 1.0, digits: int = 3) -> str:
    m, s = ms[0] * scale, ms[1] * scale
    return f"{m:.{digits}f}" if episodes == 1 else f"{m:.{digits}f} ± {s:.{digits}f}"


def format_table(summary: dict[str, Any]) -> str:
    """The Table 6 layout in Markdown: one block per setup, one column per policy, each cell
    'ours (paper)'."""
    labels, cases, world = summary["labels"], summary["study_cases"], summary["world"]
    cont = summary["continue_after_collision"]
    lines: list[str] = []
    for setup in summary["setups"]:
        cells = [summary["cells"][f"{label}/setup{setup}"] for label in labels]
        paper = [PAPER_TABLE6.get(setup, {}).get(c) if world.startswith("paper") and c is not None else None
                 for c in cases]
        heads = [f"{label}" + (f" (SC {c})" if c is not None else "") for label, c in zip(labels, cases)]
        lines += [f"**Setup {setup}** — ours (paper)", "",
                  "| | " + " | ".join(heads) + " |", "|---|" + "---|" * len(labels)]

        def row(name: str, key: str, idx: int, scale: float = 1.0, digits: int = 3) -> str:
            vals = []
            for cell, pap in zip(cells, paper):
                v = _fmt(cell[key], cell["episodes"], scale, digits)
                vals.append(v + (f" ({pap[idx] * scale:.{digits}f})" if pap is not None else ""))
            return f"| {name} | " + " | ".join(vals) + " |"

        cov_name = "Map coverage (%), at first collision" if cont else "Map coverage (%)"
        lines.append(row(cov_name, "coverage_at_first_contact" if cont else "map_coverage", 0, 100.0, 1))
        for i, p in enumerate(PAIRS):
            a, b = p.split("_")[1:]
            lines.append(row(f"J(i{a},i{b})", p, i + 1))
        lines.append("| runs ended by collision | " + " | ".join(
            f"{c['collisions']}/{c['episodes']}" for c in cells) + " |")
        lines.append("| RL steps | " + " | ".join(_fmt(c["steps"], c["episodes"], 1.0, 0) for c in cells) + " |")
        if "pose_error_cm" in cells[0]:  # robots going by their own pose estimate
            lines.append("| RMS pose error (cm) | " + " | ".join(_fmt(c["pose_error_cm"], c["episodes"], 1.0, 1) for c in cells) + " |")
            lines.append("| RMS heading error (°) | " + " | ".join(_fmt(c["heading_error_deg"], c["episodes"], 1.0, 2) for c in cells) + " |")
            lines.append("| known cells right (%) | " + " | ".join(_fmt(c["map_correctness"], c["episodes"], 100.0, 1) for c in cells) + " |")
        if cont:
            lines.append("| Map coverage (%), going on after collisions | " + " | ".join(
                _fmt(c["map_coverage"], c["episodes"], 100.0, 1) for c in cells) + " |")
            lines.append("| robot contacts per run | " + " | ".join(
                _fmt(c["contacts"], c["episodes"], 1.0, 1) for c in cells) + " |")
        lines.append("")
    return "\n".join(lines)


def table_jobs(args: SimulateArgs, out: Path,
               comparison: Comparison | None = None) -> tuple[list[dict[str, Any]], list[str], list[str]]:
    """Every (policy, setup, episode) run as a picklable job, in table order, each with the
    environment ``comparison`` (default: :func:`comparison_of` the table) resolved for its policy."""
    policies, setups = policies_of(args), setups_of(args)
    comparison = comparison or comparison_of(args)
    world = load_world(args.world)
    bad = [k for k in setups if k not in world.setups]
    if bad:
        raise UserError(f"--setup {bad[0]}: world {world.name!r} has setups {sorted(world.setups)}")
    labels = policy_labels(policies)
    base = {k: v for k, v in asdict(args).items() if k in SimulateArgs.__dataclass_fields__}
    jobs = []
    for spec, label in zip(policies, labels):
        for setup in setups:
            for e in range(args.episodes):
                a = {**base, "setup": (setup,), "policy": (spec,), "seed": args.seed + e,
                     "out": None, "record": None, "png": None, "episodes": 1}
                jobs.append({"args": a, "label": label, "episode": e,
                             "env_config": comparison.environments[spec].to_dict(),
                             "png": str(out / fig11_name(label, setup)) if e == 0 else None})
    return jobs, labels, policies


def run_table(args: SimulateArgs, simulate: RunOne) -> int:
    """Run the table (``--out`` was checked to be a writable folder), print and write it; ``simulate``
    runs one policy on one setup (a top-level function: the worker processes import it by name)."""
    from tqdm import tqdm

    out = Path(args.out)
    comparison = comparison_of(args)  # one environment for every policy, or a one-line refusal
    jobs, labels, policies = table_jobs(args, out, comparison)
    cases = [comparison.environments[p].study_case if p in comparison.trained else None for p in policies]
    workers = args.workers or min(os.cpu_count() or 1, len(jobs))
    workers = max(1, min(workers, len(jobs)))
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    bar = tqdm(total=len(jobs), desc="simulate table", unit="run")
    try:
        if workers == 1:
            for i, job in enumerate(jobs):
                results[i] = run_one(simulate, job)
                bar.update(1)
        else:
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                futures = {pool.submit(run_one, simulate, job): i for i, job in enumerate(jobs)}
                for f in as_completed(futures):
                    results[futures[f]] = f.result()
                    bar.update(1)
    finally:
        bar.close()
    runs = [r for r in results if r is not None]
    cells: dict[str, Any] = {}
    for label in labels:
        for setup in setups_of(args):
            cell_runs = [r for r in runs if r["label"] == label and r["setup"] == setup]
            cells[f"{label}/setup{setup}"] = summarize_cell(cell_runs)
    world = load_world(args.world).name
    summary: dict[str, Any] = {
        "world": world, "setups": setups_of(args), "labels": labels, "policies": policies,
        "study_cases": cases, "episodes": args.episodes, "seed": args.seed, "max_steps": args.max_steps,
        "continue_after_collision": args.continue_after_collision, "noise": args.noise,
        "environments": {label: comparison.record(p) for label, p in zip(labels, policies)}, "cells": cells,
    }
    table = format_table(summary)
    notes = [line for line in comparison.header() if line.startswith("!")]
    print("\n".join([*notes, table]))
    files = {"table": out / "table6.md", "json": out / "table6.json"}
    header = (f"# Table 6 — world `{world}`, {args.episodes} episode(s) per cell, seed {args.seed}"
              + (", going on after collisions" if args.continue_after_collision else "") + "\n\n"
              + "".join(f"{line}  \n" for line in comparison.header()) + "\n")
    paper = {str(k): {str(c): dict(zip(("map_coverage", *PAIRS), v)) for c, v in row.items()}
             for k, row in PAPER_TABLE6.items()}
    try:
        atomic_write_text(files["table"], header + table)
        atomic_write_text(files["json"], json.dumps({**summary, "paper_table6": paper, "runs": runs},
                                                    indent=1) + "\n")
    except OSError as e:
        raise UserError(f"--out {out}: cannot write ({e.strerror})") from None
    print(f"table -> {files['table']}, {files['json']}; Fig. 11 images -> {out}/fig11_*.png")
    return 0

