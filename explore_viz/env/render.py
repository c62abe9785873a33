"""RGB images of an arena for people: +y up, crisp cells."""

from __future__ import annotations

import numpy as np

from explore_viz.env.grid import FREE, OCCUPIED, UNKNOWN, merge_maps

AGENT_COLORS = np.array(
    [(228, 26, 28), (55, 126, 184), (77, 175, 74), (152, 78, 163), (255, 127, 0),
     (166, 86, 40), (247, 129, 191), (153, 153, 153)], dtype=np.uint8)
# Map palette: free, occupied, unknown (the paper's Fig. 2: white / orange / grey).
MAP_COLORS = np.array([(245, 245, 245), (230, 120, 40), (150, 150, 150)], dtype=np.uint8)
# Transmission palette: outside, inside, linked agent, own cell, agent whose link failed (grid.TM_*).
TRANSMISSION_COLORS = np.array([(40, 40, 40), (90, 140, 200), (250, 210, 60), (230, 30, 30), (120, 120, 120)],
                               dtype=np.uint8)
LINK_COLOR = np.array([250, 210, 60], np.uint8)
FAILED_LINK_COLOR = np.array([110, 110, 110], np.uint8)


def agent_color(k: int) -> np.ndarray:
    return AGENT_COLORS[k % len(AGENT_COLORS)]


def map_image(grid: np.ndarray, scale: int = 1, palette: np.ndarray = MAP_COLORS) -> np.ndarray:
    """Colour a class map (values index ``palette``), flip so +y is up, upscale by ``scale``."""
    img = palette[np.flipud(np.asarray(grid))]
    if scale > 1:
        img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
    return img


def _line(img: np.ndarray, p0: tuple[float, float], p1: tuple[float, float], color: np.ndarray) -> None:
    steps = int(max(abs(p1[0] - p0[0]), abs(p1[1] - p0[1]))) + 1
    rr = np.linspace(p0[0], p1[0], steps).round().astype(int)
    cc = np.linspace(p0[1], p1[1], steps).round().astype(int)
    ok = (rr >= 0) & (rr < img.shape[0]) & (cc >= 0) & (cc < img.shape[1])
    img[rr[ok], cc[ok]] = color


def render_rgb(arena: np.ndarray, maps: np.ndarray, positions: np.ndarray, links: np.ndarray,
               scale: int = 10, failed_links: np.ndarray | None = None) -> np.ndarray:
    """The true arena, dimmed where no agent knows it, with agents and their direct links (links
    that failed this step in grey)."""
    n = arena.shape[0]
    team = merge_maps(maps[:, 1])  # what the team knows
    base = np.where(arena == OCCUPIED, OCCUPIED, FREE)
    colors = MAP_COLORS[base].astype(np.float32)
    unknown = team == UNKNOWN
    colors[unknown] = colors[unknown] * 0.45 + MAP_COLORS[UNKNOWN] * 0.55
    img = np.repeat(np.repeat(colors.astype(np.uint8), scale, axis=0), scale, axis=1)
    img = np.ascontiguousarray(np.flipud(img))

    def centre(y: int, x: int) -> tuple[float, float]:
        return (n - 1 - y) * scale + scale / 2, x * scale + scale / 2

    N = len(positions)
    for i in range(N):
        for j in range(i + 1, N):
            if links[i, j]:
                _line(img, centre(*positions[i]), centre(*positions[j]), LINK_COLOR)
            elif failed_links is not None and failed_links[i, j]:
                _line(img, centre(*positions[i]), centre(*positions[j]), FAILED_LINK_COLOR)
    for k, (y, x) in enumerate(positions):
        r0 = (n - 1 - int(y)) * scale
        c0 = int(x) * scale
        m = max(1, scale // 8)
        img[r0 + m: r0 + scale - m, c0 + m: c0 + scale - m] = agent_color(k)
    return img
