"""Capture: one step of an env into a row of a block (what ``Recorder.log_step`` costs the run).

Two ways in: ``fast_row`` / ``fast_reset_row`` for an env with a batched core (B = 1), read
straight from its arrays, and ``generic_row`` for any env with the documented views (maps,
positions or robot poses, links, coverage; TurtleBot3: scans, sim_time). Both give the same rows.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from explore_viz.env.core import network_of, team_coverage_of
from explore_viz.env.grid import network_ids
from explore_viz.env.metrics import reaches_target
from explore_viz.record._block import Block

# (block field, core info key): per-step infos written at the hand-off (settle)
_INFO_FIELDS = (("merged", "exchange"), ("collided", "collided"), ("net", "network"), ("gain", "comm_gain"),
                ("team", "team_coverage"), ("cov", "coverage"), ("dsh", "d_shared"), ("action", "actions"))


def fast_row(blk: Block, i: int, t: int, env_step: int, info: dict[str, Any],
             rewards: list[float] | None, core_views: tuple[np.ndarray, ...],
             in_flight: np.ndarray | None = None) -> None:
    """Row i from a batched core: what it updates in place -- maps, positions, links, failed
    links, the in-flight count of ``in_flight`` (its ``inflight_valid[0]``; None: no latency) --
    is copied now (``core_views``: its B = 0 arrays as ``Block.row_views`` shapes them); its info
    arrays and the rewards are fresh objects every step, kept by reference and written into
    the block all at once at the hand-off (``settle``: a few array ops per block instead of a
    dozen per step). Profiled: work here runs ~2x slower between env steps than in a loop of
    its own; the maps copy is ~4 µs of a ~50 µs step."""
    for dst, src in zip(blk.row_views(i), core_views):
        np.copyto(dst, src)
    blk.in_flight[i] = 0 if in_flight is None else np.count_nonzero(in_flight)
    blk.end[i] = None
    blk.pending.append((i, t, env_step, info, rewards))
    notes = blk.notes[i]
    if notes:
        notes.clear()


def fast_reset_row(blk: Block, i: int, t: int, env_step: int, core: Any,
                   core_views: tuple[np.ndarray, ...], in_flight: np.ndarray | None = None) -> None:
    """An episode's first row (or a recording's) from a batched core: what ``generic_row``
    reads through the env's views, without its per-agent calls."""
    for dst, src in zip(blk.row_views(i), core_views):
        np.copyto(dst, src)
    coverage = core.coverage[0]
    blk.merged[i] = False
    blk.in_flight[i] = 0 if in_flight is None else np.count_nonzero(in_flight)
    blk.collided[i] = False
    blk.net[i] = network_of(core.reach[0])
    blk.gain[i] = 0
    blk.action[i] = -1
    blk.cov[i] = coverage
    blk.rew[i] = np.nan
    blk.team[i] = team_coverage_of(coverage)
    blk.dsh[i] = core.d_shared[0]
    blk.step[i] = t
    blk.env_step[i] = env_step
    blk.sim[i] = 0.0
    blk.end[i] = None
    blk.notes[i] = []


def settle(blk: Block) -> None:
    """Write the kept per-step infos of ``fast_row`` rows into the block."""
    pending = blk.pending
    if not pending:
        return
    first, count = pending[0][0], len(pending)
    rows: Any = slice(first, first + count)
    if pending[-1][0] != first + count - 1:  # not one run of rows (a reset row in between)
        rows = np.fromiter((p[0] for p in pending), np.int64, count)
    infos = [p[3] for p in pending]
    for field, key in _INFO_FIELDS:
        getattr(blk, field)[rows] = np.concatenate([info[key] for info in infos])  # each [1, ...]: B = 1
    blk.force[rows] = False
    blk.step[rows] = np.fromiter((p[1] for p in pending), np.int64, count)
    blk.env_step[rows] = np.fromiter((p[2] for p in pending), np.int64, count)
    rewards = [p[4] for p in pending]
    if None in rewards:
        nan = [np.nan] * blk.rew.shape[1]
        rewards = [nan if r is None else r for r in rewards]
    blk.rew[rows] = rewards
    pending.clear()


