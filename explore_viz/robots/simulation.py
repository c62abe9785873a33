"""The pieces of a simulated TurtleBot3 run (§5.3) that the ``simulate`` command and the Table 6
table share: the run's options (SimulateArgs), the one environment its policies run in, its Table 6
metrics and its Fig. 11 picture of the regions explored. The run itself and the command are in
:mod:`explore_viz.robots.simulate`, the table in :mod:`explore_viz.robots.table`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tyro

from explore_viz.env.config import EnvConfig, parse_env_overrides
from explore_viz.env.grid import UNKNOWN
from explore_viz.env.metrics import jaccard_matrix
from explore_viz.errors import UserError
from explore_viz.experiments.env_resolution import Comparison, resolve
from explore_viz.robots.env import TurtleBotEnv


@dataclass
class SimulateArgs:
    """Run the TurtleBot3 world (paper §5.3): one policy on one setup of starting positions, or
    every policy x setup as the paper's Table 6 (several --setup / --policy, or --episodes)."""

    setup: Annotated[tuple[int, ...], tyro.conf.arg(metavar="K [K ...]")] = (1,)
    """starting positions, Table 4 (1..4); several make a table"""
    policy: Annotated[tuple[str, ...], tyro.conf.arg(metavar="POLICY [POLICY ...]")] = ("frontier",)
    """policy folders, "frontier", "coordinated", "random", or your code FILE.py:NAME / package.module:NAME (it runs that code: give it only here, on the command line); several make a table"""
    out: Annotated[Path | None, tyro.conf.arg(metavar="FILE.json|DIR", help_behavior_hint="")] = None
    """one run: metrics FILE.json (the Fig. 11 PNG next to it); a table: a DIR"""
    record: Annotated[Path | None, tyro.conf.arg(metavar="FILE.rrd", help_behavior_hint="")] = None
    """rerun .rrd recording of the run"""
    max_steps: int = 1000  # RL steps
    world: str = "paper"
    """world file, a name in static/worlds (paper, paper-noisy, paper-slam, rooms, warehouse), or a ROS map .yaml (walls from its occupied cells; setup 1 its starts, else drawn from --seed; the env takes its size)"""
    seed: int = 0  # laser noise and policy sampling
    png: Annotated[Path | None, tyro.conf.arg(metavar="FILE.png", help_behavior_hint="(default: next to --out, else simulate_setup<k>.png)")] = None
    """Fig. 11 image of one run"""
    noise: float = 0.01  # laser range noise, standard deviation (m)
    deterministic: bool = False  # network policies: argmax instead of sampling
    episodes: int = 1  # runs per policy x setup (seeds seed, seed+1, ...: laser noise, sampling)
    continue_after_collision: bool = False  # go on after contacts; report coverage then and at the end
    workers: int = 0  # table: parallel processes (0: one per CPU, at most one per run)
    # EnvConfig fields, key=value (repeatable): set for every policy; settles a field the policy
    # folders disagree on (e.g. comm_loss=0), and the table names who runs outside its training
    env: list[str] = dataclasses.field(default_factory=list)


def setups_of(args: SimulateArgs) -> list[int]:
    """``--setup`` as a list (a bare int, as older callers pass, is one setup)."""
    return [args.setup] if isinstance(args.setup, int) else [int(k) for k in args.setup]


def policies_of(args: SimulateArgs) -> list[str]:
    """``--policy`` as a list (a bare string is one policy)."""
    return [args.policy] if isinstance(args.policy, str) else [str(p) for p in args.policy]


@dataclass
class SimulateResult:
    metrics: dict[str, Any]
    env: TurtleBotEnv


def comparison_of(args: SimulateArgs) -> Comparison:
    """One environment for every policy of the run or table (``learn.env_resolution``): the
    folders' agreed condition, ``--env``, ``--max-steps``; each policy keeps its study case."""
    return resolve(policies_of(args), settled=parse_env_overrides(args.env), command={"max_steps": args.max_steps})


def policy_config(spec: str, max_steps: int) -> EnvConfig:
    """The policy's own EnvConfig (a folder's policy.json) or the defaults, with max_steps."""
    return comparison_of(SimulateArgs(policy=(spec,), max_steps=max_steps)).environments[spec]


