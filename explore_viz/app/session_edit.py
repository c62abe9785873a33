"""The arena and box editor of the live session (`session.editor`) and its arena files.

The editor reads the session's layout (`Layout`, a copy taken under the session's lock) and
hands every edit back through one function, `restart(arena, starts, world_data)` (the session's
`apply_layout`), which validates first so a refused edit (EditRefused) changes nothing and
restarts the episode at step 0 otherwise.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import explore_viz.app.arena_files as arena_files
import explore_viz.app.layout as layout
from explore_viz.app.layout import EditRefused, check_layout
from explore_viz.app.settings import checked_length, checked_whole
from explore_viz.app.snapshot import WORLD_GRID, WORLD_TURTLEBOT
from explore_viz.errors import UserError

Starts = list[tuple[int, int]]


@dataclasses.dataclass(frozen=True)
class Layout:
    """What an edit starts from: the world edited (grid or TurtleBot3 boxes), starts and team."""

    world: str  # WORLD_GRID / WORLD_TURTLEBOT
    arena: np.ndarray  # uint8 [n, n]: run 0's grid
    world_data: Any  # the TurtleBot3 World (its boxes), None in the grid world until one was shown
    starts: Starts
    agents: list[str]
    seed: int
    cell_size: float
    grid_size: int


def layout_options(world: str, arena: np.ndarray, world_data: Any, starts: Starts, agents: list[str]) -> dict[str, Any]:
    """The env's reset options of a layout (grid world: the arena and starts; TurtleBot3 world:
    the starts, its boxes rasterized and checked by robots.validate_world), or UserError /
    ValueError why it cannot be explored (an obstacle on a start, free space split)."""
    options: dict[str, Any] = {"starts": [tuple(s) for s in starts]}
    if world == WORLD_GRID:
        grid = options["arena"] = np.asarray(arena, dtype=np.uint8)
    else:
        from explore_viz.robots import validate_world

        grid = validate_world(world_data)
    check_layout(grid, starts, agents)
    return options


class LayoutEditor:
    """Cell, start and box edits and arena files; every edit restarts the episode at step 0.

    `lock`: the session's; `current()`: its layout now; `restart(arena, starts, world_data)`: apply
    one (arena None: the current grid; world_data None: the current world).
    """

    def __init__(self, lock: threading.RLock, current: Callable[[], Layout],
                 restart: Callable[[np.ndarray | None, Starts, Any], None]) -> None:
        self.lock = lock
        self.current = current
        self.restart = restart

    # ----- editing (layout computes, restart checks and applies) -----
    def toggle_cell(self, y: int, x: int, brush: int = 1) -> int:
        """Flip cell (y, x) (and the brush square around it) to the opposite of (y, x).

        Returns the new value. Refused (EditRefused, nothing changed) when it would put an
        obstacle on a start or split free space.
        """
        with self.lock:
            now = self._grid("cells are edited in the grid world; move boxes in TurtleBot3 mode")
            grid, value = layout.toggled(now.arena, int(y), int(x), brush)
            self.restart(grid, list(now.starts), None)
            return value

    def move_block(self, y: int, x: int, dy: int, dx: int) -> None:
        """Move the connected obstacle block holding cell (y, x) by (dy, dx) cells as one;
        refused (nothing changed) when it would cover a start or split free space."""
        with self.lock:
            now = self._grid("obstacle blocks are moved in the grid world; move boxes in TurtleBot3 mode")
            if (dy, dx) == (0, 0):
                return
            self.restart(layout.moved_block(now.arena, int(y), int(x), int(dy), int(dx)), list(now.starts), None)

    def paint_cells(self, cells: list[tuple[int, int]], value: int) -> None:
        """Set every cell of a drag path to obstacle (1) or free (0), as one edit."""
        with self.lock:
            now = self._grid("cells are painted in the grid world; move boxes in TurtleBot3 mode")
            self.restart(layout.painted(now.arena, cells, value), list(now.starts), None)

    def _grid(self, refusal: str) -> Layout:
        now = self.current()
        if now.world != WORLD_GRID:
            raise EditRefused(refusal)
        return now

    def set_start(self, agent: str, y: int, x: int) -> None:
        with self.lock:
            now = self.current()
            if agent not in now.agents:
                raise UserError(f"unknown agent {agent!r}")
            self.restart(None, layout.with_start(now.starts, now.agents.index(agent), y, x), None)

    def set_start_text(self, agent: str, text: str) -> None:
        """A start typed as "y, x" (or "(y, x)")."""
        try:
            y, x = (int(v) for v in str(text).replace("(", " ").replace(")", " ").replace(",", " ").split())
        except ValueError as err:
            raise EditRefused(f"start must be two integers 'y, x', got {text!r}") from err
        self.set_start(agent, y, x)

    def set_start_at(self, agent: str, x_m: float, y_m: float) -> None:
        """A start dragged to (x, y) metres: the cell under it."""
        with self.lock:
            l = self.current().cell_size
            self.set_start(agent, int(y_m // l), int(x_m // l))

    def _boxes(self, now: Layout) -> list[Any]:
        if now.world != WORLD_TURTLEBOT:
            raise EditRefused("boxes exist in the TurtleBot3 world; edit cells in the grid world")
        return list(now.world_data.boxes)

    def _with_boxes(self, now: Layout, boxes: list[Any]) -> None:
        self.restart(None, list(now.starts), dataclasses.replace(now.world_data, boxes=boxes))

    def set_box(self, index: int, x: float | None, y: float | None, yaw: float | None = None,
                w: float | None = None, h: float | None = None) -> None:
        """Move / rotate / resize box `index` (metres, radians); refused if the world breaks."""
        with self.lock:
            now = self.current()
            self._with_boxes(now, layout.with_box_changed(self._boxes(now), int(index), x=x, y=y, yaw=yaw, w=w, h=h))

    def resize_box(self, index: Any, w: Any, h: Any) -> None:
        """Box `index` `w` x `h` metres (what a tab sent: NaN or 1e12 m are refused)."""
        with self.lock:
            side = self.current().grid_size * self.current().cell_size
            i = checked_whole(index, "box #", 0, 10**6)
            self.set_box(i, None, None, w=checked_length(w, "box width", 0.01, side),
                         h=checked_length(h, "box depth", 0.01, side))

    def add_box(self, x: float | None = None, y: float | None = None, w: float = 1.0, h: float = 1.0,
                yaw: float = 0.0) -> int:
        """A box at (x, y) metres (default: the arena's centre); returns its index."""
        from explore_viz.robots import Box

        with self.lock:
            now = self.current()
            half = now.grid_size * now.cell_size / 2
            boxes = self._boxes(now) + [Box(float(half if x is None else x), float(half if y is None else y),
                                            float(w), float(h), float(yaw))]
            self._with_boxes(now, boxes)
            return len(boxes) - 1

    def delete_box(self, index: Any) -> None:
        with self.lock:
            now = self.current()
            self._with_boxes(now, layout.without_box(self._boxes(now), checked_whole(index, "box #", 0, 10**6)))

    # ----- arena files -----
    def load_arena_file(self, path: str | os.PathLike) -> None:
        """Grid world: an arena JSON or ROS map YAML (its starts, else starts drawn from the seed).
        TurtleBot3 world: a world JSON or a map YAML (its setup 1 starts, else the current ones)."""
        with self.lock:
            now = self.current()
        # Read without the lock (a slow disk must not freeze every tab); the read is bounded and
        # refuses FIFOs and devices (fileio.read_bounded).
        data: Any = None
        arena = None
        if now.world == WORLD_TURTLEBOT:
            data = arena_files.read_world(path)
        elif arena_files.is_map_file(path):  # a ROS map YAML at the env's cell size
            arena = arena_files.map_arena(path, now.cell_size)
        else:
            data = arena_files.json_from_file(path, "arena")
        with self.lock:
            if self.current().world != now.world:
                raise UserError("the world was switched while the file was read; load it again")
            if now.world == WORLD_TURTLEBOT:
                self._load_world(data)
            elif arena is not None:
                now = self.current()
                self._load_fitted(*arena_files.fitted_layout(arena, str(path), now.grid_size, len(now.agents)))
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
            if self.current().world == WORLD_TURTLEBOT:
                self._load_world(arena_files.world_layout(data, source))
            else:
                self._load_grid(data, source)

    def _load_grid(self, data: Any, source: str) -> None:
        now = self.current()
        self._load_fitted(*arena_files.grid_layout(data, source, now.grid_size, len(now.agents)))

    def _load_fitted(self, grid: Any, starts: Starts | None) -> None:
        if starts is None:
            now = self.current()
            starts = layout.seeded_starts(grid, len(now.agents), now.seed)
        self.restart(grid, starts, None)

    def _load_world(self, world: Any) -> None:
        starts = world.start_cells(1) if 1 in world.setups else list(self.current().starts)
        self.restart(None, starts, world)

    def save_arena_file(self, path: str | os.PathLike, name: str | None = None) -> Path:
        """Grid world: arena JSON with the starts (a ``.yaml`` path: a ROS map_server pair). TurtleBot3
        world: world JSON (boxes). Atomic."""
        with self.lock:
            now = self.current()
            p = arena_files.save_target(path)
            if now.world == WORLD_TURTLEBOT:
                arena_files.save_world_file(p, now.world_data, name or p.stem)
            else:
                arena_files.save_grid_arena(p, now.arena, now.starts, now.cell_size, name or p.stem)
            return p

    def arena_json_bytes(self) -> bytes:
        """What Save would write, as bytes for a download."""
        with self.lock:
            now = self.current()
            name = f"explore-viz-seed{now.seed}"
            if now.world == WORLD_TURTLEBOT:
                return arena_files.world_bytes(now.world_data, name)
            return arena_files.grid_arena_bytes(now.arena, now.starts, now.cell_size, name)
