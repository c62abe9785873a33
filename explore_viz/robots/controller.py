"""The paper's Algorithm 4: drive a differential-drive robot to a point, final heading free.

Rotate in place while the bearing error exceeds ``gamma``, else drive straight with a speed
proportional to the distance; stop within ``zeta``. Commands are clamped to the robot's limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class ControllerConfig:
    zeta: float = 0.01  # m, distance threshold
    gamma: float = 0.1  # rad, orientation threshold
    k_v: float = 1.0  # proportional gain, linear
    k_omega: float = 0.4  # proportional gain, angular
    max_linear: float = 0.22  # m/s (TurtleBot3 Burger)
    max_angular: float = 2.84  # rad/s
    timeout: float = 60.0  # s of simulated time allowed per cell move

    def __post_init__(self) -> None:
        if min(self.zeta, self.gamma, self.k_v, self.k_omega, self.max_linear, self.max_angular,
               self.timeout) <= 0:
            raise ValueError("controller parameters must all be positive")


def wrap_angle(a: Any) -> Any:
    """Normalize to ``[-pi, pi)`` (a float or an array of them)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def control(x: float, y: float, theta: float, xd: float, yd: float,
            c: ControllerConfig) -> tuple[float, float, bool]:
    """One control update: ``(v, omega, arrived)`` for pose ``(x, y, theta)`` and goal ``(xd, yd)``."""
    ex, ey = xd - x, yd - y
    dist = math.hypot(ex, ey)
    if dist <= c.zeta:
        return 0.0, 0.0, True
    e_theta = wrap_angle(math.atan2(ey, ex) - theta)
    if abs(e_theta) > c.gamma:
        w = c.k_omega * e_theta
        return 0.0, max(-c.max_angular, min(c.max_angular, w)), False
    return min(c.max_linear, c.k_v * dist), 0.0, False
