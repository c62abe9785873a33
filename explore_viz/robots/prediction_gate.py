"""The odometry prior's say over a scan match: how far each robot's odometry prediction can be
off since its last accepted correction (its covariance, from the odometry's own noise model),
and the chi² gate that turns down a correction the prediction cannot explain.

Without it a wrong match (few far points, a surface taken for its neighbour) was applied as it
came: a heading jump of 1-3° in one scan, 5-10 σ of what the wheels can have turned wrong in
0.2 s, that then entered the robot's map and stayed there (no loop closure). With it such a jump
is turned down and the estimate stays at the prediction; the covariance keeps growing until a
match it can explain comes (docs/localization.md, Measured).
"""

from __future__ import annotations

import math

import numba
import numpy as np


class PredictionGate:
    """Per robot, the covariance ``P`` (x, y, θ) of the odometry prediction since the last
    accepted correction: each increment (distance ``s`` along the mid heading, turn ``t``) adds
    ``translation² |s|`` to the distance's variance and ``rotation² (|t| + |s|)`` to the turn's
    (:class:`explore_viz.robots.odometry.Odometry`'s model), carried through the motion (the
    heading's uncertainty spreads sideways as the robot drives). A correction ``δ`` is admitted
    when ``δᵀ (P + R)⁻¹ δ <= bound``, ``R`` the match's own noise (``point_sigma`` per point)."""

    def __init__(self, n_robots: int, translation: float, rotation: float, point_sigma: float,
                 bound: float) -> None:
        self.translation, self.rotation, self.bound = translation, rotation, bound
        self.point_var = point_sigma * point_sigma
        # (xx, xy, xθ, yy, yθ, θθ) per robot, Python floats (updated every tick)
        self.cov = [[0.0] * 6 for _ in range(n_robots)]
        self.admitted = np.zeros(n_robots, dtype=np.int64)
        self.refused = np.zeros(n_robots, dtype=np.int64)

    def reset(self) -> None:
        for c in self.cov:
            c[:] = [0.0] * 6
        self.admitted[:] = 0
        self.refused[:] = 0

    def grow(self, k: int, mid: float, s: float, t: float) -> None:
        """Carry robot k's covariance through one increment ``(s, t)`` taken along heading
        ``mid``: ``P ← F P Fᵀ + G Q Gᵀ``."""
        xx, xy, xt, yy, yt, tt = self.cov[k]
        cm, sm = math.cos(mid), math.sin(mid)
        a, b = -s * sm, s * cm  # d(x, y)/dθ of the previous heading
        # F P Fᵀ, F = [[1, 0, a], [0, 1, b], [0, 0, 1]]
        xx, xy, yy = xx + 2 * a * xt + a * a * tt, xy + a * yt + b * xt + a * b * tt, yy + 2 * b * yt + b * b * tt
        xt, yt = xt + a * tt, yt + b * tt
        # G Q Gᵀ: the distance's error along the heading, the turn's (half of it bends the step)
        qs = self.translation * self.translation * abs(s)
        qt = self.rotation * self.rotation * (abs(t) + abs(s))
        ga, gb = a / 2, b / 2
        self.cov[k] = [xx + qs * cm * cm + qt * ga * ga, xy + qs * cm * sm + qt * ga * gb, xt + qt * ga,
                       yy + qs * sm * sm + qt * gb * gb, yt + qt * gb, tt + qt]

    def covariance(self, k: int) -> np.ndarray:
        xx, xy, xt, yy, yt, tt = self.cov[k]
        return np.array([[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]])

    def fuse(self, k: int, delta: np.ndarray, information: np.ndarray, min_information: float) -> np.ndarray | None:
        """Robot k's correction (x, y, θ) from a match ``delta`` away from the prediction, or None
        when the match lies beyond the bound. The match measures the pose along the directions its
        points constrain (eigenvectors of their point-to-line ``information`` of eigenvalue
        ``λ >= min_information``), each with variance ``point_sigma² / λ``; it is fused with the
        prediction by their information (a Kalman update), which also shrinks the covariance."""
        p = self.covariance(k)
        correction = np.zeros(3)
        if not kalman_update(p, delta, information, min_information, self.point_var, self.bound, correction):
            self.refused[k] += 1
            return None
        self.cov[k] = [p[0, 0], p[0, 1], p[0, 2], p[1, 1], p[1, 2], p[2, 2]]
        self.admitted[k] += 1
        return correction


@numba.njit(cache=True, nogil=True)
def kalman_update(p: np.ndarray, delta: np.ndarray, information: np.ndarray, min_information: float,
                  point_var: float, bound: float, correction: np.ndarray) -> bool:
    """:meth:`PredictionGate.fuse`'s arithmetic (numpy's per-call cost on 3 × 3 matrices was
    ~70 µs a scan): False when ``zᵀ S⁻¹ z > bound``; else ``correction`` and ``p`` (in place)
    become the update's."""
    lam, vec = np.linalg.eigh(information)
    m = 0
    for i in range(3):
        if lam[i] >= min_information:
            m += 1
    if m == 0:
        return True  # nothing measured: no correction, the covariance as it was
    b = np.empty((3, m))
    r = np.zeros((m, m))
    j = 0
    for i in range(3):
        if lam[i] >= min_information:
            b[:, j] = vec[:, i]
            r[j, j] = point_var / lam[i]
            j += 1
    z = b.T @ delta
    pb = p @ b
    innovation = b.T @ pb + r
    gain_z = np.linalg.solve(innovation, z)
    if z @ gain_z > bound:
        return False
    correction[:] = pb @ gain_z
    p -= pb @ np.linalg.solve(innovation, pb.T)
    return True
