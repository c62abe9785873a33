"""Arenas: random generation (the paper's rectangles, or structured rooms), validation, JSON load/save.

Arena JSON (docs/design.md): ``{"name", "cell_size", "rows": [...], "starts": [[y, x], ...]}`` with
``#`` occupied, ``.`` free and the FIRST row string being the TOP row (largest y). ROS map_server
maps (``.yaml`` / ``.yml`` beside an image) load and save by extension: :mod:`explore_viz.env.map_yaml`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy import ndimage

from explore_viz.env import map_yaml
from explore_viz.env.config import MAX_GRID_SIZE, EnvConfig
from explore_viz.env.structured import rooms_grid
from explore_viz.fileio import atomic_write_bytes, atomic_write_text, read_json

Start = tuple[int, int]


@dataclass
class Arena:
    """A true occupancy grid (0 free / 1 occupied, ``[y, x]``, row 0 at the bottom)."""

    name: str
    grid: np.ndarray
    cell_size: float = 0.5
    starts: list[Start] | None = None


def free_components(grid: np.ndarray) -> tuple[np.ndarray, int]:
    """4-connected components of the free cells (labels, count)."""
    return ndimage.label(grid == 0)  # the default structure is the 4-neighbour cross


def validate_arena(grid: np.ndarray, n: int | None = None, n_agents: int = 1) -> np.ndarray:
    """Return the arena as ``uint8[n, n]`` or raise ``ValueError`` naming the problem."""
    a = np.asarray(grid)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"arena must be a square 2-D array, got shape {a.shape}")
    if n is not None and a.shape != (n, n):
        raise ValueError(f"arena must be {n}x{n} for this config, got {a.shape[0]}x{a.shape[1]}")
    if a.shape[0] > MAX_GRID_SIZE:
        raise ValueError(f"arena is {a.shape[0]}x{a.shape[1]}, more than the {MAX_GRID_SIZE}x{MAX_GRID_SIZE} allowed")
    if a.dtype == bool:
        a = a.astype(np.uint8)
    if not np.isin(a, (0, 1)).all():
        raise ValueError("arena cells must be 0 (free) or 1 (occupied)")
    a = a.astype(np.uint8)
    n_free = int((a == 0).sum())
    if n_free == 0:
        raise ValueError("arena has no free cell: every cell is a wall")
    if n_free < n_agents:
        raise ValueError(f"arena has {n_free} free cells, fewer than the {n_agents} agents")
    _, count = free_components(a)
    if count > 1:
        raise ValueError(
            f"arena free space is split into {count} disconnected parts; all free cells must be "
            "4-connected (repair_connectivity() fills the smaller parts)"
        )
    return a


def _cell_index(v: object) -> int:
    """A whole number as an int; 1.5, True, NaN or "3" raise (int() would quietly truncate)."""
    if isinstance(v, (bool, np.bool_)):
        raise TypeError(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)) and float(v).is_integer():
        return int(v)
    raise ValueError(v)


def validate_starts(grid: np.ndarray, starts: Sequence[Sequence[int]], n_agents: int) -> list[Start]:
    """Return starts as a list of ``(y, x)`` or raise ``ValueError`` naming the problem."""
    n = grid.shape[0]
    pts = []
    try:
        for k, s in enumerate(starts):
            try:
                pts.append(tuple(_cell_index(v) for v in s))
            except (TypeError, ValueError):
                raise ValueError(f"start of agent_{k} {s!r} must be a (y, x) pair of whole numbers") from None
    except TypeError:
        raise ValueError("starts must be a list of (y, x) integer pairs") from None
    if len(pts) != n_agents:
        raise ValueError(f"expected {n_agents} starts (one per agent), got {len(pts)}")
    for k, p in enumerate(pts):
        if len(p) != 2:
            raise ValueError(f"start of agent_{k} must be a (y, x) pair, got {p}")
        y, x = p
        if not (0 <= y < n and 0 <= x < n):
            raise ValueError(f"start of agent_{k} {p} is outside the {n}x{n} arena")
        if grid[y, x] != 0:
            raise ValueError(f"start of agent_{k} {p} is on an obstacle")
    seen: dict[Start, int] = {}
    for k, p in enumerate(pts):
        if p in seen:
            raise ValueError(f"agent_{seen[p]} and agent_{k} share the start {p}")
        seen[p] = k
    return pts  # type: ignore[return-value]


def repair_connectivity(grid: np.ndarray, keep: Sequence[Start] = ()) -> np.ndarray:
    """Explicit repair: keep the largest free component (or the one holding ``keep``, after
    carving L-shaped corridors that join every kept cell to it) and fill the rest."""
    a = np.asarray(grid, dtype=np.uint8).copy()
    for y, x in keep:
        a[y, x] = 0
    labels, count = free_components(a)
    if count == 0:
        return a
    sizes = np.bincount(labels.ravel())[1:]
    main = int(np.argmax(sizes)) + 1
    if keep:
        main_cells = np.argwhere(labels == main)
        for y, x in keep:
            if labels[y, x] == main:
                continue
            # Carve toward the nearest cell of the main component: an L is always a valid path.
            ty, tx = main_cells[np.argmin(np.abs(main_cells - (y, x)).sum(axis=1))]
            ys = range(min(y, ty), max(y, ty) + 1)
            a[list(ys), x] = 0
            xs = range(min(x, tx), max(x, tx) + 1)
            a[ty, list(xs)] = 0
        labels, count = free_components(a)
        main = labels[keep[0]]
    a[(labels != main) & (a == 0)] = 1
    return a


def rectangles_grid(rng: np.random.Generator, config: EnvConfig) -> np.ndarray:
    """Obstacle grid of random rectangles: density drawn from ``config.obstacle_density``,
    rectangle sides from ``config.obstacle_size`` (the paper's kind of training arena)."""
    n = config.grid_size
    lo, hi = config.obstacle_density
    density = rng.uniform(lo, hi)
    smin, smax = config.obstacle_size
    grid = np.zeros((n, n), dtype=np.uint8)
    target = density * n * n
    covered = 0
    for _ in range(100):  # bounded; one batch of rectangles almost always suffices
        batch = max(8, int(4 * target / ((smin + smax) / 2) ** 2) + 8)
        sizes = rng.integers(smin, smax + 1, size=(batch, 2))
        corners = (rng.random((batch, 2)) * (n - sizes + 1).clip(min=1)).astype(np.int64)
        for (h, w), (y0, x0) in zip(sizes.tolist(), corners.tolist()):
            grid[y0: y0 + h, x0: x0 + w] = 1
            covered = int(grid.sum()) if covered + h * w >= target else covered + h * w
            if covered >= target:
                break
        if covered >= target:
            break
    return grid


def obstacle_grid(rng: np.random.Generator, config: EnvConfig) -> np.ndarray:
    """The obstacle grid of ``config.arena_generator``: "rectangles", "rooms" (see
    :mod:`explore_viz.env.structured`) or "mix" (one of the two per episode, even odds)."""
    kind = config.arena_generator
    if kind == "mix":
        kind = "rooms" if rng.random() < 0.5 else "rectangles"
    if kind == "rooms":
        return rooms_grid(rng, config.grid_size)
    return rectangles_grid(rng, config)


def generate_arena(
    rng: np.random.Generator, config: EnvConfig, starts: Sequence[Start] | None = None
) -> tuple[np.ndarray, list[Start]]:
    """A random arena of ``config.arena_generator``'s kind and starts uniform over valid placements.

    Free space is made 4-connected by construction (smaller pockets are filled), and given
    ``starts`` stay free and connected.
    """
    n = config.grid_size
    if starts is not None:
        for k, (y, x) in enumerate(starts):
            if not (0 <= y < n and 0 <= x < n):
                raise ValueError(f"start of agent_{k} {(y, x)} is outside the {n}x{n} arena")
    grid = obstacle_grid(rng, config)
    keep = [tuple(map(int, s)) for s in starts] if starts is not None else []
    grid = repair_connectivity(grid, keep=keep)
    if starts is None:
        free = np.flatnonzero(grid.ravel() == 0)
        if free.size < config.n_agents:  # degenerate config: fall back to an empty arena
            grid[:] = 0
            free = np.arange(n * n)
        chosen = rng.choice(free, size=config.n_agents, replace=False)
        start_list = [(int(c // n), int(c % n)) for c in chosen]
    else:
        start_list = validate_starts(grid, keep, config.n_agents)
    return grid, start_list


# ---------------------------------------------------------------------------------------------
# JSON files


def arena_to_dict(arena: Arena) -> dict:
    rows = ["".join("#" if v else "." for v in row) for row in np.flipud(arena.grid)]
    d: dict = {"name": arena.name, "cell_size": float(arena.cell_size), "rows": rows}
    if arena.starts:
        d["starts"] = [[int(y), int(x)] for y, x in arena.starts]
    return d


def arena_from_dict(d: object, source: str = "arena") -> Arena:
    if not isinstance(d, dict):
        raise ValueError(f"{source}: expected a JSON object with 'rows'")
    rows = d.get("rows")
    if not isinstance(rows, list) or not rows or not all(isinstance(r, str) for r in rows):
        raise ValueError(f"{source}: 'rows' must be a non-empty list of strings")
    n = len(rows)
    if n > MAX_GRID_SIZE:  # before the grid is built
        raise ValueError(f"{source}: {n} rows, more than the {MAX_GRID_SIZE} an arena may have")
    bad = [i for i, r in enumerate(rows) if len(r) != n]
    if bad:
        raise ValueError(
            f"{source}: row {bad[0]} has {len(rows[bad[0]])} characters, expected {n} (arena must be square)"
        )
    chars = set("".join(rows))
    if not chars <= {"#", "."}:
        raise ValueError(f"{source}: rows may only hold '#' and '.', found {sorted(chars - {'#', '.'})}")
    grid = np.flipud(np.array([[c == "#" for c in r] for r in rows], dtype=np.uint8)).copy()
    cell_size = d.get("cell_size", 0.5)
    if isinstance(cell_size, bool) or not isinstance(cell_size, (int, float)) or not (
            math.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"{source}: 'cell_size' must be a positive number, got {json.dumps(cell_size)}")
    name = d.get("name", "arena")
    if not isinstance(name, str):
        raise ValueError(f"{source}: 'name' must be a string")
    starts = d.get("starts")
    try:
        grid = validate_arena(grid)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None
    start_list = None
    if starts is not None:
        if not isinstance(starts, list):
            raise ValueError(f"{source}: 'starts' must be a list of [y, x] pairs")
        try:
            start_list = validate_starts(grid, starts, len(starts))
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
    return Arena(name=name, grid=grid, cell_size=float(cell_size), starts=start_list)


def load_arena(path: str | os.PathLike, cell_size: float = 0.5) -> Arena:
    """Read an arena JSON file or a ROS map YAML (resampled to ``cell_size``, the env's cell;
    JSON arenas keep their own); ``ValueError`` (one line, naming the file) on any problem."""
    if map_yaml.is_map_yaml(path):
        return arena_from_map(path, cell_size)
    return arena_from_dict(read_json(path, "arena"), source=str(Path(path)))


def arena_from_map(path: str | os.PathLike, cell_size: float = 0.5) -> Arena:
    """A map_server map as an arena: the grid of :func:`map_yaml.map_grid`, free space cut off from
    the largest free region filled (as for generated arenas), then the optional ``starts`` checked."""
    source = str(Path(path))
    grid, meta = map_yaml.map_grid(path, cell_size)
    if not (grid == 0).any():
        raise ValueError(f"{source}: the map has no free cell at {cell_size} m per cell")
    grid = repair_connectivity(grid)
    start_list = None
    if meta["starts"] is not None:
        try:
            start_list = validate_starts(grid, meta["starts"], len(meta["starts"]))
        except ValueError as e:
            why = " (or cut off from the largest free region)" if "obstacle" in str(e) else ""
            raise ValueError(f"{source}: {e}{why}") from None
    return Arena(name=meta["name"], grid=validate_arena(grid), cell_size=float(cell_size), starts=start_list)


def arena_json(arena: Arena) -> str:
    """Validate, then the arena file's text (rows top-first, one per line so it reads like a map)."""
    grid = validate_arena(arena.grid)
    if arena.starts:
        validate_starts(grid, arena.starts, len(arena.starts))
    d = arena_to_dict(Arena(arena.name, grid, arena.cell_size, arena.starts))
    lines = ["{", f'"name": {json.dumps(d["name"])},', f'"cell_size": {d["cell_size"]},', '"rows": [']
    lines += [f'"{r}",' for r in d["rows"][:-1]] + [f'"{d["rows"][-1]}"']
    if "starts" in d:
        lines += ["],", f'"starts": {json.dumps(d["starts"])}']
    else:
        lines += ["]"]
    lines += ["}"]
    return "\n".join(lines) + "\n"


def save_arena(arena: Arena, path: str | os.PathLike) -> None:
    """Validate, then write `arena_json` atomically; a ``.yaml`` path writes a map_server pair
    instead (the YAML and its trinary PGM beside it, each atomically, the image first)."""
    text = arena_json(arena)  # validates
    try:
        if map_yaml.is_map_yaml(path):
            image = map_yaml.image_path_for(path)
            yaml_text, pgm = map_yaml.map_files(arena.grid, arena.cell_size, arena.name, arena.starts, image.name)
            atomic_write_bytes(image, pgm)
            atomic_write_text(path, yaml_text)
        else:
            atomic_write_text(path, text)
    except OSError as e:
        raise ValueError(f"{path}: cannot write arena ({e.strerror})") from None
