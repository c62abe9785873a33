"""Communication spent against steps to explore: the Pareto plot of ``explore-viz evaluate``.

The point of the paper is *when* to communicate: every evaluated policy is a point (mean n_steps
of its successful episodes against comm actions per agent per episode, and against D_shared);
``--pareto-baselines`` adds the classical curve, the frontier baselines at fixed comm periods.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from explore_viz.env import metrics
from explore_viz.fileio import atomic_write_text

PARETO_PERIODS: tuple[int | None, ...] = (1, 2, 5, 10, 20, None)  # None: never communicate
PARETO_BASELINES = ("frontier", "coordinated")


def pareto_baseline_specs() -> dict[str, list[str]]:
    """The classical curve: each frontier baseline at every comm period, as policy specs."""
    return {name: [f"{name}:comm={'never' if p is None else p}" for p in PARETO_PERIODS]
            for name in PARETO_BASELINES}


def format_pareto_table(summaries: dict[str, dict[str, float]]) -> str:
    """Communication spent against steps, one line per policy (non-dominated ones starred)."""
    names = list(summaries)
    front = set(metrics.pareto_front([[summaries[k]["comm_per_agent_mean"], summaries[k]["n_steps_mean"]]
                                      for k in names]))
    head = f"{'policy':<28} {'comm/agent':>10} {'D_shared':>9} {'n_steps':>8} {'robustness':>10}"
    lines = [head, "-" * len(head)]

    def f(v: float, w: int, d: int) -> str:
        return f"{'—':>{w}}" if math.isnan(v) else f"{v:>{w}.{d}f}"

    for i, k in enumerate(names):
        s = summaries[k]
        lines.append(f"{k[-28:]:<28} {f(s['comm_per_agent_mean'], 10, 1)} {f(s['d_shared_mean'], 9, 1)} "
                     f"{f(s['n_steps_mean'], 8, 1)} {f(s['robustness'], 10, 2)}{' *' if i in front else ''}")
    return "\n".join(lines)


def write_pareto(out: Path, summaries: dict[str, dict[str, float]],
                 curve: dict[str, dict[str, float]] | None = None) -> None:
    """``pareto.png``: mean n_steps against comm actions per agent per episode (left) and against
    D_shared (right), a point per evaluated policy and, from ``curve`` (summaries keyed by the specs
    of :func:`pareto_baseline_specs`), a line per frontier baseline through its comm periods;
    ``pareto.csv``: the plotted numbers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = curve or {}
    out.mkdir(parents=True, exist_ok=True)
    everything = {**curve, **summaries}
    columns = ("comm_per_agent_mean", "d_shared_mean", "n_steps_mean", "robustness")
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow(["policy", *columns])
    for k, s in everything.items():
        w.writerow([k, *("" if math.isnan(s[c]) else f"{s[c]:.4f}" for c in columns)])
    atomic_write_text(out / "pareto.csv", text.getvalue())

    unplotted = [Path(k).name for k, s in everything.items() if math.isnan(s["n_steps_mean"])]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for ax, x_key, x_label in ((axes[0], "comm_per_agent_mean", "comm actions per agent per episode"),
                               (axes[1], "d_shared_mean", "D_shared (cells gained through merges)")):
        for name, specs in pareto_baseline_specs().items():
            pts = [(curve[k][x_key], curve[k]["n_steps_mean"], k.rpartition("=")[2]) for k in specs if k in curve]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=4, lw=1, label=f"{name} (comm every N)")
                for x, y, label in pts:
                    ax.annotate(label, (x, y), textcoords="offset points", xytext=(3, 3), fontsize=7)
        for k, s in summaries.items():
            ax.plot(s[x_key], s["n_steps_mean"], "s", ms=6, label=f"{Path(k).name} (robust {s['robustness']:.2f})")
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean steps to target (successful episodes)")
    axes[0].set_title("Steps vs communication actions", fontsize=10)
    axes[1].set_title("Steps vs map data shared", fontsize=10)
    axes[1].legend(fontsize=7, loc="best")
    if unplotted:
        fig.text(0.01, 0.01, "no episode reached the target (not plotted): " + ", ".join(unplotted), fontsize=7)
    fig.tight_layout(rect=(0, 0.04 if unplotted else 0, 1, 1))
    fig.savefig(out / "pareto.png", dpi=110)
    plt.close(fig)
