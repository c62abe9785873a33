"""``explore-viz evaluate --grid --env n_agents=2,4,8 --env grid_size=32,50,80 --env comm_range=2.5,5,10``:
every policy at every cell of the cross product of the swept fields, on the same test seeds.

Each cell's episode budget grows with the free area per agent (``configs.scaled_max_steps``:
``--max-steps`` at the paper's 625 cells per agent, at least 250), so a small team on a large arena
is not cut short. ``coordinated`` is the reference: it is added when not asked for. Outputs in
``--out``: ``env_grid.json`` (every cell's summary per policy), ``env_grid.md`` (one table: per
cell, each policy's mean steps and robustness) and ``env_grid.png`` (a heatmap per policy of its
mean steps ÷ coordinated's, one panel per value of the third field; cells where the policy's
robustness is below 0.99 hatched and their robustness printed). A policy that cannot run a cell
(a fixed-size policy at another size) shows "n/a" there.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any, Callable, Sequence

from explore_viz.env import EnvConfig, metrics
from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_text
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn.configs import scaled_max_steps
from explore_viz.experiments.env_sweep import with_env

REFERENCE = "coordinated"
ROBUST = 0.99


def grid_cells(config: EnvConfig, swept: dict[str, list[Any]], paper_steps: int) -> list[tuple[dict[str, Any], EnvConfig]]:
    """The cross product of the swept values: ``(values, config)`` per cell, the cell's max_steps scaled."""
    keys = list(swept)
    cells = []
    for combo in itertools.product(*(swept[k] for k in keys)):
        values = dict(zip(keys, combo))
        cell = with_env(config, values)
        cell = with_env(cell, {"max_steps": scaled_max_steps(cell, paper_steps=paper_steps),
                               "comm_latency": min(cell.comm_latency, scaled_max_steps(cell, paper_steps=paper_steps))})
        cells.append((values, cell))
    return cells


def run_grid(policies: Sequence[str], config: EnvConfig, swept: dict[str, list[Any]], tasks: Sequence[Any],
             evaluate: Callable[[str, EnvConfig, Sequence[Any]], list[metrics.EpisodeResult]],
             paper_steps: int = 1000) -> dict[str, Any]:
    """``{"fields": [...], "cells": [{"values": {...}, "max_steps": T, "policies": {spec: summary | {"error": ...}}}]}``."""
    specs = list(policies) + ([REFERENCE] if REFERENCE not in policies else [])
    cells = []
    for values, cell in grid_cells(config, swept, paper_steps):
        per_policy: dict[str, Any] = {}
        for spec in specs:
            try:
                per_policy[spec] = metrics.summarize(evaluate(spec, cell, tasks))
            except UserError as e:  # e.g. a fixed-size policy at another grid size
                per_policy[spec] = {"error": str(e)}
        cells.append({"values": values, "max_steps": cell.max_steps, "policies": per_policy})
    return {"fields": list(swept), "policies": specs, "cells": cells}


def ratio(cell: dict[str, Any], spec: str) -> float:
    """The policy's mean steps ÷ coordinated's in one cell (NaN when either has none)."""
    mine, ref = cell["policies"].get(spec, {}), cell["policies"].get(REFERENCE, {})
    a, b = mine.get("n_steps_mean"), ref.get("n_steps_mean")
    if a is None or b is None or _nan(a) or _nan(b) or b == 0:
        return math.nan
    return float(a) / float(b)


def _nan(v: Any) -> bool:
    return isinstance(v, float) and math.isnan(v)


def _num(v: Any, digits: int) -> str:
    return "—" if v is None or _nan(v) else f"{v:.{digits}f}"


def format_grid(grid: dict[str, Any]) -> str:
    """A Markdown table: one row per cell, per policy 'mean steps (robustness)'."""
    fields, specs = grid["fields"], grid["policies"]
    head = "| " + " | ".join([*fields, "max_steps", *(Path(s).name or s for s in specs)]) + " |"
    lines = [head, "|" + "---|" * (len(fields) + 1 + len(specs))]
    for cell in grid["cells"]:
        row = [str(cell["values"][f]) for f in fields] + [str(cell["max_steps"])]
        for spec in specs:
            s = cell["policies"][spec]
            row.append("n/a" if "error" in s else f"{_num(s['n_steps_mean'], 1)} ({_num(s['robustness'], 2)})")
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append("Each policy cell: mean steps to the coverage target over the episodes that reached it "
                 "(robustness: the share that did).")
    return "\n".join(lines)


