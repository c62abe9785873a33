"""Colours, class names and the cell -> scene coordinate rule shared by the recorder and its blueprint.

The palette is the browser app's (explore_viz/palette.py), so a recording looks like the app.
"""

from __future__ import annotations

import numpy as np

from explore_viz.palette import (AGENT_COLORS, FAILED_LINK_COLOR, MAP_COLORS, MERGE_COLOR,  # noqa: F401 (style.*_COLOR)
                                 TX_COLORS)

# Map cell classes (docs/design.md): 0 free, 1 occupied, 2 unknown.
MAP_CLASSES: tuple[tuple[int, str, tuple[int, int, int]], ...] = (
    (0, "free", tuple(MAP_COLORS[0].tolist())),
    (1, "occupied", tuple(MAP_COLORS[1].tolist())),
    (2, "unknown", tuple(MAP_COLORS[2].tolist())),
)
# Transmission-map values: 0 outside own comm square, 1 inside, 2 linked agents, 3 own cell,
# 4 failed link (grid.TM_FAILED_LINK).
TRANSMISSION_CLASSES: tuple[tuple[int, str, tuple[int, int, int]], ...] = (
    (0, "outside comm square", tuple(TX_COLORS[0].tolist())),
    (1, "inside comm square", tuple(TX_COLORS[1].tolist())),
    (2, "directly linked agent", tuple(TX_COLORS[2].tolist())),
    (3, "own cell", tuple(TX_COLORS[3].tolist())),
    (4, "failed link", tuple(TX_COLORS[4].tolist())),
)
MAP_KINDS: tuple[str, ...] = ("specific", "collaborative", "transmission")  # obs channel order

# 2-D draw order (higher on top).
DRAW_GROUND_TRUTH = 0.0
DRAW_COMM = 1.0
DRAW_DETECTION = 2.0
DRAW_TRAJECTORY = 3.0
DRAW_LINKS = 4.0
DRAW_FAILED_LINKS = 4.2
DRAW_SCANS = 4.5
DRAW_MERGES = 5.0
DRAW_AGENTS = 6.0


def agent_colors(n_agents: int, alpha: int | None = None) -> np.ndarray:
    """``uint8[N, 3]`` (or ``[N, 4]`` with alpha): agent k's colour, cycling the palette."""
    c = AGENT_COLORS[np.arange(n_agents) % len(AGENT_COLORS)]
    if alpha is None:
        return c.copy()
    return np.concatenate([c, np.full((n_agents, 1), alpha, np.uint8)], axis=1)


def cell_to_scene(yx: np.ndarray, n: int) -> np.ndarray:
    """Grid cells ``[..., 2]`` as (y, x) -> scene points ``float32[..., 2]`` as (u, v).

    Maps are logged flipped (np.flipud) so +y is up on screen; image pixel (col, row) covers
    [col, col+1] x [row, row+1]. So cell (y, x) has its centre at u = x + 0.5, v = n - y - 0.5.
    """
    yx = np.asarray(yx, dtype=np.float32)
    out = np.empty(yx.shape, dtype=np.float32)
    out[..., 0] = yx[..., 1] + 0.5
    out[..., 1] = n - yx[..., 0] - 0.5
    return out


def metres_to_scene(xy: np.ndarray, n: int, cell_size: float) -> np.ndarray:
    """World points in metres ``[..., 2]`` as (x, y), origin at the arena's bottom-left corner ->
    scene points (u, v) in cells, consistent with :func:`cell_to_scene`."""
    xy = np.asarray(xy, dtype=np.float32)
    out = np.empty(xy.shape, dtype=np.float32)
    out[..., 0] = xy[..., 0] / cell_size
    out[..., 1] = n - xy[..., 1] / cell_size
    return out
