"""Wall boxes of a grid map (a ROS map, an arena): occupied cells merged into few axis-aligned
rectangles, each drawn back from the free cells it faces so that the world rasterizes
(:func:`explore_viz.robots.world.rasterize`, boxes inflated by the robot's radius) to exactly
the grid it came from. Geometry only: :mod:`explore_viz.robots.world` makes the ``Box`` es.
"""

from __future__ import annotations

import numpy as np

Rect = tuple[int, int, int, int]  # (y0, x0, height, width) in cells


def merge_rectangles(grid: np.ndarray) -> list[Rect]:
    """Occupied cells (``grid != 0``, ``[y, x]``) as disjoint rectangles: greedily, the longest
    run along x from the lowest unused cell, grown up while the whole run stays occupied."""
    occ = np.asarray(grid) != 0
    used = np.zeros_like(occ)
    ny, nx = occ.shape
    rects: list[Rect] = []
    for y in range(ny):
        for x in range(nx):
            if not occ[y, x] or used[y, x]:
                continue
            w = 1
            while x + w < nx and occ[y, x + w] and not used[y, x + w]:
                w += 1
            h = 1
            while y + h < ny and occ[y + h, x:x + w].all() and not used[y + h, x:x + w].any():
                h += 1
            used[y:y + h, x:x + w] = True
            rects.append((y, x, h, w))
    return rects


def _faces_free(free: np.ndarray, ys: slice, xs: slice) -> bool:
    return bool(free[ys, xs].any())


def wall_boxes(grid: np.ndarray, cell_size: float, margin: float) -> list[tuple[float, float, float, float]]:
    """``(centre x, centre y, w, h)`` metres of each merged rectangle, every side that faces a
    free cell (the cells along it and the two diagonal ones at its ends) drawn ``margin`` metres
    inside; sides facing the map's border or occupied cells stay on the cell edges."""
    occ = np.asarray(grid) != 0
    ny, nx = occ.shape
    free = np.zeros((ny + 2, nx + 2), dtype=bool)  # padded: outside the map counts as not free
    free[1:-1, 1:-1] = ~occ
    out = []
    for y0, x0, h, w in merge_rectangles(grid):
        # in padded coordinates the rectangle spans rows y0+1 .. y0+h, columns x0+1 .. x0+w
        left = margin if _faces_free(free, slice(y0, y0 + h + 2), slice(x0, x0 + 1)) else 0.0
        right = margin if _faces_free(free, slice(y0, y0 + h + 2), slice(x0 + w + 1, x0 + w + 2)) else 0.0
        bottom = margin if _faces_free(free, slice(y0, y0 + 1), slice(x0, x0 + w + 2)) else 0.0
        top = margin if _faces_free(free, slice(y0 + h + 1, y0 + h + 2), slice(x0, x0 + w + 2)) else 0.0
        xa, xb = x0 * cell_size + left, (x0 + w) * cell_size - right
        ya, yb = y0 * cell_size + bottom, (y0 + h) * cell_size - top
        out.append(((xa + xb) / 2, (ya + yb) / 2, xb - xa, yb - ya))
    return out
