"""The arena edits of the live app (`panels.PanelActions` and the scene's pointer input), a mixin
of `server.App`: start texts, boxes, arena files and the clicks and drags on the arena.

The host provides `session`, `act(client, fn, *args)`, `notify(client, title, body, color)`,
`server` (viser) and `view_options`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from explore_viz.app.layout import EditRefused
from explore_viz.app.settings import checked_length, checked_whole
from explore_viz.app.snapshot import WORLD_GRID


class EditActions:
    """Start texts, boxes, arena files, clicks and drags on the arena."""

    def set_start_text(self, client: Any, agent: str, text: str) -> None:
        def set_start() -> None:
            try:
                y, x = (int(v) for v in text.replace("(", " ").replace(")", " ").replace(",", " ").split())
            except ValueError as err:
                raise EditRefused(f"start must be two integers 'y, x', got {text!r}") from err
            self.session.set_start(agent, y, x)
        self.act(client, set_start)

    def add_box(self, client: Any) -> None:
        half = self.session.config.grid_size * self.session.config.cell_size / 2
        self.act(client, self.session.add_box, half, half)

    def resize_box(self, client: Any, index: Any, w: Any, h: Any) -> None:
        def resize() -> None:  # a tab may send anything: NaN, 1e12 m
            side = self.session.config.grid_size * self.session.config.cell_size
            i = checked_whole(index, "box #", 0, 10**6)
            self.session.set_box(i, None, None, w=checked_length(w, "box width", 0.01, side),
                                 h=checked_length(h, "box depth", 0.01, side))
        self.act(client, resize)

    def delete_box(self, client: Any, index: Any) -> None:
        self.act(client, lambda: self.session.delete_box(int(index)))

    def save_arena(self, client: Any, path: str) -> None:
        p = self.act(client, self.session.save_arena_file, Path(path).expanduser())
        if p is not None:
            self.notify(None, "Arena saved", str(p.resolve()), color="green")

    def load_arena(self, client: Any, path: str) -> None:
        self.act(client, self.session.load_arena_file, Path(path).expanduser())

    def download_arena(self, client: Any) -> None:
        data = self.act(client, self.session.arena_json_bytes)
        if data is not None:
            self.server.send_file_download("arena.json", data, save_immediately=True)

    def upload_arena(self, client: Any, name: str, content: bytes) -> None:
        self.act(client, self.session.load_arena_bytes, name, content)

    def click_cell(self, client: Any, y: int, x: int) -> None:
        if self.view_options.click_edits and self.session.world == WORLD_GRID:
            self.act(client, self.session.toggle_cell, y, x, self.view_options.brush)

    def move_block(self, client: Any, y: int, x: int, dy: int, dx: int) -> None:
        self.act(client, self.session.move_block, y, x, dy, dx)

    def paint_cells(self, client: Any, cells: list[tuple[int, int]], value: int) -> None:
        self.act(client, self.session.paint_cells, cells, value)

    def drag_box(self, client: Any, index: int, x: float, y: float, yaw: float) -> None:
        self.act(client, self.session.set_box, index, x, y, yaw)

    def drag_start(self, client: Any, agent: str, px: float, py: float) -> None:
        l = self.session.config.cell_size
        self.act(client, self.session.set_start, agent, int(py // l), int(px // l))

