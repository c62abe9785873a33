"""Capture: one step of an env into a row of a block (what ``Recorder.log_step`` costs the run).

Two ways in: ``fast_row`` / ``fast_reset_row`` for an env with a batched core (B = 1), read
straight from its arrays, and ``generic_row`` for any env with the documented views (maps,
positions or robot poses, links, coverage; TurtleBot3: scans, sim_time). Both give the same rows.
"""

from __future__ import annotations

from operator import itemgetter
from typing import Any, Mapping, Sequence

import numpy as np

from explore_viz.env.core import network_of, team_coverage_of
from explore_viz.env.grid import direct_links, network_ids
from explore_viz.env.interface import ExplorationWorld
from explore_viz.env.metrics import reaches_target
from explore_viz.record._block import Block

# The block fields written at the hand-off (settle) from the core's per-step info arrays, and
# the info keys they come from (team coverage follows from coverage there)
_INFO_FIELDS = ("merged", "collided", "net", "gain", "cov", "dsh", "action")
step_info = itemgetter("exchange", "collided", "network", "comm_gain", "coverage", "d_shared", "actions")
"""The core's per-step info arrays a fast row keeps (``fast_row``'s ``info``): a tuple of arrays,
which Python's garbage collector does not track -- keeping the info dicts themselves until the
hand-off cost ~3-6 µs per step in collections (measured under the frontier baseline)."""


def fast_row(blk: Block, i: int, t: int, env_step: int, info: tuple[np.ndarray, ...],
             rewards: tuple[float, ...] | None, core_views: tuple[np.ndarray, ...],
             in_flight: np.ndarray | None = None) -> None:
    """Row i from a batched core: what it updates in place is copied now (``core_views``: its
    B = 0 maps and positions, and its links and failed links when they cannot be told from the
    positions -- see ``settle`` -- in ``Block.row_views`` order), and the in-flight count of
    ``in_flight`` (its ``inflight_valid[0]``; None: no latency); its info arrays and the
    rewards are fresh objects every step, kept by reference and written into the block all at
    once at the hand-off (``settle``: a few array ops per block instead of a dozen per step).
    Rows' ends and notes are cleared after each hand-off (``Block.clear_events``), not here.
    Profiled: work here runs ~2x slower between env steps than in a loop of its own; the maps
    copy is ~5 µs of a ~60 µs step. ``info``: ``step_info(core.last_info)``."""
    for dst, src in zip(blk.row_views(i), core_views):
        np.copyto(dst, src)
    if in_flight is not None:
        blk.in_flight[i] = np.count_nonzero(in_flight)
    blk.pending.append((i, t, env_step, info, rewards))


def fast_reset_row(blk: Block, i: int, t: int, env_step: int, core: Any,
                   in_flight: np.ndarray | None = None) -> None:
    """An episode's first row (or a recording's) from a batched core: what ``generic_row``
    reads through the env's views, without its per-agent calls."""
    for dst, src in zip(blk.row_views(i), (core.maps[0].reshape(blk.maps.shape[1], -1), core.positions[0],
                                            core.links[0], core.failed_links[0])):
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


def settle(blk: Block, comm_pad: int | None = None, in_flight: bool = False) -> None:
    """Write the kept per-step infos of ``fast_row`` rows into the block. ``comm_pad`` given:
    the rows' links were not copied (no link can fail): they are the positions' direct links
    (``grid.direct_links``, the link rule), and no link failed. ``in_flight`` False: no
    latency, no message in flight."""
    pending = blk.pending
    if not pending:
        return
    first, count = pending[0][0], len(pending)
    rows: Any = slice(first, first + count)
    if pending[-1][0] != first + count - 1:  # not one run of rows (a reset row in between)
        rows = np.fromiter((p[0] for p in pending), np.int64, count)
    for field, arrays in zip(_INFO_FIELDS, zip(*[p[3] for p in pending])):
        getattr(blk, field)[rows] = np.concatenate(arrays)  # each [1, ...]: B = 1
    blk.team[rows] = team_coverage_of(blk.cov[rows])
    blk.force[rows] = False
    blk.step[rows] = np.fromiter((p[1] for p in pending), np.int64, count)
    blk.env_step[rows] = np.fromiter((p[2] for p in pending), np.int64, count)
    rewards = [p[4] for p in pending]
    if None in rewards:
        nan = [np.nan] * blk.rew.shape[1]
        rewards = [nan if r is None else r for r in rewards]
    blk.rew[rows] = rewards
    if comm_pad is not None:
        blk.links[rows] = direct_links(blk.raw[rows, :, :2], comm_pad)
        blk.failed[rows] = False
    if not in_flight:
        blk.in_flight[rows] = 0
    pending.clear()


def generic_row(blk: Block, i: int, t: int, env_step: int, env: ExplorationWorld, agents: Sequence[str],
                actions: Mapping[str, int] | None, rewards: Mapping[str, float] | None,
                infos: Mapping[str, Mapping[str, Any]] | None,
                observations: Mapping[str, Mapping[str, np.ndarray]] | None,
                *, poses: bool, scans: bool, sim_time: bool) -> None:
    """Row i from the env's documented views; ``infos`` None: reset row or recording start."""
    n = int(env.config.grid_size)
    maps = blk.maps[i].reshape(len(agents), 3, n, n)  # a view into the block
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
        estimated = env.estimated_poses
        blk.est[i] = np.nan if estimated is None else [tuple(estimated[a][:3]) for a in agents]
    else:
        p = env.positions
        blk.raw[i] = [(*p[a], 0.0) for a in agents]
    if scans:
        laser = env.scans
        for k, a in enumerate(agents):
            blk.scans[i, k] = laser[a]
    blk.links[i] = env.links
    blk.failed[i] = env.failed_links
    blk.in_flight[i] = int(env.messages_in_flight)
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
    robot = env.collided_robot
    if robot is not None:
        blk.notes[i].append((f"step {env_step}: {robot} in contact (robot collision)", "WARN"))


def episode_over(env: ExplorationWorld, terminations: Mapping[str, bool] | None,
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


def agent_names(env: ExplorationWorld) -> list[str]:
    return list(env.possible_agents)


def coverages(env: ExplorationWorld, agents: Sequence[str]) -> list[float]:
    cov = env.coverage
    return [float(cov[a]) for a in agents]
