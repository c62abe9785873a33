"""The app's arena files: grid-world arenas and TurtleBot3 worlds as JSON, to and from bytes
(upload, download) and files (Save, Load); ROS map YAML files (Load, Save by extension, serve
--arena; not Upload: the image lies beside the YAML). Every problem is a one-line UserError naming the
file; saving to a file is atomic (env's save_arena, robots' save_world). Loading runs no code.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from explore_viz.env.arena import Arena, arena_from_dict, arena_json, load_arena, save_arena
from explore_viz.env.map_yaml import is_map_yaml
from explore_viz.errors import UserError
from explore_viz.fileio import parse_json, read_json


def json_from_bytes(content: bytes, source: str) -> Any:
    """Parse uploaded JSON; UserError naming `source` on any problem."""
    try:
        return parse_json(bytes(content), source)
    except ValueError as err:
        raise UserError(str(err)) from None


def json_from_file(path: str | os.PathLike, kind: str) -> Any:
    try:
        return read_json(path, kind)
    except ValueError as err:  # one line naming the file and the problem
        raise UserError(str(err)) from None


def grid_layout(data: Any, source: str, grid_size: int,
                n_agents: int) -> tuple[np.ndarray, list[tuple[int, int]] | None]:
    """(grid uint8 [n, n], starts or None) of an arena JSON object that fits the app's arena."""
    try:
        arena = arena_from_dict(data, source=source)
    except ValueError as err:
        raise UserError(str(err)) from None
    return fitted_layout(arena, source, grid_size, n_agents)


def is_map_file(name: str | os.PathLike) -> bool:
    """A ROS map_server map YAML (its image lies beside it), by extension."""
    return is_map_yaml(name)


def map_arena(path: str | os.PathLike, cell_size: float = 0.5) -> Arena:
    """A ROS map YAML (or arena JSON) file as an arena at ``cell_size``; UserError naming the file."""
    try:
        return load_arena(path, cell_size=cell_size)
    except ValueError as err:
        raise UserError(str(err)) from None


def fitted_layout(arena: Arena, source: str, grid_size: int,
                  n_agents: int) -> tuple[np.ndarray, list[tuple[int, int]] | None]:
    """(grid, starts or None) of an arena that fits the app's ``grid_size`` and agent count."""
    grid = np.asarray(arena.grid, dtype=np.uint8)
    if grid.shape != (grid_size, grid_size):
        raise UserError(f"arena {source} is {grid.shape[0]}x{grid.shape[1]}, "
                        f"the app runs {grid_size}x{grid_size}")
    starts = [tuple(map(int, s)) for s in arena.starts] if arena.starts else None
    if starts is not None and len(starts) != n_agents:
        raise UserError(f"arena {source} has {len(starts)} starts for {n_agents} agents")
    return grid, starts


def world_layout(data: Any, source: str) -> Any:
    """A robots.World from a world JSON object (UserError naming the problem)."""
    from explore_viz.robots import world_from_dict

    return world_from_dict(data, source=source)


def read_world(path: str | os.PathLike) -> Any:
    """A world file, or a name in static/worlds ('paper')."""
    from explore_viz.robots import load_world

    return load_world(path)


def _arena(grid: np.ndarray, starts: list[tuple[int, int]], cell_size: float, name: str) -> Arena:
    return Arena(name=name, grid=np.asarray(grid, dtype=np.uint8).copy(), cell_size=cell_size,
                 starts=[list(s) for s in starts])


def grid_arena_bytes(grid: np.ndarray, starts: list[tuple[int, int]], cell_size: float, name: str) -> bytes:
    """The arena file (with the starts) as bytes, exactly as Save writes it."""
    try:
        return arena_json(_arena(grid, starts, cell_size, name)).encode("utf-8")
    except ValueError as err:
        raise UserError(str(err)) from None


def world_bytes(world: Any, name: str) -> bytes:
    """The world file as bytes (validated as Save validates it)."""
    from explore_viz.robots import validate_world

    world = dataclasses.replace(world, name=name)
    validate_world(world)
    return (json.dumps(world.to_dict(), indent=2) + "\n").encode("utf-8")


def save_target(path: str | os.PathLike) -> Path:
    """Where Save may write: an existing folder's file that is new or already an arena / world
    file (never a policy.json or anything else Save would destroy)."""
    p = Path(path)
    if not p.parent.is_dir():
        raise UserError(f"cannot save arena: folder {p.parent} does not exist")
    if p.is_dir():
        raise UserError(f"cannot save arena: {p} is a folder")
    if p.exists() and not _is_layout_file(p):
        raise UserError(f"cannot save arena over {p}: it is not an arena or world file (choose another name)")
    return p


def _is_layout_file(p: Path) -> bool:
    try:
        data = read_json(p, "arena")
    except ValueError:
        return False
    return isinstance(data, dict) and ("rows" in data or "boxes" in data) and "format" not in data


def save_grid_arena(path: Path, grid: np.ndarray, starts: list[tuple[int, int]], cell_size: float,
                    name: str) -> None:
    try:
        save_arena(_arena(grid, starts, cell_size, name), path)  # atomic (temp file + os.replace)
    except ValueError as err:
        raise UserError(str(err)) from None


def save_world_file(path: Path, world: Any, name: str) -> None:
    from explore_viz.robots import save_world

    save_world(dataclasses.replace(world, name=name), path)  # atomic
