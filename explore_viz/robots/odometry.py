"""Wheel odometry with noise: the pose a robot believes it has, for its mapper (optional realism).

Off by default (the mapper then uses the true pose, as before). With ``"localization":
"scan_matching"`` the increments measured here also move each robot's scan-matched estimate
(:mod:`explore_viz.robots.localization`). A world file turns it on with
``"realism": {"odometry_noise": [translation, rotation]}``: each physics tick the true motion
(distance ``ds`` along the heading, turn ``dθ``) is measured with Gaussian errors whose variance
grows with the motion, so the error after a path does not depend on the tick rate:
``σ_s = translation·√|ds|`` (m; the σ after driving 1 m) and
``σ_θ = rotation·√(|dθ| + |ds|)`` (rad; the σ after turning 1 rad, or after driving 1 m). The
believed pose integrates the measured motion; errors accumulate (dead reckoning, no loop closure).
"""

from __future__ import annotations

import math

import numpy as np


class Odometry:
    """Believed poses ``float[R, 3]`` (x, y, yaw) of R robots."""

    def __init__(self, n_robots: int, translation: float, rotation: float) -> None:
        if translation < 0 or rotation < 0:
            raise ValueError(f"odometry noise must be >= 0, got {translation}, {rotation}")
        self.translation, self.rotation = translation, rotation
        self.poses = np.zeros((n_robots, 3))
        self.rng = np.random.default_rng(0)

    def reset(self, poses: np.ndarray, rng: np.random.Generator) -> None:
        self.poses = np.array(poses, dtype=np.float64)
        self.rng = rng

    def update(self, before: list[tuple[float, float, float]], after: list[tuple[float, float, float]]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Add one tick's measured motion (true poses before and after it); returns the measured
        ``(ds, dθ, moved)`` per robot (for a localizer to move its estimates alike), None when
        no robot moved."""
        # Python floats, not numpy: with R = 4 robots at 25 Hz numpy's per-call cost dominated
        # (math's cos/sin/sqrt/% give the same bits as numpy's here; the digests check it).
        two_pi, pi = 2 * math.pi, math.pi
        ds, dth, moved = [], [], []
        for (bx, by, byaw), (ax, ay, ayaw) in zip(before, after):
            s = (ax - bx) * math.cos(byaw) + (ay - by) * math.sin(byaw)
            t = (ayaw - byaw + pi) % two_pi - pi
            ds.append(s)
            dth.append(t)
            moved.append(s != 0 or t != 0)
        if not any(moved):
            return None
        e_s, e_t = self.rng.standard_normal((2, len(ds))).tolist()
        tr, rot = self.translation, self.rotation
        ds_m, dth_m = [], []
        poses = self.poses.tolist()
        for k, (x, y, yaw) in enumerate(poses):
            s, t = ds[k], dth[k]
            s_m = s + tr * math.sqrt(abs(s)) * e_s[k]
            t_m = t + rot * math.sqrt(abs(t) + abs(s)) * e_t[k]
            ds_m.append(s_m)
            dth_m.append(t_m)
            if moved[k]:
                mid = yaw + t_m / 2
                poses[k] = [x + s_m * math.cos(mid), y + s_m * math.sin(mid), (yaw + t_m + pi) % two_pi - pi]
            else:  # as numpy's where(moved, ..., 0.0) did: -0.0 + 0.0 is 0.0
                poses[k] = [x + 0.0, y + 0.0, (yaw + 0.0 + pi) % two_pi - pi]
        self.poses[:] = poses
        return np.array(ds_m), np.array(dth_m), np.array(moved)
