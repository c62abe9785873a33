"""A laser scan as surfaces, for scan matching: its hit points in the robot frame, which of them
lie on one surface with their neighbours, and the surfaces' normals."""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def scan_surface(ranges: np.ndarray, angles: np.ndarray, mount_x: float, range_min: float,
                 pose: np.ndarray, others: np.ndarray, other_radius: float, max_gap: float, trim: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A scan's hit points in the robot frame (laser ``mount_x`` ahead of the base): finite
    ranges >= ``range_min`` not ending within ``other_radius`` of another robot (``others[M, 2]``,
    world frame, seen from ``pose``; the mapper drops those too). Returns ``(px, py, joined,
    inner)``: ``joined[i]``, hit i and the next (cyclically) come from neighbouring beams within
    ``max_gap`` of each other, so a surface runs between them; ``inner[i]``, hit i lies at least
    ``trim`` places from either end of its run of joined hits. A run's ends are where a surface
    leaves the laser's range or goes behind something: the part that the last step brought into
    view lies there, beyond the mapped surface, and would pull a moving estimate back (it would
    stick along walls), so matches use the inner hits only."""
    B = ranges.shape[0]
    px = np.empty(B)
    py = np.empty(B)
    beam = np.empty(B, dtype=np.int64)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    n = 0
    r2 = other_radius * other_radius
    for b in range(B):
        r = ranges[b]
        if not (math.isfinite(r) and r >= range_min):
            continue
        x = mount_x + r * math.cos(angles[b])
        y = r * math.sin(angles[b])
        wx, wy = pose[0] + c * x - s * y, pose[1] + s * x + c * y
        near = False
        for m in range(others.shape[0]):
            dx, dy = wx - others[m, 0], wy - others[m, 1]
            if dx * dx + dy * dy < r2:
                near = True
        if near:
            continue
        px[n], py[n], beam[n] = x, y, b
        n += 1
    joined = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        if n > 1 and (beam[j] - beam[i]) % B == 1 and math.hypot(px[j] - px[i], py[j] - py[i]) <= max_gap:
            joined[i] = True
    inner = np.zeros(n, dtype=np.bool_)
    i = 0
    while i < n:  # runs, the last one not wrapped round
        k = i
        while k < n - 1 and joined[k]:
            k += 1
        for m in range(i + trim, k - trim + 1):
            inner[m] = True
        i = k + 1
    return px[:n], py[:n], joined, inner


@numba.njit(cache=True, nogil=True)
def surface_normals(px: np.ndarray, py: np.ndarray, joined: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a scan's hits (robot frame), from the chord between each hit's two
    neighbours on its surface (one neighbour at a run's end; a lone hit: towards the laser)."""
    n = px.shape[0]
    nx = np.empty(n)
    ny = np.empty(n)
    for i in range(n):
        a = i - 1 if i > 0 else n - 1
        b = i + 1 if i + 1 < n else 0
        ax, ay = (px[a], py[a]) if n > 1 and joined[a] else (px[i], py[i])
        bx, by = (px[b], py[b]) if n > 1 and joined[i] else (px[i], py[i])
        tx, ty = bx - ax, by - ay
        t = math.hypot(tx, ty)
        if t == 0.0:
            t = math.hypot(px[i], py[i])
            nx[i], ny[i] = (px[i] / t, py[i] / t) if t > 0 else (1.0, 0.0)
        else:
            nx[i], ny[i] = -ty / t, tx / t
    return nx, ny


def to_world(px: np.ndarray, py: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A scan's points (robot frame) in the world frame, seen from ``pose`` (x, y, θ)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[0] + c * px - s * py, pose[1] + s * px + c * py
