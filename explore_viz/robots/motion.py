"""Which robot moves when, in one RL step: the grid's move rule first, then an order that keeps
every pair of robots apart while they drive.

The grid's own rule (``kernels.resolve_moves`` on an obstacle-free arena, so only other agents
count) cancels moves onto a cell another robot ends on and swaps: those robots stay and the move
counts as failed (collision reward), as in the grid env; following an agent into the cell it
leaves, diagonal crossings and rotations of three or more agents succeed there, and so they must
here. Moves out of the arena are left to the walls. Paths that would pass closer than the
clearance are then ordered: a robot entering a cell another robot is leaving waits for it,
crossing robots go in index order. A set of robots that wait for each other in a circle (a
rotation: each robot moves into the next one's cell) cannot be ordered: it drives in lockstep
instead — all turn to face their goals, then all drive at speeds proportional to their path
lengths, so each robot is always the same share of the way along its straight path as the
others. That is done only when those synchronized straight paths keep every pair of them at
least ``2 r + lockstep_margin`` apart (checked exactly enough, at 201 instants); otherwise (e.g.
two of them crossing the same square's diagonals at once) the rotation's moves fail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from explore_viz.env import kernels
from explore_viz.env.grid import ACTION_DELTAS, N_MOVES, STAY
from explore_viz.robots.controller import ControllerConfig, wrap_angle


@dataclass
class MovePlan:
    """``failed[k]``: robot k's move is refused (it stays, collision reward); ``waits[k]``: robots
    whose moves must finish before k starts; ``groups``: rotations driven in lockstep (a member's
    ``waits`` are those of the whole group, from outside it)."""

    failed: np.ndarray
    waits: list[set[int]]
    groups: list[list[int]] = field(default_factory=list)


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest distance between segments p0-p1 and q0-q1 (2-D)."""
    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    d1, d2 = cross(q0, q1, p0), cross(q0, q1, p1)
    d3, d4 = cross(p0, p1, q0), cross(p0, p1, q1)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0  # proper crossing

    def point_seg(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        ab = b - a
        t = 0.0 if not ab.any() else float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
        return float(np.hypot(*(p - a - t * ab)))

    return min(point_seg(p0, q0, q1), point_seg(p1, q0, q1), point_seg(q0, p0, p1), point_seg(q1, p0, p1))


def lockstep_gap(start: np.ndarray, goal: np.ndarray, samples: int = 201) -> float:
    """Smallest distance between any two robots (``start``/``goal`` ``[M, 2]`` metres) that drive
    their straight paths in lockstep (all at the same share of their path at every instant)."""
    t = np.linspace(0.0, 1.0, samples)[:, None, None]
    p = start[None] + t * (goal - start)[None]  # [T, M, 2]
    d = np.hypot(*(p[:, :, None, :] - p[:, None, :, :]).transpose(3, 0, 1, 2))  # [T, M, M]
    iu = np.triu_indices(len(start), k=1)
    return float(d[:, iu[0], iu[1]].min())


def _follow_order(label: np.ndarray, waits: list[set[int]]) -> dict[int, int]:
    """Rank of each set of followers (``label`` per robot) in an order where a robot comes after
    every robot it follows (Kahn's algorithm on the condensed graph, lowest robot index first)."""
    comps = sorted(set(label.tolist()), key=lambda c: int(np.flatnonzero(label == c)[0]))
    after = {c: {int(label[m]) for k in np.flatnonzero(label == c) for m in waits[k]} - {c} for c in comps}
    rank: dict[int, int] = {}
    while len(rank) < len(comps):
        c = next(c for c in comps if c not in rank and after[c] <= set(rank))
        rank[c] = len(rank)
    return rank


def plan_moves(pos: np.ndarray, act: np.ndarray, n: int, cell_size: float, clearance: float,
               lockstep_clearance: float) -> MovePlan:
    """Plan one step's moves for robots on cells ``pos [N, 2] (y, x)`` taking ``act [N]``."""
    N, l = len(pos), cell_size
    target = pos + ACTION_DELTAS[act]
    inside = ((target >= 0) & (target < n)).all(axis=1)
    probe = np.where((act < N_MOVES) & ~inside, STAY, act).astype(np.int64)
    new_pos = np.empty_like(pos)
    failed = np.zeros(N, dtype=bool)
    kernels.resolve_moves(np.zeros((n, n), dtype=np.uint8), pos, probe, new_pos, failed)
    moving = (act < N_MOVES) & ~failed
    start = (pos[:, ::-1] + 0.5) * l
    goal = (target[:, ::-1] + 0.5) * l
    waits: list[set[int]] = [set() for _ in range(N)]
    idx = np.flatnonzero(moving).tolist()
    crossing: list[tuple[int, int]] = []
    for a_i, i in enumerate(idx):
        for j in idx[a_i + 1:]:
            if np.hypot(*(goal[j] - start[i])) < clearance:
                waits[j].add(i)  # j follows i into the cell i leaves
            elif np.hypot(*(goal[i] - start[j])) < clearance:
                waits[i].add(j)
            elif segment_distance(start[i], goal[i], start[j], goal[j]) < clearance:
                crossing.append((i, j))
    # Circles of followers (strongly connected sets: rotations) drive in lockstep, or fail.
    rows = [k for k in range(N) for _ in waits[k]]
    cols = [m for k in range(N) for m in waits[k]]
    graph = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(N, N))
    _, label = connected_components(graph, directed=True, connection="strong")
    rank = _follow_order(label, waits)
    for i, j in crossing:  # crossing paths: in the followers' order (then index), never a circle
        if label[i] != label[j]:
            (waits[j] if rank[label[i]] < rank[label[j]] else waits[i]).add(i if rank[label[i]] < rank[label[j]] else j)
    groups: list[list[int]] = []
    for lab in np.unique(label):
        members = np.flatnonzero(label == lab).tolist()
        if len(members) < 2:
            continue
        if lockstep_gap(start[members], goal[members]) >= lockstep_clearance:
            groups.append(members)
        else:
            failed[members] = True
    # A robot following one whose move just failed would drive into it: fail it too, and so on.
    changed = True
    while changed:
        changed = False
        for k in np.flatnonzero(moving & ~failed).tolist():
            if any(failed[m] and moving[m] for m in waits[k]
                   if np.hypot(*(goal[k] - start[m])) < clearance):
                failed[k] = changed = True
        for g in groups:  # a rotation goes whole or not at all
            if failed[g].any() and not failed[g].all():
                failed[g] = changed = True
    for k in range(N):
        waits[k] = {m for m in waits[k] if not failed[m]}
    groups = [g for g in groups if not failed[g].any()]
    for g in groups:  # a group starts when every robot outside it that one member waits for is done
        outside = set().union(*(waits[k] for k in g)) - set(g)
        for k in g:
            waits[k] = set(outside)
    return MovePlan(failed=failed, waits=waits, groups=groups)


