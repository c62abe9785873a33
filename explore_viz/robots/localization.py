"""Scan-matching localization per robot: noisy wheel odometry corrected at every scan.

Off by default; a world file turns it on with ``"realism": {"localization": "scan_matching"}``
(with ``odometry_noise`` it is the middle the paper's Gazebo runs live in: a pose estimate that
drifts with the wheels and is pulled back by the laser). Each robot's estimate moves with its
measured odometry increments (:class:`explore_viz.robots.odometry.Odometry`) every tick; at every
scan taken after it moved, the scan is registered against the robot's own map and the estimate
replaced by the registered pose. No loop closure (slam_toolbox without it) unless
``ScanMatchConfig.loop_closure`` (:mod:`explore_viz.robots.loop_closure`).

The map a scan is matched against is a likelihood field built from the robot's own integrated
scans (the same scans, at the same estimated poses, as its occupancy grid): the value of a cell
is ``exp(-d² / 2σ²)`` with ``d`` the distance from the cell centre to the nearest hit point
(Thrun's likelihood field; Cartographer's and Hector SLAM's smoothed probability grid). It is
kept at 2.5 cm, finer than the 0.1 m occupancy grid, so that the grid's cells do not quantize the
pose. Registration is Gauss-Newton on the field (bilinear interpolation, as Hector SLAM does),
coarse (σ 0.15 m on a 0.1 m field, a basin of some 0.4 m) then fine (σ 5 cm), with a weak prior
towards the odometry so that directions the scan cannot see (a corridor's axis) stay at odometry.
A scan with too few beams near mapped surfaces (a featureless room) leaves the odometry as it is,
and a match's correction is kept only along the pose directions the scan's surfaces constrain
(:func:`constrained_directions`): along a lone wall's axis the estimate stays at odometry. Given
the odometry's noise model, the match is then fused with the prediction by their information, and
a match the prediction cannot explain (a wrong 3° jump) is turned down
(:class:`explore_viz.robots.prediction_gate.PredictionGate`).
KISS-ICP and small_gicp were measured against it on recorded scans (docs/localization.md,
Measured): as accurate over short replays but 25-140x slower per scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from explore_viz.robots.likelihood_field import field_score, sample_field, splat_scan, surface_information
from explore_viz.robots.pose_errors import PoseErrors
from explore_viz.robots.prediction_gate import PredictionGate
from explore_viz.robots.scan_surface import scan_surface, surface_normals, to_world

__all__ = ["Localizer", "PoseErrors", "ScanMatchConfig", "ScanMatcher", "match_scan", "scan_surface",
           "splat_scan", "surface_information", "surface_normals", "constrained_directions"]


@dataclass(frozen=True)
class ScanMatchConfig:
    fine_resolution: float = 0.025  # m per cell of the fine likelihood field
    fine_sigma: float = 0.05  # m
    coarse_resolution: float = 0.1  # m
    coarse_sigma: float = 0.15  # m
    iterations: int = 8  # Gauss-Newton iterations per level
    min_points: int = 20  # beams near mapped surfaces a match needs (else: odometry)
    max_gap: float = 0.3  # m: neighbouring hits closer than this are taken to lie on one surface
    trim: int = 3  # hits at either end of a surface that a match leaves out (see scan_surface)
    prior: float = 50.0  # pull towards odometry, per m² / rad² (a beam on a fine-field slope weighs ~150)
    # points' worth of surface a direction needs to be corrected (else: it stays at odometry)
    min_information: float = 10.0
    # chi² bound on a match's Mahalanobis distance from the odometry prediction; 0: no gate, the
    # match replaces the prediction; else the two are fused by their information (Kalman, with
    # the odometry's noise model: prediction_gate.py), point_sigma a matched point's misfit (m)
    gate: float = 30.0
    point_sigma: float = 0.02
    # with the gate: after odometry alone, also match from headings heading_step apart within
    # 3 σ of the prediction, at most heading_search either side (rad; 0: off)
    heading_search: float = math.radians(8.0)
    heading_step: float = math.radians(1.0)
    # keyframes, loop search and a pose graph that rebuilds the maps (loop_closure.py); off: none
    loop_closure: bool = False

    def __post_init__(self) -> None:
        if min(self.fine_resolution, self.fine_sigma, self.coarse_resolution, self.coarse_sigma) <= 0:
            raise ValueError("scan matching needs positive resolutions and sigmas")
        if self.iterations < 1 or self.min_points < 1 or self.prior < 0:
            raise ValueError("scan matching needs iterations >= 1, min_points >= 1 and prior >= 0")
        if self.gate < 0 or self.point_sigma <= 0:
            raise ValueError("scan matching needs gate >= 0 and point_sigma > 0")


@numba.njit(cache=True, nogil=True)
def _gauss_newton(field: np.ndarray, res: float, px: np.ndarray, py: np.ndarray, pose: np.ndarray,
                  prior_pose: np.ndarray, prior: float, iterations: int) -> int:
    """Refine ``pose`` (in place) to maximize the field under the points ``(px, py)`` (robot
    frame); returns how many points lay on the field's support at the end."""
    n_on = 0
    H = np.empty((3, 3))
    g = np.empty(3)
    for _ in range(iterations):
        c = math.cos(pose[2])
        s = math.sin(pose[2])
        H[:] = 0.0
        g[:] = 0.0
        n_on = 0
        for i in range(px.shape[0]):
            wx = pose[0] + c * px[i] - s * py[i]
            wy = pose[1] + s * px[i] + c * py[i]
            v, dvx, dvy = sample_field(field, res, wx, wy)
            if v <= 1e-3 and dvx == 0.0 and dvy == 0.0:
                continue
            if v > 0.1:
                n_on += 1
            # d(world point)/d(theta)
            jt = dvx * (-s * px[i] - c * py[i]) + dvy * (c * px[i] - s * py[i])
            J0, J1, J2 = dvx, dvy, jt
            r = 1.0 - v
            H[0, 0] += J0 * J0
            H[0, 1] += J0 * J1
            H[0, 2] += J0 * J2
            H[1, 1] += J1 * J1
            H[1, 2] += J1 * J2
            H[2, 2] += J2 * J2
            g[0] += J0 * r
            g[1] += J1 * r
            g[2] += J2 * r
        # weak prior towards odometry: keeps unconstrained directions where odometry put them
        for k in range(3):
            H[k, k] += prior
            d = prior_pose[k] - pose[k]
            if k == 2:
                d = (d + math.pi) % (2 * math.pi) - math.pi
            g[k] += prior * d
        H[1, 0] = H[0, 1]
        H[2, 0] = H[0, 2]
        H[2, 1] = H[1, 2]
        step = np.linalg.solve(H, g)
        pose[0] += step[0]
        pose[1] += step[1]
        pose[2] += step[2]
        if abs(step[0]) < 1e-5 and abs(step[1]) < 1e-5 and abs(step[2]) < 1e-5:
            break
    return n_on


