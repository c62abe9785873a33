"""Loop closure for scan-matching localization (opt-in: ``ScanMatchConfig(loop_closure=True)``,
a world's ``"realism": {"loop_closure": true}``).

Per robot, every scan its mapper integrates becomes a keyframe: the estimate then, the scan's
ranges and the others' estimated poses (to redo the mapper's and the field's robot filter).
Consecutive keyframes are joined by the estimate's relative motion, weighed by the odometry's
noise model over that stretch (less where the scans between were matched). When a keyframe's
estimate comes back within ``radius`` of keyframes older than ``min_age`` seconds, its scan is
registered against a local likelihood field drawn from those old keyframes alone (a search over
offsets and headings on a coarse field, then the matcher's Gauss-Newton), and a match that pins
all three pose directions and lies well on that submap adds a loop edge. The graph
(:mod:`explore_viz.robots.pose_graph`) is optimized, the estimate moved to its optimized pose, and
the robot's likelihood fields redrawn from every keyframe at its corrected pose; the caller
re-integrates its occupancy map from :meth:`LoopCloser.history` (slam_toolbox's loop closure
followed by a map rebuild).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from explore_viz.robots.controller import wrap_angle as wrap
from explore_viz.robots.likelihood_field import field_score, splat_scan, surface_information
from explore_viz.robots.localization import Localizer, match_scan
from explore_viz.robots.pose_graph import optimize, relative_pose
from explore_viz.robots.scan_surface import surface_normals, to_world


@dataclass(frozen=True)
class LoopClosureConfig:
    radius: float = 2.5  # m: old keyframes this near the current estimate are candidates
    min_age: float = 30.0  # s of simulated time a keyframe must be older than
    min_travel: float = 4.0  # m driven since a keyframe for it to close a loop (not the recent chain)
    submap_keyframes: int = 24  # old keyframes near (spread over time) drawn into the submap
    submap_half: float = 4.5  # m: half the side of the submap's field, centred on the estimate
    try_every: float = 2.0  # s between two loop searches of one robot
    search_xy: float = 0.8  # m either side, coarse search
    search_xy_step: float = 0.1
    search_heading: float = math.radians(6.0)
    search_heading_step: float = math.radians(1.5)
    min_points: int = 80  # points on the submap's surfaces a loop match needs
    min_information: float = 40.0  # points' worth of surface a direction needs to be constrained
    min_directions: int = 3  # directions a loop match must constrain (2: a lone wall would do)
    min_score: float = 0.6  # mean fine-field value under the matched points
    search_margin: float = 0.1  # mean field value a searched start must fit better by than the estimate
    min_correction: float = 0.02  # m (or its heading equivalent, 0.3°) below which nothing changes
    loop_weight: float = 0.05  # a loop match's information, relative to the point model's
    floor_sigma: tuple[float, float] = (0.002, 0.0005)  # m, rad: a consecutive edge's least σ
    matched_share: float = 0.1  # a matched stretch's variance, relative to odometry alone
    gate: float = 9.0  # chi² bound on a loop correction against the chain's drift since its anchor


@dataclass
class Keyframes:
    """One robot's keyframes: graph poses, the poses they were taken at (for the robot filter),
    ranges, the others' poses then, and the consecutive edges' measurement and information."""
    time: list[float] = field(default_factory=list)
    travel: list[float] = field(default_factory=list)  # m driven (estimate) up to the keyframe
    poses: list[np.ndarray] = field(default_factory=list)
    taken_at: list[np.ndarray] = field(default_factory=list)
    ranges: list[np.ndarray] = field(default_factory=list)
    everyone: list[np.ndarray] = field(default_factory=list)
    z: list[np.ndarray] = field(default_factory=list)  # edge i-1 -> i, for i >= 1
    info: list[np.ndarray] = field(default_factory=list)
    loops: list[tuple[int, int, np.ndarray, np.ndarray]] = field(default_factory=list)


@numba.njit(cache=True, nogil=True)
def best_offset(field: np.ndarray, res: float, px: np.ndarray, py: np.ndarray, pose: np.ndarray,
                half_xy: float, step_xy: float, half_th: float, step_th: float) -> np.ndarray:
    """The pose within ``±half_xy`` and ``±half_th`` of ``pose`` (a grid of steps) whose points
    score highest on ``field`` (correlative matching on a coarse field, Olson's idea)."""
    nxy = int(round(half_xy / step_xy))
    nth = int(round(half_th / step_th))
    best = pose.copy()
    best_score = -1.0
    trial = pose.copy()
    for it in range(-nth, nth + 1):
        trial[2] = pose[2] + it * step_th
        for ix in range(-nxy, nxy + 1):
            trial[0] = pose[0] + ix * step_xy
            for iy in range(-nxy, nxy + 1):
                trial[1] = pose[1] + iy * step_xy
                s = field_score(field, res, px, py, trial)
                if s > best_score:
                    best_score = s
                    best[:] = trial
    return best


class LoopCloser:
    """Keyframes, loop search and graph optimization for a :class:`Localizer`'s robots."""

    def __init__(self, localizer: Localizer, odometry_noise: tuple[float, float],
                 config: LoopClosureConfig | None = None) -> None:
        self.localizer = localizer
        self.config = config or LoopClosureConfig()
        self.noise = odometry_noise
        self.n = len(localizer.poses)
        m = localizer.matcher.config
        self.res_f, self.res_c = m.fine_resolution, m.coarse_resolution
        nf = int(math.ceil(2 * self.config.submap_half / self.res_f))
        nc = int(math.ceil(2 * self.config.submap_half / self.res_c))
        self.sub_fine = np.zeros((nf, nf), dtype=np.float32)
        self.sub_coarse = np.zeros((nc, nc), dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        self.frames = [Keyframes() for _ in range(self.n)]
        self.last_try = [-math.inf] * self.n
        self.matched_at = [(0, 0)] * self.n
        self.previous: list[np.ndarray | None] = [None] * self.n  # the chain's last keyframe pose
        self.closures = np.zeros(self.n, dtype=np.int64)  # loop edges that moved the graph
        self.loop_edges = np.zeros(self.n, dtype=np.int64)
        # loop searches by outcome, all robots: no candidate near, too few points, not matched,
        # weakly constrained, a poor fit, an edge that needed no correction, a closure
        self.outcomes = dict.fromkeys(("none near", "few points", "no match", "weak", "poor fit", "small",
                                       "implausible", "closed"), 0)

    def history(self, k: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Robot k's keyframes in order: (corrected pose, ranges, every robot's pose then with
        robot k's corrected), to re-integrate its map from."""
        f = self.frames[k]
        out = []
        for p, r, e in zip(f.poses, f.ranges, f.everyone):
            e = e.copy()
            e[k] = p
            out.append((p, r, e))
        return out

    def _edge_information(self, k: int, d: np.ndarray) -> np.ndarray:
        """A consecutive edge's information: the odometry's variance over the stretch ``d``,
        scaled down by the share of its scans that were matched."""
        m = self.localizer.matcher
        done = (int(m.matched[k]), int(m.unmatched[k]))
        matched, unmatched = done[0] - self.matched_at[k][0], done[1] - self.matched_at[k][1]
        self.matched_at[k] = done
        share = (unmatched + self.config.matched_share * matched) / max(matched + unmatched, 1)
        t, r = self.noise
        ds = math.hypot(d[0], d[1])
        fx, fth = self.config.floor_sigma
        var_xy = t * t * ds * share + fx * fx + (r * r * (abs(d[2]) + ds) * share) * ds * ds
        var_th = r * r * (abs(d[2]) + ds) * share + fth * fth
        return np.diag([1.0 / var_xy, 1.0 / var_xy, 1.0 / var_th])

    def add_keyframes(self, which: np.ndarray, scans: np.ndarray, time: float) -> list[int]:
        """Keyframes for robots ``which`` (their scans just integrated, at their current
        estimates); returns the robots whose graph a loop closure moved (their fields are redrawn
        and their estimates moved; the caller rebuilds their occupancy maps)."""
        poses = self.localizer.poses
        closed = []
        for k in np.asarray(which).tolist():
            f = self.frames[k]
            pose = poses[k].copy()
            travel = 0.0
            if self.previous[k] is not None:
                d = relative_pose(self.previous[k], pose)
                f.z.append(d)
                f.info.append(self._edge_information(k, d))
                travel = f.travel[-1] + math.hypot(d[0], d[1])
            f.time.append(time)
            f.travel.append(travel)
            f.poses.append(pose.copy())
            f.taken_at.append(pose.copy())
            f.ranges.append(np.array(scans[k], dtype=np.float32))
            f.everyone.append(poses.copy())
            self.previous[k] = pose
            if time - self.last_try[k] >= self.config.try_every and self._close(k, time):
                closed.append(k)
        return closed

    def _surface(self, k: int, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        f = self.frames[k]
        others = np.delete(f.everyone[i], k, axis=0)[:, :2].copy()
        return self.localizer.surface_at(f.ranges[i], f.taken_at[i], others)

    def _close(self, k: int, time: float) -> bool:
        c = self.config
        f = self.frames[k]
        i = len(f.poses) - 1
        old = [j for j in range(i) if f.time[j] <= time - c.min_age and f.travel[j] <= f.travel[i] - c.min_travel]
        if not old:
            return False
        here = f.poses[i]
        xy = np.array([f.poses[j][:2] for j in old])
        dist = np.hypot(*(xy - here[:2]).T)
        near = np.flatnonzero(dist <= c.radius)
        if not len(near):
            self.outcomes["none near"] += 1
            return False
        self.last_try[k] = time
        # the nearest keyframe anchors the loop; the submap spreads over all the near ones in time
        # (the nearest alone saw the same few surfaces from one spot)
        nearest = old[int(near[np.argmin(dist[near])])]
        spread = near[np.unique(np.linspace(0, len(near) - 1, min(len(near), c.submap_keyframes)).round().astype(int))]
        chosen = [nearest] + [old[j] for j in spread.tolist() if old[j] != nearest]
        origin = here[:2] - c.submap_half
        self.sub_fine[:] = 0.0
        self.sub_coarse[:] = 0.0
        m = self.localizer.matcher.config
        for j in chosen:
            px, py, joined, _ = self._surface(k, j)
            xs, ys = to_world(px, py, f.poses[j])
            xs, ys = xs - origin[0], ys - origin[1]
            splat_scan(self.sub_fine, self.res_f, m.fine_sigma, xs, ys, joined)
            splat_scan(self.sub_coarse, self.res_c, m.coarse_sigma, xs, ys, joined)
        px, py, joined, inner = self._surface(k, i)
        nx, ny = surface_normals(px, py, joined)
        px, py, nx, ny = px[inner], py[inner], nx[inner], ny[inner]
        if len(px) < c.min_points:
            self.outcomes["few points"] += 1
            return False
        start = np.array([c.submap_half, c.submap_half, here[2]])
        # from the estimate first; a searched start only where it fits clearly better (a similar
        # structure nearby otherwise wins the coarse search and gives a wrong loop)
        best, best_score = None, -1.0
        searched = best_offset(self.sub_coarse, self.res_c, px, py, start, c.search_xy, c.search_xy_step,
                               c.search_heading, c.search_heading_step)
        for trial, margin in ((start.copy(), 0.0), (searched, c.search_margin)):
            if match_scan(self.sub_coarse, self.res_c, self.sub_fine, self.res_f, px, py, nx, ny, trial,
                          1e-6, m.iterations, c.min_points, c.min_information):
                score = field_score(self.sub_fine, self.res_f, px, py, trial) / len(px)
                if score > best_score + margin:
                    best, best_score = trial, score
        if best is None:
            self.outcomes["no match"] += 1
            return False
        trial, score = best, best_score
        info = surface_information(self.sub_fine, self.res_f, px, py, nx, ny, trial)
        lam, vec = np.linalg.eigh(info)
        keep = lam >= c.min_information
        if keep.sum() < c.min_directions or score < c.min_score:
            self.outcomes["weak" if keep.sum() < c.min_directions else "poor fit"] += 1
            return False
        # the edge constrains only the directions the submap's surfaces pin (a lone wall: its
        # distance and the heading, not along it); the others are left to the chain
        basis = vec[:, keep]
        info = basis @ np.diag(lam[keep]) @ basis.T
        matched = np.array([trial[0] + origin[0], trial[1] + origin[1], wrap(trial[2])])
        delta = matched - here
        delta[2] = wrap(delta[2])
        delta = basis @ (basis.T @ delta)
        matched = here + delta
        anchor = chosen[0]
        if self._implausible(k, anchor, delta, info * (c.loop_weight / (m.point_sigma * m.point_sigma))):
            self.outcomes["implausible"] += 1
            return False
        z = relative_pose(f.poses[anchor], matched)
        # the information in the anchor's frame (surface_information's is the world's)
        ca, sa = math.cos(f.poses[anchor][2]), math.sin(f.poses[anchor][2])
        rot = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
        omega = rot.T @ info @ rot * (c.loop_weight / (m.point_sigma * m.point_sigma))
        f.loops.append((anchor, i, z, omega))
        self.loop_edges[k] += 1
        if math.hypot(delta[0], delta[1]) + abs(delta[2]) * (c.min_correction / math.radians(0.3)) < c.min_correction:
            self.outcomes["small"] += 1
            return False
        self._optimize(k)
        self.closures[k] += 1
        self.outcomes["closed"] += 1
        return True

    def _implausible(self, k: int, anchor: int, delta: np.ndarray, info: np.ndarray) -> bool:
        """Whether a loop correction ``delta`` (world frame, along the directions ``info``
        constrains) lies beyond ``gate`` (χ²) of what the chain since the anchor can have drifted:
        the consecutive edges' variances summed, a heading's spreading sideways by the distance
        driven since (a wrong loop match, a surface taken for another, turned 4° away)."""
        f = self.frames[k]
        here = f.poses[-1]
        cov = np.zeros((3, 3))
        for j in range(anchor, len(f.poses) - 1):
            var = 1.0 / np.diag(f.info[j])  # edge j -> j + 1
            lever = float(np.hypot(*(here[:2] - f.poses[j + 1][:2]))) ** 2
            cov[0, 0] += var[0] + var[2] * lever
            cov[1, 1] += var[1] + var[2] * lever
            cov[2, 2] += var[2]
        lam, vec = np.linalg.eigh(info)
        keep = lam > 1e-9
        basis = vec[:, keep]
        zb = basis.T @ delta
        s = basis.T @ cov @ basis + np.diag(1.0 / lam[keep])
        return float(zb @ np.linalg.solve(s, zb)) > self.config.gate

    def _optimize(self, k: int) -> None:
        f = self.frames[k]
        n = len(f.poses)
        a = [i - 1 for i in range(1, n)] + [l[0] for l in f.loops]
        b = list(range(1, n)) + [l[1] for l in f.loops]
        z = np.array(f.z + [l[2] for l in f.loops])
        info = np.array(f.info + [l[3] for l in f.loops])
        robust = np.array([False] * (n - 1) + [True] * len(f.loops))
        x = optimize(np.array(f.poses), np.array(a), np.array(b), z, info, robust)
        f.poses = [p.copy() for p in x]
        self.localizer.matcher.poses[k] = x[-1]
        self.previous[k] = x[-1].copy()
        self._redraw(k)

    def _redraw(self, k: int) -> None:
        """Robot k's likelihood fields, drawn afresh from its keyframes at their graph poses."""
        matcher = self.localizer.matcher
        matcher.fine[k] = 0.0
        matcher.coarse[k] = 0.0
        f = self.frames[k]
        for i, p in enumerate(f.poses):
            px, py, joined, _ = self._surface(k, i)
            matcher.add_hits(k, *to_world(px, py, p), joined)


__all__ = ["Keyframes", "LoopCloser", "LoopClosureConfig", "best_offset"]