def write_grid(out: Path, grid: dict[str, Any], info: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    clean = {**grid, "cells": [{**c, "policies": {p: {k: (None if _nan(v) else v) for k, v in s.items()}
                                                  for p, s in c["policies"].items()}} for c in grid["cells"]]}
    ckpt.save_json_atomic(out / "env_grid.json", {**info, "grid": clean})
    atomic_write_text(out / "env_grid.md", format_grid(grid) + "\n")
    plot_grid(out / "env_grid.png", grid, info)


def plot_grid(path: Path, grid: dict[str, Any], info: dict[str, Any]) -> None:
    """Heatmaps of policy ÷ coordinated mean steps: a row per policy (but coordinated), a panel per
    value of the third field (if any); the first field down, the second across."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fields = grid["fields"]
    rows_f = fields[0]
    cols_f = fields[1] if len(fields) > 1 else None
    panel_f = fields[2] if len(fields) > 2 else None

    def values_of(f: str | None) -> list[Any]:
        if f is None:
            return [None]
        seen: list[Any] = []
        for c in grid["cells"]:
            if c["values"][f] not in seen:
                seen.append(c["values"][f])
        return seen

    rv, cv, pv = values_of(rows_f), values_of(cols_f), values_of(panel_f)
    specs = [s for s in grid["policies"] if s != REFERENCE] or [REFERENCE]
    fig, axes = plt.subplots(len(specs), len(pv), figsize=(1.3 + 1.25 * len(cv) * len(pv), 1.3 + 1.3 * len(rv) * len(specs)),
                             squeeze=False, layout="constrained")
    norm = matplotlib.colors.TwoSlopeNorm(vmin=0.5, vcenter=1.0, vmax=1.5)
    image = None
    for r, spec in enumerate(specs):
        for p, pval in enumerate(pv):
            ax = axes[r, p]
            data = np.full((len(rv), len(cv)), np.nan)
            robust = np.full((len(rv), len(cv)), np.nan)
            for c in grid["cells"]:
                v = c["values"]
                if panel_f is not None and v[panel_f] != pval:
                    continue
                i = rv.index(v[rows_f])
                j = cv.index(v[cols_f]) if cols_f else 0
                data[i, j] = ratio(c, spec)
                robust[i, j] = c["policies"].get(spec, {}).get("robustness", np.nan)
            image = ax.imshow(data, cmap="RdYlGn_r", norm=norm, origin="lower", aspect="auto")
            for i in range(len(rv)):
                for j in range(len(cv)):
                    text = "n/a" if np.isnan(data[i, j]) else f"{data[i, j]:.2f}"
                    if not np.isnan(robust[i, j]) and robust[i, j] < ROBUST:
                        text += f"\nr {robust[i, j]:.2f}"
                        ax.add_patch(matplotlib.patches.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="//",
                                                                  edgecolor="black", lw=0))
                    ax.text(j, i, text, ha="center", va="center", fontsize=8)
            ax.set_yticks(range(len(rv)), [str(x) for x in rv])
            ax.set_xticks(range(len(cv)), [str(x) for x in cv] if cols_f else [""])
            ax.set_ylabel(rows_f)
            if cols_f:
                ax.set_xlabel(cols_f)
            title = Path(spec).name or spec
            ax.set_title(f"{title}" + (f", {panel_f}={pval}" if panel_f else ""), fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=axes, shrink=0.8, label=f"mean steps ÷ {REFERENCE} (< 1: faster)")
    fig.suptitle(f"{info.get('episodes', '?')} test arenas per cell, seed {info.get('seed', '?')}; "
                 f"hatched: robustness < {ROBUST}", fontsize=10)
    tmp = path.with_name("." + path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