@numba.njit(cache=True, nogil=True)
def match_scan(coarse: np.ndarray, coarse_res: float, fine: np.ndarray, fine_res: float,
               px: np.ndarray, py: np.ndarray, nx: np.ndarray, ny: np.ndarray, pose: np.ndarray,
               prior: float, iterations: int, min_points: int, min_information: float) -> bool:
    """Register the points (robot frame; ``(nx, ny)`` their surface normals) against the two
    fields, starting from ``pose`` (the odometry prediction), coarse then fine; ``pose`` becomes
    the match, or stays where it was when too few points lie near mapped surfaces. True when
    matched. The correction is kept only along the directions the matched points constrain:
    their point-to-line information ``Σ J Jᵀ``, ``J = (n, p × n)``, counts how many points'
    worth of surface face each eigen-direction; one below ``min_information`` (a wall's axis, a
    wall's end just come into view) stays at the odometry (degeneracy-aware solution remapping,
    Zhang et al., ICRA 2016). Without it a long wall's mapped end pulls a moving estimate back."""
    guess = pose.copy()
    trial = pose.copy()
    _gauss_newton(coarse, coarse_res, px, py, trial, guess, prior, max(iterations // 2, 1))
    n_on = _gauss_newton(fine, fine_res, px, py, trial, guess, prior, iterations)
    if n_on < min_points:
        return False
    basis = constrained_directions(fine, fine_res, px, py, nx, ny, trial, min_information)
    delta = trial - guess
    delta[2] = (delta[2] + math.pi) % (2 * math.pi) - math.pi
    kept = basis @ (basis.T @ delta)  # the correction's part along the constrained directions
    pose[0] = guess[0] + kept[0]
    pose[1] = guess[1] + kept[1]
    pose[2] = (guess[2] + kept[2] + math.pi) % (2 * math.pi) - math.pi
    return True


@numba.njit(cache=True, nogil=True)
def constrained_directions(field: np.ndarray, res: float, px: np.ndarray, py: np.ndarray, nx: np.ndarray,
                           ny: np.ndarray, pose: np.ndarray, min_information: float) -> np.ndarray:
    """``float[3, m]``: the pose directions (x, y, θ) that the points near mapped surfaces
    constrain: eigenvectors of their :func:`surface_information` of eigenvalue at least
    ``min_information`` (points' worth of surface facing that way)."""
    lam, V = np.linalg.eigh(surface_information(field, res, px, py, nx, ny, pose))
    keep = lam >= min_information
    return np.ascontiguousarray(V[:, keep])


class ScanMatcher:
    """Pose estimates ``float64[R, 3]`` of R robots, each with its own likelihood fields over a
    ``size × size`` m arena and a margin around it (the walls stand on its edges)."""

    MARGIN = 1.0  # m of field beyond each edge of the arena

    def __init__(self, config: ScanMatchConfig, n_robots: int, size: float,
                 odometry_noise: tuple[float, float] | None = None) -> None:
        self.config = config
        # the odometry prior's gate on corrections: only with a noise model to size it by
        self.gate = PredictionGate(n_robots, *odometry_noise, config.point_sigma, config.gate
                                   ) if config.gate > 0 and odometry_noise is not None else None
        c = config
        nf = int(math.ceil((size + 2 * self.MARGIN) / c.fine_resolution))
        nc = int(math.ceil((size + 2 * self.MARGIN) / c.coarse_resolution))
        self.fine = np.zeros((n_robots, nf, nf), dtype=np.float32)
        self.coarse = np.zeros((n_robots, nc, nc), dtype=np.float32)
        self.poses = np.zeros((n_robots, 3))
        self.matched = np.zeros(n_robots, dtype=np.int64)  # scans registered, per robot
        self.unmatched = np.zeros(n_robots, dtype=np.int64)  # scans left at odometry

    def reset(self, poses: np.ndarray) -> None:
        self.poses = np.array(poses, dtype=np.float64)
        self.fine[:] = 0.0
        self.coarse[:] = 0.0
        self.matched[:] = 0
        self.unmatched[:] = 0
        if self.gate is not None:
            self.gate.reset()

    def predict(self, ds: np.ndarray, dth: np.ndarray, moved: np.ndarray) -> None:
        """Move each estimate by its measured odometry increment (the odometry's own rule)."""
        # Python floats (bit-identical to the numpy form it replaced; numpy's per-call cost
        # dominated on 4 robots every tick)
        two_pi = 2 * math.pi
        poses = self.poses.tolist()
        gate = self.gate
        for k, (x, y, yaw), s, t, m in zip(range(len(poses)), poses, ds.tolist(), dth.tolist(), moved.tolist()):
            if m:
                mid = yaw + t / 2
                if gate is not None:
                    gate.grow(k, mid, s, t)
                poses[k] = [x + s * math.cos(mid), y + s * math.sin(mid), (yaw + t + math.pi) % two_pi - math.pi]
            else:  # -0.0 + 0.0 is 0.0, as before
                poses[k] = [x + 0.0, y + 0.0, (yaw + 0.0 + math.pi) % two_pi - math.pi]
        self.poses[:] = poses

    def correct(self, which: np.ndarray, points: list[tuple[np.ndarray, ...]]) -> None:
        """Register robot ``which[i]``'s scan points (robot frame, ``points[i] = (px, py, nx,
        ny)``: positions and surface normals)."""
        c = self.config
        for k, (px, py, nx, ny) in zip(which.tolist(), points):
            pose = self.poses[k].copy()
            pose[:2] += self.MARGIN  # field coordinates
            ok = match_scan(self.coarse[k], c.coarse_resolution, self.fine[k], c.fine_resolution,
                            px, py, nx, ny, pose, c.prior, c.iterations, c.min_points, c.min_information)
            if self.gate is not None and c.heading_search > 0:
                pose, ok = self._search_heading(k, px, py, nx, ny, pose, ok)
            if ok:
                pose[:2] -= self.MARGIN
                if self.gate is not None:
                    delta = pose - self.poses[k]
                    delta[2] = (delta[2] + math.pi) % (2 * math.pi) - math.pi
                    field_pose = np.array([pose[0] + self.MARGIN, pose[1] + self.MARGIN, pose[2]])
                    info = surface_information(self.fine[k], c.fine_resolution, px, py, nx, ny, field_pose)
                    kept = self.gate.fuse(k, delta, info, c.min_information)
                    if kept is None:
                        self.unmatched[k] += 1  # a jump the odometry cannot explain: stay at the prediction
                        continue
                    pose = self.poses[k] + kept
                    pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi
                self.poses[k] = pose
                self.matched[k] += 1
            else:
                self.unmatched[k] += 1

    def _search_heading(self, k: int, px: np.ndarray, py: np.ndarray, nx: np.ndarray, ny: np.ndarray,
                        pose: np.ndarray, ok: bool) -> tuple[np.ndarray, bool]:
        """After a stretch the odometry went alone (its heading σ beyond ``heading_step``), match
        from headings a step apart within 3 σ (at most ``heading_search``) of the prediction too,
        and keep the one whose points lie best on the fine field: a heading off by a few degrees
        puts far points outside the Gauss-Newton basin."""
        c = self.config
        sd = 3.0 * math.sqrt(self.gate.covariance(k)[2, 2])
        n = int(min(sd, c.heading_search) / c.heading_step)
        if n < 1:
            return pose, ok
        best = field_score(self.fine[k], c.fine_resolution, px, py, pose) if ok else -1.0
        start = self.poses[k].copy()
        start[:2] += self.MARGIN
        for i in range(-n, n + 1):
            if i == 0:
                continue
            trial = start.copy()
            trial[2] += i * c.heading_step
            if match_scan(self.coarse[k], c.coarse_resolution, self.fine[k], c.fine_resolution, px, py, nx, ny,
                          trial, c.prior, c.iterations, c.min_points, c.min_information):
                score = field_score(self.fine[k], c.fine_resolution, px, py, trial)
                if score > best:
                    best, pose, ok = score, trial, True
        return pose, ok

    def add_hits(self, k: int, xs: np.ndarray, ys: np.ndarray, joined: np.ndarray) -> None:
        """Add a scan's hit points (world frame, from the estimated pose, in beam order;
        ``joined[i]``: point i and the next lie on one surface) to robot k's fields."""
        c = self.config
        xs, ys = xs + self.MARGIN, ys + self.MARGIN
        splat_scan(self.fine[k], c.fine_resolution, c.fine_sigma, xs, ys, joined)
        splat_scan(self.coarse[k], c.coarse_resolution, c.coarse_sigma, xs, ys, joined)


class Localizer:
    """The environment's side of scan matching for R robots: estimates moved by odometry
    increments every tick, corrected at each scan of a robot that moved since its last one, and
    the scans the mapper integrates added to the robot's fields (from the corrected pose)."""

    def __init__(self, config: ScanMatchConfig, n_robots: int, size: float, angles: np.ndarray,
                 mount_x: float, range_min: float, robot_radius: float, filter_margin: float,
                 odometry_noise: tuple[float, float] | None = None) -> None:
        self.matcher = ScanMatcher(config, n_robots, size, odometry_noise)
        self.angles = np.asarray(angles, dtype=np.float64)
        self.mount_x, self.range_min = mount_x, range_min
        self.other_robot = robot_radius + filter_margin  # hits this close to another robot: ignored
        self.max_gap, self.trim = config.max_gap, config.trim
        self.moved = np.zeros(n_robots, dtype=bool)
        self.others_of = [np.array([m for m in range(n_robots) if m != k], dtype=np.int64) for k in range(n_robots)]

    @property
    def poses(self) -> np.ndarray:
        return self.matcher.poses

    def reset(self, poses: np.ndarray) -> None:
        self.matcher.reset(poses)
        self.moved[:] = False

    def predict(self, increments: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
        if increments is not None:
            self.matcher.predict(*increments)
            self.moved |= increments[2]

    def surface_at(self, ranges: np.ndarray, pose: np.ndarray, others: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`scan_surface` of a scan taken at ``pose`` with the other robots at ``others``
        (``float[N-1, 2]``, contiguous), with this localizer's laser and filter settings."""
        return scan_surface(ranges, self.angles, self.mount_x, self.range_min, pose, others,
                            self.other_robot, self.max_gap, self.trim)

    def _surface(self, k: int, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        poses = self.matcher.poses
        return self.surface_at(ranges, poses[k], poses[self.others_of[k], :2])  # (fancy indexing copies)

    def correct(self, scans: np.ndarray) -> None:
        """Register the scans of the robots that moved since their last registration."""
        which = np.flatnonzero(self.moved)
        if not len(which):
            return
        pts = []
        for k in which.tolist():
            px, py, joined, inner = self._surface(k, scans[k])
            nx, ny = surface_normals(px, py, joined)
            pts.append((px[inner], py[inner], nx[inner], ny[inner]))
        self.matcher.correct(which, pts)
        self.moved[which] = False

    def add_scans(self, which: np.ndarray, scans: np.ndarray) -> None:
        """Add robots ``which``'s scans to their fields, from their (corrected) estimates."""
        poses = self.matcher.poses
        for k in np.asarray(which).tolist():
            px, py, joined, _ = self._surface(k, scans[k])
            self.matcher.add_hits(k, *to_world(px, py, poses[k]), joined)