def generic_row(blk: Block, i: int, t: int, env_step: int, env: Any, agents: Sequence[str],
                actions: Mapping[str, int] | None, rewards: Mapping[str, float] | None,
                infos: Mapping[str, Mapping[str, Any]] | None,
                observations: Mapping[str, Mapping[str, np.ndarray]] | None,
                *, poses: bool, scans: bool, sim_time: bool) -> None:
    """Row i from the env's documented views; ``infos`` None: reset row or recording start."""
    n = int(env.config.grid_size)
    maps = blk.maps[:, i].reshape(len(agents), 3, n, n)  # a view into the block
    if observations is not None:
        for k, a in enumerate(agents):
            maps[k] = observations[a]["observation"]
    else:
        for k, a in enumerate(agents):
            maps[k, 0] = env.agent_specific_map(a)
            maps[k, 1] = env.collaborative_map(a)
            maps[k, 2] = env.transmission_map(a)
    if poses:
        robot_poses = env.robot_poses
        blk.raw[i] = [tuple(robot_poses[a][:3]) for a in agents]
    else:
        p = env.positions
        blk.raw[i] = [(*p[a], 0.0) for a in agents]
    if scans:
        laser = env.scans
        for k, a in enumerate(agents):
            blk.scans[i, k] = laser[a]
    blk.links[i] = env.links
    failed = getattr(env, "failed_links", None)  # envs without comm_loss have none
    blk.failed[i] = False if failed is None else failed
    blk.in_flight[i] = int(getattr(env, "messages_in_flight", 0))
    blk.merged[i] = False
    if infos is not None:
        index = {a: k for k, a in enumerate(agents)}
        for k, a in enumerate(agents):
            inf = infos[a]
            blk.cov[i, k] = inf["coverage"]
            blk.net[i, k] = inf["network"]
            blk.gain[i, k] = inf.get("comm_gain", 0)
            blk.collided[i, k] = inf.get("collided", False)
            x = inf.get("action")
            blk.action[i, k] = -1 if x is None else x
            for b in inf.get("merged_with") or ():
                blk.merged[i, k, index[b]] = True
    else:
        blk.cov[i] = coverages(env, agents)
        blk.net[i] = network_ids(np.asarray(env.links, bool))
        blk.gain[i] = 0
        blk.collided[i] = False
        blk.action[i] = [int(actions[a]) for a in agents] if actions is not None else -1
    blk.rew[i] = np.nan if rewards is None else [rewards[a] for a in agents]
    blk.team[i] = env.team_coverage
    blk.dsh[i] = env.d_shared
    blk.step[i] = t
    blk.env_step[i] = env_step
    blk.sim[i] = float(env.sim_time) if sim_time else 0.0
    blk.end[i] = None
    robot = getattr(env, "collided_robot", None)
    blk.notes[i] = [] if robot is None else [(f"step {env_step}: {robot} in contact (robot collision)", "WARN")]


def episode_over(env: Any, terminations: Mapping[str, bool] | None,
                 truncations: Mapping[str, bool] | None) -> str | None:
    """"terminated", "truncated" or None; inferred from coverage and max_steps when the caller
    gave neither."""
    if terminations is not None and any(terminations.values()):
        return "terminated"
    if truncations is not None and any(truncations.values()):
        return "truncated"
    if terminations is None and truncations is None:
        cfg = env.config
        if reaches_target(float(env.team_coverage), float(cfg.coverage_target)):
            return "terminated"
        if int(env.step_count) >= int(cfg.max_steps):
            return "truncated"
    return None


def dedupe(points: np.ndarray) -> np.ndarray:
    """Drop consecutive repeats (stays) from a path of scene points."""
    if len(points) < 2:
        return points
    keep = np.concatenate([[True], (points[1:] != points[:-1]).any(axis=1)])
    return points[keep]


def agent_names(env: Any) -> list[str]:
    names = getattr(env, "possible_agents", None)
    return list(names) if names else list(env.config.agent_names)


def coverages(env: Any, agents: Sequence[str]) -> list[float]:
    cov = getattr(env, "coverage", None)
    if isinstance(cov, Mapping):
        return [float(cov[a]) for a in agents]
    free = max(int((np.asarray(env.arena) == 0).sum()), 1)
    return [float((np.asarray(env.collaborative_map(a)) == 0).sum()) / free for a in agents]
