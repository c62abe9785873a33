"""Rows of the arena scene for one block: agents and their squares, trajectories, network
links, merges, and (TurtleBot3 world) laser hits and robot headings.

Same conventions as :mod:`explore_viz.record._state_rows`: ``send(path, rows, columns)``
logs the given rows of the block at their steps; positions are scene units (one cell).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from explore_viz.record import style
from explore_viz.record._arrow import column, packed_colors, ragged, strips, vec2
from explore_viz.record._block import Block
from explore_viz.record._episode import Episode
from explore_viz.record._state_rows import Send

TRAJECTORY_BLOCK = 32  # moves per frozen trajectory block (see trajectory_rows)
SCAN_RANGE_MAX = 3.5  # m, LDS-01: beams at or beyond this hit nothing


def scene_positions(ep: Episode, blk: Block, c: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Scene positions ``[c, N, 2]`` of the block's rows, and the robots' yaw ``[c, N]`` (None
    in the grid world)."""
    m = ep.meta
    raw = blk.raw[:c]
    if m.has_poses:
        return style.metres_to_scene(raw[:, :, :2], m.n, m.cell_size), raw[:, :, 2].copy()
    return style.cell_to_scene(raw[:, :, :2], m.n), None


def pair_segments(pairs: np.ndarray, pos: np.ndarray, iu0: np.ndarray, iu1: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """For rows of symmetric pair matrices ``[R, N, N]``: the 2-point segments between the
    paired agents' positions ``[R, N, 2]`` (flat points) and the segment count per row."""
    sel = pairs[:, iu0, iu1]  # [R, P]
    r_idx, p_idx = np.nonzero(sel)
    pts = np.stack([pos[r_idx, iu0[p_idx]], pos[r_idx, iu1[p_idx]]], axis=1).reshape(-1, 2)
    return pts, sel.sum(axis=1)


def _segments(component: str, pts: np.ndarray) -> pa.Array:
    return strips(component, pts, np.full(len(pts) // 2, 2))


def agent_rows(ep: Episode, blk: Block, c: int, pos: np.ndarray, send: Send) -> np.ndarray:
    """Agents, detection and comm squares at the rows where an agent moved (all at an episode's
    first row); returns ``moved[row, agent]``."""
    n_agents = len(ep.meta.agents)
    force = blk.force[:c]
    prevpos = np.concatenate([ep.pos[None] if ep.pos is not None else pos[:1] + 1.0, pos[:-1]])
    moved = (pos != prevpos).any(axis=2)
    moved[force] = True
    move_rows = np.flatnonzero(moved.any(axis=1))
    if len(move_rows):
        lengths = np.full(len(move_rows), n_agents)
        flat = pos[move_rows].reshape(-1, 2)
        send("/arena/agents", move_rows, [column("Points2D:positions", vec2("Points2D:positions", flat),
                                                 lengths, len(move_rows))])
        centers = vec2("Boxes2D:centers", flat)
        send("/arena/detection", move_rows, [column("Boxes2D:centers", centers, lengths, len(move_rows))])
        send("/arena/comm_range", move_rows, [column("Boxes2D:centers", centers, lengths, len(move_rows))])
    trajectory_rows(ep, pos, moved, force, send)
    ep.pos = pos[-1].copy()
    return moved


def trajectory_rows(ep: Episode, pos: np.ndarray, moved: np.ndarray, force: np.ndarray, send: Send) -> None:
    """Trajectories cost O(1) per step instead of O(t): ``recent`` holds each agent's path
    since its frozen point (at most TRAJECTORY_BLOCK moves); when an agent's recent part
    reaches TRAJECTORY_BLOCK moves, every path so far is logged once into ``frozen``."""
    c, n_agents = moved.shape
    rows = np.flatnonzero(moved.any(axis=1))
    if not len(rows):
        return
    first = 0
    if force[0]:  # an episode's reset row (always row 0: log_reset hands off first) starts the trail
        seed = ep.seed_trail or [pos[0, k: k + 1] for k in range(n_agents)]
        ep.seed_trail = None
        width = max(256, 2 * c + max(len(x) for x in seed))
        ep.trail = np.zeros((n_agents, width, 2), np.float32)
        for k, x in enumerate(seed):
            ep.trail[k, : len(x)] = x
        ep.trail_len = np.array([len(x) for x in seed], np.int64)
        ep.frozen = ep.trail_len - 1  # the path so far is frozen (empty for a fresh episode)
        first = 1
    add = moved.copy()
    add[:first] = False
    need = int(ep.trail_len.max()) + int(add.sum(axis=0).max()) + 1
    if ep.trail.shape[1] < need:
        grown = np.zeros((n_agents, max(need, 2 * ep.trail.shape[1]), 2), np.float32)
        grown[:, : ep.trail.shape[1]] = ep.trail
        ep.trail = grown
    for k in range(n_agents):  # append every new point at once, per agent
        new = pos[add[:, k], k]
        ep.trail[k, ep.trail_len[k]: ep.trail_len[k] + len(new)] = new
    lens = ep.trail_len[None, :] + np.cumsum(add, axis=0)  # [c, N] after each row
    # freezing is sequential (it resets the recent part): jump from one freeze to the next
    frozen = ep.frozen.copy()
    starts = np.empty((c, n_agents), np.int64)
    starts[:first] = frozen
    fro_rows: list[int] = []
    i = first
    while i < c:
        over = ((lens[i:] - 1 - frozen).max(axis=1) >= TRAJECTORY_BLOCK).nonzero()[0]
        j = c if not len(over) else i + int(over[0])
        starts[i:j] = frozen
        if j == c:
            break
        frozen = lens[j] - 1
        starts[j] = frozen
        fro_rows.append(j)
        i = j + 1
    ep.trail_len, ep.frozen = lens[-1].copy(), frozen.copy()
    width = ep.trail.shape[1]
    flat_trail = ep.trail.reshape(-1, 2)
    base = (np.arange(n_agents) * width)[None, :]

    def paths(st: np.ndarray, ln: np.ndarray) -> list:
        idx = ragged((st + base).reshape(-1), ln.reshape(-1))
        arr = strips("LineStrips2D:strips", flat_trail[idx], ln.reshape(-1))
        return [column("LineStrips2D:strips", arr, np.full(len(st), n_agents), len(st))]

    send("/arena/trajectories/recent", rows, paths(starts[rows], lens[rows] - starts[rows]))
    if fro_rows:
        fr = np.array(fro_rows)
        send("/arena/trajectories/frozen", fr, paths(np.zeros((len(fr), n_agents), np.int64), lens[fr]))
    if first and 0 not in fro_rows:  # an episode starts with its path so far (fresh: none) frozen
        ln = np.where(lens[0] > 1, lens[0], 0)
        send("/arena/trajectories/frozen", np.array([0]), paths(np.zeros((1, n_agents), np.int64), ln[None, :]))


def network_rows(ep: Episode, blk: Block, c: int, pos: np.ndarray, moved: np.ndarray, send: Send) -> None:
    """Direct links coloured by network, where a link, a network or a position changed; gold
    merge lines at the rows with exchanges and at the first row after them (empty)."""
    n_agents = len(ep.meta.agents)
    links, nets = blk.links[:c], blk.net[:c]
    prevl = np.concatenate([ep.links[None] if ep.links is not None else ~links[:1], links[:-1]])
    prevn = np.concatenate([ep.net[None] if ep.net is not None else nets[:1] - 1, nets[:-1]])
    net_change = moved.any(axis=1) | (links != prevl).any(axis=(1, 2)) | (nets != prevn).any(axis=1)
    ep.links, ep.net = links[-1].copy(), nets[-1].copy()
    iu0, iu1 = np.triu_indices(n_agents, k=1)
    link_rows = np.flatnonzero(net_change)
    if len(link_rows):
        pts, cnt = pair_segments(links[link_rows], pos[link_rows], iu0, iu1)
        colors = style.agent_colors(n_agents)[nets[link_rows][:, iu0][links[link_rows][:, iu0, iu1]]]
        send("/arena/links", link_rows, [
            column("LineStrips2D:strips", _segments("LineStrips2D:strips", pts), cnt, len(link_rows)),
            column("LineStrips2D:colors", packed_colors(colors), cnt, len(link_rows))])
    merged = blk.merged[:c] | blk.merged[:c].transpose(0, 2, 1)
    has_merge = merged.any(axis=(1, 2))
    prev_merge = np.concatenate([[ep.merging], has_merge[:-1]])
    merge_rows = np.flatnonzero(has_merge | prev_merge | blk.force[:c])
    if len(merge_rows):
        pts, cnt = pair_segments(merged[merge_rows], pos[merge_rows], iu0, iu1)
        send("/arena/merges", merge_rows, [
            column("LineStrips2D:strips", _segments("LineStrips2D:strips", pts), cnt, len(merge_rows))])
    ep.merging = bool(has_merge[-1])


def robot_rows(ep: Episode, blk: Block, c: int, pos: np.ndarray, yaw: np.ndarray, send: Send) -> None:
    """TurtleBot3 world: every row's laser hit points (per robot) and robot headings."""
    m = ep.meta
    n_agents = len(m.agents)
    all_rows = np.arange(c)
    if m.has_scans:
        beams = blk.scans.shape[2]
        ang0 = np.deg2rad(np.arange(beams, dtype=np.float32) * (360.0 / beams))
        for k, a in enumerate(m.agents):
            r = blk.scans[:c, k]
            hit = np.isfinite(r) & (r > 0) & (r < SCAN_RANGE_MAX)
            px = pos[:, k, 0] * m.cell_size  # the robot back in metres from its scene coords
            py = (m.n - pos[:, k, 1]) * m.cell_size
            ang = yaw[:, k, None] + ang0[None, :]
            dist = np.where(hit, r, 0.0)
            x = px[:, None] + dist * np.cos(ang)
            y = py[:, None] + dist * np.sin(ang)
            pts = style.metres_to_scene(np.stack([x[hit], y[hit]], axis=1), m.n, m.cell_size)
            send(f"/arena/scans/{a}", all_rows, [column("Points2D:positions", vec2("Points2D:positions", pts),
                                                        hit.sum(axis=1), c)])
    vec = np.stack([np.cos(yaw), -np.sin(yaw)], axis=2) * 1.5  # scene v points down
    lengths = np.full(c, n_agents)
    send("/arena/robots", all_rows, [
        column("Arrows2D:origins", vec2("Arrows2D:origins", pos.reshape(-1, 2)), lengths, c),
        column("Arrows2D:vectors", vec2("Arrows2D:vectors", vec.reshape(-1, 2)), lengths, c)])
    if m.has_estimate:
        estimate_rows(ep, blk, c, pos, send)


def estimate_rows(ep: Episode, blk: Block, c: int, pos: np.ndarray, send: Send) -> None:
    """Robots that localize themselves: the pose each believes (a ghost arrow), the line from the
    true pose to it, and each robot's position error in metres."""
    m = ep.meta
    n_agents = len(m.agents)
    all_rows = np.arange(c)
    est = blk.est[:c]
    est_pos = style.metres_to_scene(est[:, :, :2], m.n, m.cell_size)
    vec = np.stack([np.cos(est[:, :, 2]), -np.sin(est[:, :, 2])], axis=2) * 1.5
    lengths = np.full(c, n_agents)
    send("/arena/robots_estimated", all_rows, [
        column("Arrows2D:origins", vec2("Arrows2D:origins", est_pos.reshape(-1, 2)), lengths, c),
        column("Arrows2D:vectors", vec2("Arrows2D:vectors", vec.reshape(-1, 2)), lengths, c)])
    segments = np.stack([pos, est_pos], axis=2).reshape(-1, 2)  # per row and robot: true -> estimate
    send("/arena/pose_error", all_rows, [column("LineStrips2D:strips", _segments("LineStrips2D:strips", segments),
                                                lengths, c)])
    error = np.hypot(*(est[:, :, :2] - blk.raw[:c, :, :2]).transpose(2, 0, 1)).astype(np.float64)
    send("/metrics/pose_error", all_rows, [column("Scalars:scalars", pa.array(error.reshape(-1)), lengths, c)])