class Lockstep:
    """Drives one rotation group: every member turns to face its goal (to within
    ``ALIGN_TOLERANCE``), then, from the next tick on, all drive straight at speeds proportional
    to their path lengths (Algorithm 4's proportional slow-down, scaled the same way), so they
    stay at the same share of their paths."""

    ALIGN_TOLERANCE = 0.005  # rad: 3.5 mm off a 0.71 m diagonal
    ALIGN_GAIN = 2.0  # 1/s: omega = gain * heading error (clamped to the robot's limit)

    def __init__(self, members: list[int], poses: list[tuple[float, float, float]],
                 goals: list[list[float]]) -> None:
        self.members = list(members)
        self.goal = {k: (goals[k][0], goals[k][1]) for k in members}
        self.length = {k: math.hypot(goals[k][0] - poses[k][0], goals[k][1] - poses[k][1]) for k in members}
        self.longest = max(max(self.length.values()), 1e-9)
        self.aligned: set[int] = set()
        self.drive_from: int | None = None

    def command(self, k: int, x: float, y: float, yaw: float, tick: int,
                c: ControllerConfig) -> tuple[float, float, bool]:
        """``(v, omega, arrived)`` for member k at this tick."""
        gx, gy = self.goal[k]
        dist = math.hypot(gx - x, gy - y)
        if self.drive_from is None or tick < self.drive_from:
            e = wrap_angle(math.atan2(gy - y, gx - x) - yaw)
            if self.drive_from is None and abs(e) > self.ALIGN_TOLERANCE:
                self.aligned.discard(k)
                return 0.0, max(-c.max_angular, min(c.max_angular, self.ALIGN_GAIN * e)), False
            self.aligned.add(k)
            if self.drive_from is None and len(self.aligned) == len(self.members):
                self.drive_from = tick + 1  # everyone sets off on the same tick
            return 0.0, 0.0, False
        if dist <= c.zeta:
            return 0.0, 0.0, True
        return min(c.max_linear * self.length[k] / self.longest, c.k_v * dist), 0.0, False