def table6_metrics(env: TurtleBotEnv) -> dict[str, Any]:
    """Map coverage (best collaborative map, share of free cells) and pairwise Jaccard indices of
    the agent-specific maps, keyed like the paper (``J_1_2`` is agents i_1, i_2 = agent_0, agent_1)."""
    agents = env.possible_agents
    specific = np.stack([env.agent_specific_map(a) for a in agents])
    J = jaccard_matrix(specific)
    pairs = {f"J_{i + 1}_{j + 1}": round(float(J[i, j]), 4)
             for i, j in itertools.combinations(range(len(agents)), 2)}
    free = env.arena == 0
    union_known = (specific != UNKNOWN).any(axis=0)
    # Correctness (the paper's draft metric): known cells of the best collaborative map whose
    # value matches the rasterized truth.
    best = max(agents, key=lambda a: env.coverage[a])
    co = env.collaborative_map(best)
    known = co != UNKNOWN
    correct = float((co[known] == env.arena[known]).mean()) if known.any() else 1.0
    return {
        "map_coverage": round(float(env.team_coverage), 4),
        "map_correctness": round(correct, 4),
        "team_union_coverage": round(float((union_known & free).sum() / max(int(free.sum()), 1)), 4),
        "jaccard": pairs,
        "jaccard_mean": round(float(np.mean(list(pairs.values()))) if pairs else 0.0, 4),
    }


def explored_regions_png(env: TurtleBotEnv, path: Path, title: str = "") -> None:
    """The paper's Fig. 11: obstacles black, unexplored white, explored cells coloured by the
    set of agents whose agent-specific maps know them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    agents = env.possible_agents
    specific = np.stack([env.agent_specific_map(a) for a in agents]) != UNKNOWN  # [N, n, n]
    code = np.zeros(env.arena.shape, dtype=np.int64)
    for k in range(len(agents)):
        code |= specific[k].astype(np.int64) << k
    subsets = sorted(set(code[(code > 0)].tolist()), key=lambda s: (bin(s).count("1"), s))
    palette = plt.get_cmap("tab20").colors
    colours = [(1, 1, 1), (0, 0, 0)] + [palette[i % len(palette)] for i in range(len(subsets))]
    img = np.zeros(code.shape, dtype=np.int64)  # 0 unexplored
    for i, s in enumerate(subsets):
        img[code == s] = i + 2
    img[env.arena == 1] = 1
    n = env.arena.shape[0]
    l = env.world.cell_size
    fig, ax = plt.subplots(figsize=(7.5, 6), dpi=120)
    ax.imshow(img, origin="lower", cmap=ListedColormap(colours), vmin=0, vmax=len(colours) - 1,
              extent=(0, n * l, 0, n * l), interpolation="nearest")
    for k, a in enumerate(agents):
        traj = np.array(env.trajectories[a], dtype=float)
        ax.plot((traj[:, 1] + 0.5) * l, (traj[:, 0] + 0.5) * l, lw=0.8, color="0.35")
        ax.plot((traj[0, 1] + 0.5) * l, (traj[0, 0] + 0.5) * l, "o", ms=4, color="0.2")
    handles = [Patch(facecolor=(0, 0, 0), label="obstacle"), Patch(facecolor=(1, 1, 1), edgecolor="0.5",
                                                                  label="unexplored")]
    for i, s in enumerate(subsets):
        names = ",".join(f"i{k + 1}" for k in range(len(agents)) if s >> k & 1)
        handles.append(Patch(facecolor=colours[i + 2], label=names))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or "regions explored by one or more agents", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def check_numbers(args: SimulateArgs) -> None:
    """The numeric options, before any world is loaded or run started (one-line UserErrors)."""
    if args.max_steps <= 0:
        raise UserError(f"--max-steps must be positive, got {args.max_steps}")
    if not (math.isfinite(args.noise) and args.noise >= 0):  # NaN compares False with everything
        raise UserError(f"--noise must be a number >= 0 (metres), got {args.noise}")
    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    if args.workers < 0:
        raise UserError(f"--workers must be >= 0, got {args.workers}")
