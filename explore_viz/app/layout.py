"""Arena and start edits as pure functions: each returns the edited layout or refuses.

The session applies a result only after `check_layout` passed, so a refused edit changes nothing.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from explore_viz.env.arena import free_components as free_labels
from explore_viz.errors import UserError


class EditRefused(UserError):
    """An edit that would break the arena; the message says why and nothing changed."""


def free_components(arena: np.ndarray) -> int:
    """Number of 4-connected components of free cells."""
    return int(free_labels(np.asarray(arena))[1])


def check_layout(arena: np.ndarray, starts: list[tuple[int, int]], names: list[str]) -> None:
    """Raise EditRefused when the arena/starts pair breaks docs/design.md's rules."""
    n = arena.shape[0]
    seen: dict[tuple[int, int], str] = {}
    for name, (y, x) in zip(names, starts):
        if not (0 <= y < n and 0 <= x < n):
            raise EditRefused(f"{name}'s start ({y}, {x}) is outside the {n}x{n} arena")
        if arena[y, x]:
            raise EditRefused(f"{name}'s start ({y}, {x}) would be on an obstacle")
        if (y, x) in seen:
            raise EditRefused(f"{name} and {seen[(y, x)]} would start on the same cell ({y}, {x})")
        seen[(y, x)] = name
    parts = free_components(arena)
    if parts > 1:
        raise EditRefused(f"free space would split into {parts} disconnected parts")
    if int((arena == 0).sum()) < len(starts):
        raise EditRefused("not enough free cells for every agent")


def brush_cells(y: int, x: int, brush: int, n: int) -> list[tuple[int, int]]:
    """The cells of a `brush` x `brush` square around (y, x) that lie in the n x n arena."""
    lo = -((brush - 1) // 2)
    return [(y + dy, x + dx) for dy in range(lo, lo + brush) for dx in range(lo, lo + brush)
            if 0 <= y + dy < n and 0 <= x + dx < n]


def toggled(grid: np.ndarray, y: int, x: int, brush: int = 1) -> tuple[np.ndarray, int]:
    """A copy of `grid` with the brush square around (y, x) set to the opposite of (y, x), and that value."""
    n = grid.shape[0]
    if not (0 <= y < n and 0 <= x < n):
        raise EditRefused(f"cell ({y}, {x}) is outside the {n}x{n} arena")
    out = np.asarray(grid, dtype=np.uint8).copy()
    value = 1 - int(out[y, x])
    for cy, cx in brush_cells(y, x, max(1, int(brush)), n):
        out[cy, cx] = value
    return out, value


def obstacle_block(grid: np.ndarray, y: int, x: int) -> np.ndarray:
    """The cells [K, 2] (y, x) of the 4-connected obstacle block holding cell (y, x)."""
    from scipy.ndimage import label

    g = np.asarray(grid) > 0
    n = g.shape[0]
    if not (0 <= y < n and 0 <= x < n) or not g[y, x]:
        raise EditRefused(f"cell ({y}, {x}) is not an obstacle")
    labels, _ = label(g)
    return np.argwhere(labels == labels[y, x])


def moved_block(grid: np.ndarray, y: int, x: int, dy: int, dx: int) -> np.ndarray:
    """A copy of `grid` with the obstacle block holding (y, x) moved by (dy, dx) cells."""
    cells = obstacle_block(grid, y, x)
    n = grid.shape[0]
    to = cells + np.array([dy, dx])
    if (to < 0).any() or (to >= n).any():
        raise EditRefused(f"the block would leave the {n}x{n} arena")
    out = np.asarray(grid, dtype=np.uint8).copy()
    out[cells[:, 0], cells[:, 1]] = 0
    out[to[:, 0], to[:, 1]] = 1
    return out


def painted(grid: np.ndarray, cells: list[tuple[int, int]], value: int) -> np.ndarray:
    """A copy of `grid` with `cells` (those inside it) set to `value` (1 paints, 0 erases)."""
    out = np.asarray(grid, dtype=np.uint8).copy()
    n = out.shape[0]
    inside = [(y, x) for y, x in cells if 0 <= y < n and 0 <= x < n]
    if not inside:
        raise EditRefused("the drag did not cross the arena")
    ys, xs = zip(*inside)
    out[list(ys), list(xs)] = int(value)
    return out


def with_start(starts: list[tuple[int, int]], index: int, y: int, x: int) -> list[tuple[int, int]]:
    out = list(starts)
    out[index] = (int(y), int(x))
    return out


def seeded_starts(grid: np.ndarray, n_agents: int, seed: int) -> list[tuple[int, int]]:
    """`n_agents` distinct free cells drawn from `seed` (an arena file without starts)."""
    rng = np.random.default_rng(seed)
    free = np.argwhere(grid == 0)
    if len(free) < n_agents:
        raise EditRefused("not enough free cells for every agent")
    pick = rng.choice(len(free), size=n_agents, replace=False)
    return [tuple(map(int, free[i])) for i in pick]


# ----- TurtleBot3 world: boxes (robots.Box: x, y, w, h, yaw) -----
def _checked_index(boxes: list[Any], index: int) -> int:
    if not 0 <= index < len(boxes):
        raise EditRefused(f"there is no box {index} (the world has {len(boxes)})")
    return index


def with_box_changed(boxes: list[Any], index: int, **changes: float | None) -> list[Any]:
    """Box `index` moved / rotated / resized (metres, radians); a None change keeps the value."""
    out = list(boxes)
    i = _checked_index(out, index)
    out[i] = dataclasses.replace(out[i], **{k: float(v) for k, v in changes.items() if v is not None})
    return out


def without_box(boxes: list[Any], index: int) -> list[Any]:
    out = list(boxes)
    del out[_checked_index(out, index)]
    return out
