"""The arena and box editing and arena-file half of the live `Session` (a mixin).

`Session` inherits it: the methods take the session's lock and restart the episode through
`_apply_layout`, which validates first so a refused edit (EditRefused) changes nothing. The host
provides `lock`, `world`, `world_data`, `env`, `config`, `agents`, `seed`, `starts`, `edits`,
`check_agent(agent)`, `env_for(world_data)` and `reset_env(env, options, world_data)`.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

import explore_viz.app.arena_files as arena_files
import explore_viz.app.layout as layout
from explore_viz.app.layout import EditRefused, check_layout
from explore_viz.app.snapshot import WORLD_GRID, WORLD_TURTLEBOT
from explore_viz.errors import UserError


class LayoutEditing:
    """Cell, start and box edits and arena files; every edit restarts the episode at step 0."""

    def _apply_layout(self, arena: np.ndarray | None, starts: list[tuple[int, int]],
                      world_data: Any = None) -> None:
        """Validate, then restart the episode on a fresh env; on any error nothing changes.

        Grid world: `arena` is the new grid. TurtleBot3 world: `world_data` the new boxes
        (rasterized and checked by robots.validate_world).
        """
        options: dict[str, Any] = {"starts": [tuple(s) for s in starts]}
        world_data = self.world_data if world_data is None else world_data
        try:
            if self.world == WORLD_GRID:
                grid = np.asarray(self.env.arena if arena is None else arena, dtype=np.uint8)
                options["arena"] = grid
            else:
                from explore_viz.robots import validate_world

                grid = validate_world(world_data)
            check_layout(grid, starts, self.agents)
            env = self.env_for(world_data)
            self.reset_env(env, options, world_data)  # assigns nothing unless env.reset succeeds
        except (ValueError, UserError) as err:
            raise EditRefused(str(err)) from err
        self.world_data = world_data
        self.starts = [tuple(map(int, s)) for s in starts]
        self.edits += 1

    # ----- editing (layout computes, _apply_layout checks and applies) -----
    def toggle_cell(self, y: int, x: int, brush: int = 1) -> int:
        """Flip cell (y, x) (and the brush square around it) to the opposite of (y, x).

        Returns the new value. Refused (EditRefused, nothing changed) when it would put an
        obstacle on a start or split free space.
        """
        with self.lock:
            if self.world != WORLD_GRID:
                raise EditRefused("cells are edited in the grid world; move boxes in TurtleBot3 mode")
            grid, value = layout.toggled(self.env.arena, int(y), int(x), brush)
            self._apply_layout(grid, list(self.starts))
            return value

    def move_block(self, y: int, x: int, dy: int, dx: int) -> None:
        """Move the connected obstacle block holding cell (y, x) by (dy, dx) cells as one;
        refused (nothing changed) when it would cover a start or split free space."""
        with self.lock:
            if self.world != WORLD_GRID:
                raise EditRefused("obstacle blocks are moved in the grid world; move boxes in TurtleBot3 mode")
            if (dy, dx) == (0, 0):
                return
            self._apply_layout(layout.moved_block(self.env.arena, int(y), int(x), int(dy), int(dx)),
                               list(self.starts))

    def paint_cells(self, cells: list[tuple[int, int]], value: int) -> None:
        """Set every cell of a drag path to obstacle (1) or free (0), as one edit."""
        with self.lock:
            if self.world != WORLD_GRID:
                raise EditRefused("cells are painted in the grid world; move boxes in TurtleBot3 mode")
            self._apply_layout(layout.painted(self.env.arena, cells, value), list(self.starts))

    def set_start(self, agent: str, y: int, x: int) -> None:
        with self.lock:
            self.check_agent(agent)
            self._apply_layout(None, layout.with_start(self.starts, self.agents.index(agent), y, x))

    def _boxes(self) -> list[Any]:
        if self.world != WORLD_TURTLEBOT:
            raise EditRefused("boxes exist in the TurtleBot3 world; edit cells in the grid world")
        return list(self.world_data.boxes)

    def _with_boxes(self, boxes: list[Any]) -> None:
        self._apply_layout(None, list(self.starts), dataclasses.replace(self.world_data, boxes=boxes))

    def set_box(self, index: int, x: float | None, y: float | None, yaw: float | None = None,
                w: float | None = None, h: float | None = None) -> None:
        """Move / rotate / resize box `index` (metres, radians); refused if the world breaks."""
        with self.lock:
            self._with_boxes(layout.with_box_changed(self._boxes(), int(index), x=x, y=y, yaw=yaw, w=w, h=h))

    def add_box(self, x: float, y: float, w: float = 1.0, h: float = 1.0, yaw: float = 0.0) -> int:
        from explore_viz.robots import Box

        with self.lock:
            boxes = self._boxes() + [Box(float(x), float(y), float(w), float(h), float(yaw))]
            self._with_boxes(boxes)
            return len(boxes) - 1

    def delete_box(self, index: int) -> None:
        with self.lock:
            self._with_boxes(layout.without_box(self._boxes(), int(index)))

    # ----- arena files -----
    def load_arena_file(self, path: str | os.PathLike) -> None:
        """Grid world: an arena JSON or ROS map YAML (its starts, else starts drawn from the seed).
        TurtleBot3 world: a world JSON or a map YAML (its setup 1 starts, else the current ones)."""
        with self.lock:
            world, cell_size = self.world, self.config.cell_size
        # Read without the lock (a slow disk must not freeze every tab); the read is bounded and
        # refuses FIFOs and devices (fileio.read_bounded).
        data: Any = None
        arena = None
        if world == WORLD_TURTLEBOT:
            data = arena_files.read_world(path)
        elif arena_files.is_map_file(path):  # a ROS map YAML at the env's cell size
            arena = arena_files.map_arena(path, cell_size)
        else:
            data = arena_files.json_from_file(path, "arena")
        with self.lock:
            if self.world != world:
                raise UserError("the world was switched while the file was read; load it again")
            if world == WORLD_TURTLEBOT:
                self._load_world(data)
            elif arena is not None:
                self._load_fitted(*arena_files.fitted_layout(arena, str(path), self.config.grid_size,
                                                             len(self.agents)))
            else:
                self._load_grid(data, str(path))

    def load_arena_bytes(self, name: str, content: bytes) -> None:
        """Load an uploaded arena (or world) JSON."""
        source = Path(name).name or "upload"
        if arena_files.is_map_file(source):
            raise UserError(f"{source}: a map YAML names an image beside it: use Load with its path "
                            "(or serve --arena), not Upload")
        data = arena_files.json_from_bytes(content, source)
        with self.lock:
            if self.world == WORLD_TURTLEBOT:
                self._load_world(arena_files.world_layout(data, source))
            else:
                self._load_grid(data, source)

    def _load_grid(self, data: Any, source: str) -> None:
        self._load_fitted(*arena_files.grid_layout(data, source, self.config.grid_size, len(self.agents)))

    def _load_fitted(self, grid: Any, starts: list[tuple[int, int]] | None) -> None:
        if starts is None:
            starts = layout.seeded_starts(grid, len(self.agents), self.seed)
        self._apply_layout(grid, starts)

    def _load_world(self, world: Any) -> None:
        starts = world.start_cells(1) if 1 in world.setups else list(self.starts)
        self._apply_layout(None, starts, world)

    def save_arena_file(self, path: str | os.PathLike, name: str | None = None) -> Path:
        """Grid world: arena JSON with the starts (a ``.yaml`` path: a ROS map_server pair). TurtleBot3
        world: world JSON (boxes). Atomic."""
        with self.lock:
            p = arena_files.save_target(path)
            if self.world == WORLD_TURTLEBOT:
                arena_files.save_world_file(p, self.world_data, name or p.stem)
            else:
                arena_files.save_grid_arena(p, self.env.arena, self.starts, self.config.cell_size, name or p.stem)
            return p

    def arena_json_bytes(self) -> bytes:
        """What Save would write, as bytes for a download."""
        with self.lock:
            name = f"explore-viz-seed{self.seed}"
            if self.world == WORLD_TURTLEBOT:
                return arena_files.world_bytes(self.world_data, name)
            return arena_files.grid_arena_bytes(self.env.arena, self.starts, self.config.cell_size, name)
