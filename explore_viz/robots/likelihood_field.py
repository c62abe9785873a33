"""The likelihood field a robot's scans are matched against: a grid of ``exp(-d² / 2σ²)``, ``d``
the distance from the cell centre to the robot's integrated scans (Thrun's likelihood field;
Cartographer's and Hector SLAM's smoothed probability grid), how scans are drawn into it, and
what a scan's points read from it (:mod:`explore_viz.robots.localization` matches on it)."""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def splat_scan(field: np.ndarray, res: float, sigma: float, xs: np.ndarray, ys: np.ndarray,
               joined: np.ndarray) -> None:
    """``field[y, x] = max(field, exp(-d²/2σ²))`` within 3σ of a scan's surface: ``d`` is the
    distance to hit ``i``, or to the segment from hit ``i`` to hit ``i + 1`` where
    ``joined[i]`` (neighbouring beams on one surface; points alone would leave ripples along
    a wall that hold a sliding estimate back). Coordinates: metres from the field's corner."""
    H, W = field.shape
    pad = 3.0 * sigma
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    n = xs.shape[0]
    for i in range(n):
        ax, ay = xs[i], ys[i]
        j = i + 1 if i + 1 < n else 0
        bx, by = (xs[j], ys[j]) if joined[i] else (ax, ay)
        ex, ey = bx - ax, by - ay
        ee = ex * ex + ey * ey
        x0 = max(int(math.floor((min(ax, bx) - pad) / res)), 0)
        x1 = min(int(math.floor((max(ax, bx) + pad) / res)), W - 1)
        y0 = max(int(math.floor((min(ay, by) - pad) / res)), 0)
        y1 = min(int(math.floor((max(ay, by) + pad) / res)), H - 1)
        for iy in range(y0, y1 + 1):
            cy = (iy + 0.5) * res
            for ix in range(x0, x1 + 1):
                cx = (ix + 0.5) * res
                t = 0.0
                if ee > 0.0:
                    t = min(max(((cx - ax) * ex + (cy - ay) * ey) / ee, 0.0), 1.0)
                dx = cx - ax - t * ex
                dy = cy - ay - t * ey
                d2 = dx * dx + dy * dy
                if d2 > pad * pad:
                    continue
                v = math.exp(-d2 * inv2s2)
                if v > field[iy, ix]:
                    field[iy, ix] = v


@numba.njit(cache=True, nogil=True)
def sample_field(field: np.ndarray, res: float, x: float, y: float) -> tuple[float, float, float]:
    """Bilinear value and gradient (per metre) of the field at ``(x, y)`` (metres from its
    corner); 0 outside."""
    H, W = field.shape
    gx = x / res - 0.5
    gy = y / res - 0.5
    ix = int(math.floor(gx))
    iy = int(math.floor(gy))
    if ix < 0 or iy < 0 or ix + 1 >= W or iy + 1 >= H:
        return 0.0, 0.0, 0.0
    fx = gx - ix
    fy = gy - iy
    v00 = field[iy, ix]
    v10 = field[iy, ix + 1]
    v01 = field[iy + 1, ix]
    v11 = field[iy + 1, ix + 1]
    v = (v00 * (1 - fx) + v10 * fx) * (1 - fy) + (v01 * (1 - fx) + v11 * fx) * fy
    dvx = ((v10 - v00) * (1 - fy) + (v11 - v01) * fy) / res
    dvy = ((v01 - v00) * (1 - fx) + (v11 - v10) * fx) / res
    return v, dvx, dvy


@numba.njit(cache=True, nogil=True)
def field_score(field: np.ndarray, res: float, px: np.ndarray, py: np.ndarray, pose: np.ndarray) -> float:
    """Sum of the field's values under the points (robot frame) at ``pose``."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    total = 0.0
    for i in range(px.shape[0]):
        total += sample_field(field, res, pose[0] + c * px[i] - s * py[i], pose[1] + s * px[i] + c * py[i])[0]
    return total


@numba.njit(cache=True, nogil=True)
def surface_information(field: np.ndarray, res: float, px: np.ndarray, py: np.ndarray, nx: np.ndarray,
                        ny: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``float[3, 3]``: the point-to-line information ``Σ J Jᵀ``, ``J = (n, p × n)`` with ``n``
    the surface normal, of the points near mapped surfaces (``field`` > 0.1 at ``pose``)."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    info = np.zeros((3, 3))
    for i in range(px.shape[0]):
        v, _, _ = sample_field(field, res, pose[0] + c * px[i] - s * py[i], pose[1] + s * px[i] + c * py[i])
        if v <= 0.1:
            continue
        j = np.array([c * nx[i] - s * ny[i], s * nx[i] + c * ny[i], px[i] * ny[i] - py[i] * nx[i]])
        info += np.outer(j, j)
    return info
