"""The paper's evaluation metrics (§5.1): steps to target, Jaccard overlap, D_shared, robustness;
and the communication spent (comm actions per agent), for the steps-vs-communication Pareto plot."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from explore_viz.env.grid import UNKNOWN


def jaccard_matrix(specific_maps: np.ndarray) -> np.ndarray:
    """``float[N, N]`` Jaccard index |K_i ∩ K_j| / |K_i ∪ K_j| of the agents' known cell sets
    (agent-specific maps, ``[N, n, n]``); the diagonal is 1, an empty union gives 0."""
    known = (np.asarray(specific_maps) != UNKNOWN).reshape(len(specific_maps), -1).astype(np.int64)
    inter = known @ known.T
    sizes = known.sum(axis=1)
    union = sizes[:, None] + sizes[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        j = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    np.fill_diagonal(j, 1.0)
    return j


def mean_jaccard(specific_maps: np.ndarray) -> float:
    """The paper's 𝒥: the mean over all pairs i < j of the pairwise Jaccard index."""
    j = jaccard_matrix(specific_maps)
    iu = np.triu_indices(len(j), k=1)
    return float(j[iu].mean()) if iu[0].size else 0.0


@dataclass
class EpisodeResult:
    """One evaluation episode. ``n_steps`` is None when the target was not reached."""

    reached: bool
    n_steps: int | None
    steps_run: int
    final_coverage: float
    jaccard: float
    d_shared: int
    jaccard_pairs: list[list[float]] = field(default_factory=list)
    coverage_curve: list[float] = field(default_factory=list)
    seed: int | None = None
    arena: str | None = None
    comm_per_agent: float = 0.0  # comm actions taken in the episode, summed over agents, / n_agents


def reaches_target(team_coverage: Any, target: float) -> Any:
    """Whether team coverage (a float or an array) has reached ``target``, up to float
    rounding (a share summed from cell counts may miss 0.9 by one ulp)."""
    return team_coverage >= target - 1e-12


def steps_to_target(team_coverage_curve: Sequence[float], target: float) -> int | None:
    """First step (1-based; index 0 of the curve is after step 1) whose team coverage reaches
    ``target``, or None."""
    for t, c in enumerate(team_coverage_curve):
        if reaches_target(c, target):
            return t + 1
    return None


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std())


def summarize(episodes: Sequence[EpisodeResult]) -> dict[str, float]:
    """Table 5 columns. n_steps statistics are over the episodes that reached the target (the
    others have no n_steps); 𝒥 and D_shared over all episodes, at their end; robustness is the
    share that reached the target. Standard deviations are population (ddof 0)."""
    steps = [e.n_steps for e in episodes if e.reached and e.n_steps is not None]
    n_mean, n_std = _mean_std(steps)
    j_mean, j_std = _mean_std([e.jaccard for e in episodes])
    d_mean, d_std = _mean_std([e.d_shared for e in episodes])
    return {
        "episodes": len(episodes),
        "n_steps_mean": n_mean, "n_steps_std": n_std,
        "jaccard_mean": j_mean, "jaccard_std": j_std,
        "d_shared_mean": d_mean, "d_shared_std": d_std,
        "robustness": (len(steps) / len(episodes)) if episodes else math.nan,
        "final_coverage_mean": _mean_std([e.final_coverage for e in episodes])[0],
        "comm_per_agent_mean": _mean_std([e.comm_per_agent for e in episodes])[0],
    }


def pareto_front(costs: Sequence[Sequence[float]]) -> list[int]:
    """Indices of the non-dominated points when every coordinate is to be minimized (e.g.
    ``(comm actions per agent, n_steps)``): no other point is <= in all and < in one. Points with a
    NaN coordinate are never on the front."""
    if len(costs) == 0:
        return []
    a = np.asarray(costs, dtype=np.float64).reshape(len(costs), -1)
    ok = ~np.isnan(a).any(axis=1)
    front = []
    for i in np.flatnonzero(ok):
        others = a[ok]
        dominated = ((others <= a[i]).all(axis=1) & (others < a[i]).any(axis=1)).any()
        if not dominated:
            front.append(int(i))
    return front
