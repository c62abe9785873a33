"""RMS pose errors of robots' estimates and of their dead reckoning against the truth (the
``pose error`` rows of ``simulate``'s Table 6)."""

from __future__ import annotations

import math

import numpy as np


class PoseErrors:
    """Squared pose errors of R robots' estimates and of their dead reckoning, summed over the
    samples taken (one per scan): RMS position (m) and heading (deg) per robot."""

    def __init__(self, n_robots: int) -> None:
        self.sums = np.zeros((2, 2, n_robots))  # [estimate | dead reckoning, position | heading]
        self.count = 0

    def reset(self) -> None:
        self.sums[:] = 0.0
        self.count = 0

    def add(self, truth: np.ndarray, estimate: np.ndarray, dead_reckoning: np.ndarray) -> None:
        for i, p in enumerate((estimate, dead_reckoning)):
            d = p - truth
            self.sums[i, 0] += d[:, 0] ** 2 + d[:, 1] ** 2
            self.sums[i, 1] += ((d[:, 2] + math.pi) % (2 * math.pi) - math.pi) ** 2
        self.count += 1

    def rms(self) -> np.ndarray:
        """``[2, 2, R]``: RMS of [estimate | dead reckoning] x [position m | heading deg]."""
        out = np.sqrt(self.sums / max(self.count, 1))
        out[:, 1] = np.degrees(out[:, 1])
        return out
