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
        b, a = np.asarray(before, dtype=np.float64), np.asarray(after, dtype=np.float64)
        d = a[:, :2] - b[:, :2]
        ds = d[:, 0] * np.cos(b[:, 2]) + d[:, 1] * np.sin(b[:, 2])
        dth = (a[:, 2] - b[:, 2] + math.pi) % (2 * math.pi) - math.pi
        moved = (ds != 0) | (dth != 0)
        if not moved.any():
            return None
        noise = self.rng.standard_normal((2, len(b)))
        ds_m = ds + self.translation * np.sqrt(np.abs(ds)) * noise[0]
        dth_m = dth + self.rotation * np.sqrt(np.abs(dth) + np.abs(ds)) * noise[1]
        p = self.poses
        mid = p[:, 2] + dth_m / 2
        p[:, 0] += np.where(moved, ds_m * np.cos(mid), 0.0)
        p[:, 1] += np.where(moved, ds_m * np.sin(mid), 0.0)
        p[:, 2] = (p[:, 2] + np.where(moved, dth_m, 0.0) + math.pi) % (2 * math.pi) - math.pi
        return ds_m, dth_m, moved
