"""``explore-viz evaluate --env key=v1,v2 ...``: each policy at each value of EnvConfig fields.

An ``--env`` item with one value sets that field for the whole evaluation; one with several
values is swept: every policy runs on the same test arenas at each value (the other fields as
they are), and ``env_sweep.png`` plots n_steps (mean ± std over the episodes that reached the
target) and robustness against the value, one curve per policy and one column per swept field;
``env_sweep.json`` holds the numbers.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

from explore_viz.env import EnvConfig, metrics
from explore_viz.env.config import parse_env_overrides
from explore_viz.errors import UserError
from explore_viz.learn import checkpoint as ckpt
from explore_viz.experiments.env_resolution import with_env as with_env  # re-exported: its old home

SWEEP_METRICS = ("n_steps_mean", "n_steps_std", "robustness", "final_coverage_mean", "d_shared_mean")


def split_env_items(items: Sequence[str]) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    """``--env`` items -> (fields set once, fields swept over several values)."""
    parsed = parse_env_overrides(items, several=True)
    fixed = {k: v[0] for k, v in parsed.items() if len(v) == 1}
    swept = {k: v for k, v in parsed.items() if len(v) > 1}
    return fixed, swept


def sweep_env(policies: Sequence[str], config: EnvConfig, swept: dict[str, list[Any]], tasks: Sequence[Any],
              evaluate: Any) -> dict[str, Any]:
    """Run ``evaluate(spec, config_at_value, tasks) -> [EpisodeResult]`` for every swept field,
    value and policy; returns ``{field: {"values": [...], "policies": {spec: {metric: [...]}}}}``."""
    configs = {key: [with_env(config, {key: v}) for v in values] for key, values in swept.items()}
    out: dict[str, Any] = {}
    for key, values in swept.items():
        per_policy: dict[str, dict[str, list[float]]] = {}
        for spec in policies:
            rows: dict[str, list[float]] = {m: [] for m in SWEEP_METRICS}
            for cfg in configs[key]:
                summary = metrics.summarize(evaluate(spec, cfg, tasks))
                for m in SWEEP_METRICS:
                    rows[m].append(summary[m])
            per_policy[spec] = rows
        out[key] = {"values": list(values), "policies": per_policy}
    return out


def format_sweep(sweep: dict[str, Any]) -> str:
    lines = []
    for key, data in sweep.items():
        values = data["values"]
        head = f"{key:<24} " + " ".join(f"{str(v):>14}" for v in values)
        lines += [head, "-" * len(head)]
        for spec, rows in data["policies"].items():
            cells = [f"{_num(n, 1):>6} {_num(r, 2):>7}" for n, r in zip(rows["n_steps_mean"], rows["robustness"])]
            lines.append(f"{Path(spec).name[-24:]:<24} " + " ".join(cells))
        lines.append("  (each cell: n_steps mean, robustness)")
    return "\n".join(lines)


def _num(v: float, digits: int) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def write_sweep(out: Path, sweep: dict[str, Any], info: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    clean = {k: {"values": d["values"], "policies": {p: {m: [None if isinstance(x, float) and math.isnan(x) else x
                                                            for x in xs] for m, xs in rows.items()}
                                                     for p, rows in d["policies"].items()}}
             for k, d in sweep.items()}
    ckpt.save_json_atomic(out / "env_sweep.json", {**info, "sweep": clean})
    plot_sweep(out / "env_sweep.png", sweep, info)


def plot_sweep(path: Path, sweep: dict[str, Any], info: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = list(sweep)
    fig, axes = plt.subplots(2, len(keys), figsize=(4.6 * len(keys), 6.2), squeeze=False, sharex="col")
    for c, key in enumerate(keys):
        values = np.asarray(sweep[key]["values"], dtype=float)
        for spec, rows in sweep[key]["policies"].items():
            mean = np.asarray(rows["n_steps_mean"], dtype=float)
            std = np.asarray(rows["n_steps_std"], dtype=float)
            line, = axes[0, c].plot(values, mean, marker="o", label=Path(spec).name)
            axes[0, c].fill_between(values, mean - std, mean + std, color=line.get_color(), alpha=0.15)
            axes[1, c].plot(values, rows["robustness"], marker="o", color=line.get_color(), label=Path(spec).name)
        axes[0, c].set_ylabel("n_steps to 90 % (mean ± std)")
        axes[1, c].set_ylabel("robustness")
        axes[1, c].set_ylim(-0.03, 1.03)
        axes[1, c].set_xlabel(key)
        axes[0, c].set_title(key, fontsize=10)
        axes[0, c].legend(fontsize=8)
    fig.suptitle(f"{info.get('episodes', '?')} test arenas, seed {info.get('seed', '?')}, "
                 f"max_steps {info.get('max_steps', '?')}", fontsize=10)
    fig.tight_layout()
    tmp = path.with_name("." + path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
