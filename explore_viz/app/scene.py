"""The 3-D scene: one `RunLayer` per run (arena blocks, ground map overlay, agents, trajectories,
squares, network), side by side along x, plus run 0's edit gizmos and the arena's pointer input.

All nodes live on `server.scene`, so every browser tab sees the same scene. World frame:
x right, y up (REP-103), z up; cell (y, x) has its centre at ((x+0.5)·l, (y+0.5)·l, 0) in its
run's copy (run i is shifted by i·(n + RUN_GAP_CELLS)·l along x).
Cheap per-step updates only: agent frame positions, instance colours of the block batch, one
ground PNG, trajectory points and fixed-size edge arrays (points and colours never change
shape within a node, so the client never sees a half-updated node).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from explore_viz.app.geometry import BLOCK_HEIGHT, cells_between, ray_at_height, ray_to_cell
from explore_viz.app.scene_run import OVERLAY_SCALE, RunLayer
from explore_viz.app.snapshot import WORLD_GRID, Snapshot
from explore_viz.palette import agent_color

__all__ = ["ARENA_DRAGS", "OVERLAYS", "OVERLAY_SCALE", "SceneView", "ViewOptions"]

OVERLAYS = ("team knowledge", "agent-specific", "collaborative", "transmission", "none")
ARENA_DRAGS = ("move obstacle block", "paint obstacles", "erase obstacles", "off")  # a left drag on the arena
RUN_GAP_CELLS = 6  # cells of empty floor between side-by-side runs


@dataclasses.dataclass(frozen=True)
class ViewOptions:
    """How the scene is drawn and what a click on it does (the View and Edit folders)."""

    overlay: str = OVERLAYS[0]  # ground image
    overlay_agent: int = 0  # whose map the ground image shows
    show_squares: bool = True  # detection and comm squares
    drag_starts: bool = False  # start gizmos shown
    edit_boxes: bool = False  # box gizmos shown (TurtleBot3 world)
    click_edits: bool = True  # a click on the arena toggles cells (grid world)...
    brush: int = 1  # ... in a brush x brush square
    arena_drag: str = ARENA_DRAGS[0]  # what a left drag on run 0's arena does (grid world)


@dataclasses.dataclass
class ArenaEdits:
    """What the scene's pointer input asks the app for (each with the tab that asked)."""

    click_cell: Callable[[Any, int, int], None]
    drag_start: Callable[[Any, str, float, float], None]
    drag_box: Callable[[Any, int, float, float, float], None] | None = None
    move_block: Callable[[Any, int, int, int, int], None] | None = None  # (y, x) of a block, (dy, dx)
    paint: Callable[[Any, list[tuple[int, int]], int], None] | None = None  # cells, value


def team_key(snap: Snapshot) -> tuple[Any, ...]:
    """What the scene's nodes are built for: agents, arena side, squares (Settings change it)."""
    return tuple(snap.agents), snap.n, snap.config.cell_size, snap.config.detection_pad, snap.config.comm_pad


class SceneView:
    """Owns every scene node; `update(snap)` redraws what changed since the last call."""

    def __init__(self, server: viser.ViserServer, snap: Snapshot, edits: ArenaEdits) -> None:
        self.server = server
        self.scene = server.scene
        self.options = ViewOptions()
        self.edits = edits
        self._arena_version = -1
        self._step_version = -1
        self._overlay_key: Any = None
        self._gesture: dict[str, Any] = {}  # the arena drag under way
        self.box_gizmos: list[Any] = []
        sc = self.scene
        sc.set_up_direction("+z")
        # Top-down view: shadows and the HDR environment cost a lot under software WebGL.
        sc.configure_default_lights(True, cast_shadow=False)
        sc.configure_environment_map(None)
        self.layers: list[RunLayer] = []
        self.start_gizmos: list[Any] = []
        self._build(snap)

        @sc.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            cell = self._cell_under(np.array(event.ray_origin), np.array(event.ray_direction))
            if cell is not None:
                self.edits.click_cell(event.client, cell[0], cell[1])

        self.update(snap, force=True)

    def _build(self, snap: Snapshot) -> None:
        """Run 0's layer, the start gizmos and the first camera, for `snap`'s team and arena."""
        side = snap.n * snap.config.cell_size
        self._n, self._cell = snap.n, snap.config.cell_size
        # Looking down from the south, aimed right of centre so the panel does not hide the arena.
        self.server.initial_camera.position = (0.62 * side, -0.16 * side, 0.86 * side)
        self.server.initial_camera.look_at = (0.62 * side, 0.44 * side, 0.0)
        self.layers = [RunLayer(self.server, snap)]
        self.start_gizmos = []
        for i, name in enumerate(snap.agents):
            gz = self.scene.add_transform_controls(f"/starts/{name}", scale=1.2, active_axes=(True, True, False),
                                                   disable_rotations=True, disable_sliders=False, visible=False)
            self.scene.add_icosphere(f"/starts/{name}/marker", radius=0.12, color=agent_color(i),
                                     position=(0, 0, 0.05), cast_shadow=False, receive_shadow=False)
            gz.on_update(self._make_drag_cb(name))
            self.start_gizmos.append(gz)
        self._paint_bound = False
        self.team_key = team_key(snap)

    def rebuild(self, snap: Snapshot) -> None:
        """Every node anew for a team or arena of another size (Settings), then drawn."""
        with self.server.atomic():
            for layer in self.layers:
                layer.remove()
            for gz in [*self.start_gizmos, *self.box_gizmos]:
                gz.remove()
            self.box_gizmos = []
            self._build(snap)
            self.update(snap, force=True)

    # run 0's nodes, by their old names (tests and the benchmark read them)
    blocks = property(lambda self: self.layers[0].blocks)
    overlay = property(lambda self: self.layers[0].overlay)
    edges = property(lambda self: self.layers[0].edges)
    merges = property(lambda self: self.layers[0].merges)
    pairs = property(lambda self: self.layers[0].pairs)
    trajs = property(lambda self: self.layers[0].trajs)

    def run_offset(self, i: int) -> float:
        """Metres along x between run 0's arena and run i's."""
        return i * (self._n + RUN_GAP_CELLS) * self._cell

    def _cell_under(self, origin: np.ndarray, direction: np.ndarray) -> tuple[int, int] | None:
        """The cell a click ray hits in any run's copy (edits apply to every run)."""
        for i in range(len(self.layers)):
            cell = ray_to_cell(origin - np.array([self.run_offset(i), 0.0, 0.0]), direction, self._arena, self._cell)
            if cell is not None:
                return cell
        return None

    # ----- gizmos -----
    def _make_drag_cb(self, name: str) -> Callable[[viser.TransformControlsEvent], None]:
        def cb(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                p = event.target.position
                self.edits.drag_start(event.client, name, float(p[0]), float(p[1]))
        return cb

    def _build_box_gizmos(self, snap: Snapshot) -> None:
        for gz in self.box_gizmos:
            gz.remove()
        self.box_gizmos = []
        if snap.world == WORLD_GRID:
            return
        for i, (x, y, _w, _h, yaw) in enumerate(snap.boxes):
            gz = self.scene.add_transform_controls(
                f"/box_handles/box_{i}", scale=1.5, active_axes=(True, True, False), disable_sliders=True,
                position=(x, y, BLOCK_HEIGHT + 0.05), wxyz=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)),
                visible=self.options.edit_boxes)
            gz.on_update(self._make_box_cb(i))
            self.box_gizmos.append(gz)

    def _make_box_cb(self, index: int) -> Callable[[viser.TransformControlsEvent], None]:
        def cb(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end" and self.edits.drag_box is not None:
                w, x, y, z = (float(v) for v in event.target.wxyz)
                yaw = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))  # drop roll/pitch
                p = event.target.position
                self.edits.drag_box(event.client, index, float(p[0]), float(p[1]), yaw)
        return cb

    # ----- arena drags (grid world, run 0's copy): move a block, or paint / erase a path -----
    def _pointer_cell(self, event: Any, z: float) -> tuple[int, int] | None:
        """The cell under the pointer at height z: the ray from the tab's camera through the
        pointer's point on viser's (camera-aligned) drag plane, met with the plane at z."""
        cam = np.asarray(event.client.camera.position, float)
        xy = ray_at_height(cam, np.asarray(event.end_position, float) - cam, z)
        if xy is None:
            return None
        return int(np.floor(xy[1] / self._cell)), int(np.floor(xy[0] / self._cell))

    def _bind_block_drag(self, layer: RunLayer) -> None:
        @layer.blocks.on_drag
        async def _(event: Any) -> None:  # async: phases arrive in order
            mode = self.options.arena_drag
            if mode == "off" or event.instance_index is None or event.instance_index >= len(layer.occ):
                return
            if mode != ARENA_DRAGS[0]:
                await self._paint_phase(event, BLOCK_HEIGHT)
                return
            g = self._gesture
            if event.phase == "start":
                y, x = (int(v) for v in layer.occ[event.instance_index])
                from explore_viz.app.layout import obstacle_block

                g.clear()
                g.update(kind="block", cell=(y, x), cells=obstacle_block(self._arena, y, x), to=(y, x))
            elif g.get("kind") == "block":
                cell = self._pointer_cell(event, BLOCK_HEIGHT)
                if cell is not None:
                    g["to"] = cell
                (y, x), (ty, tx) = g["cell"], g["to"]
                if event.phase == "update":
                    layer.preview_shift(g["cells"], (tx - x) * self._cell, (ty - y) * self._cell)
                else:
                    g.clear()
                    if self.edits.move_block is not None:  # off the event loop: the edit takes a while
                        threading.Thread(target=self.edits.move_block,
                                         args=(event.client, y, x, ty - y, tx - x), daemon=True).start()

    async def _paint_phase(self, event: Any, z: float) -> None:
        g = self._gesture
        cell = self._pointer_cell(event, z)
        if event.phase == "start":
            g.clear()
            g.update(kind="paint", cells=[], last=None)
        if g.get("kind") != "paint":
            return
        if cell is not None:
            g["cells"] += cells_between(g["last"] or cell, cell)
            g["last"] = cell
        if event.phase == "end":
            cells, value = list(dict.fromkeys(g["cells"])), int(self.options.arena_drag == "paint obstacles")
            g.clear()
            if cells and self.edits.paint is not None:
                threading.Thread(target=self.edits.paint, args=(event.client, cells, value), daemon=True).start()

    def _bind_ground_paint(self) -> None:
        """A left drag on run 0's ground paints while a paint mode is on; otherwise the ground
        has no drag callback, so a drag there orbits the camera as usual."""
        want = self.options.arena_drag in ARENA_DRAGS[1:3]
        if want == self._paint_bound:
            return
        overlay = self.layers[0].overlay
        if want:
            @overlay.on_drag
            async def _(event: Any) -> None:
                await self._paint_phase(event, 0.0)
        else:
            overlay.remove_drag_callback("all")
        self._paint_bound = want

    # ----- runs -----
    def _sync_layers(self, snap: Snapshot) -> None:
        """One layer per run: add the new ones, remove the closed ones."""
        runs = snap.runs
        while len(self.layers) > len(runs):
            self.layers.pop().remove()
        for i in range(len(self.layers), len(runs)):
            self.layers.append(RunLayer(self.server, runs[i], prefix=f"/runs/run_{i}", offset_x=self.run_offset(i)))
        self.layers[0].label.visible = len(runs) > 1

    def scene_width(self, runs: int) -> float:
        """Metres along x that `runs` copies of the arena take."""
        return self.run_offset(runs - 1) + self._n * self._cell

    # ----- per-update -----
    def set_options(self, options: ViewOptions) -> None:
        """Takes effect at the next `update` (force it to redraw at once)."""
        self.options = options

    def update(self, snap: Snapshot, force: bool = False) -> None:
        self._arena, self._cell, self._n = snap.arena, snap.config.cell_size, snap.n
        l = snap.config.cell_size
        with self.server.atomic():
            if force or snap.arena_version != self._arena_version:
                self._sync_layers(snap)
                for i, layer in enumerate(self.layers):
                    layer.build_blocks(snap.runs[i])
                if snap.world == WORLD_GRID:
                    self._bind_block_drag(self.layers[0])
                self._build_box_gizmos(snap)
                for i, (y, x) in enumerate(snap.starts):
                    self.start_gizmos[i].position = ((x + 0.5) * l, (y + 0.5) * l, 0.02)
                self._arena_version = snap.arena_version
                self._overlay_key = None
            self._bind_ground_paint()
            for gz in self.start_gizmos:
                gz.visible = self.options.drag_starts
            for gz in self.box_gizmos:
                gz.visible = self.options.edit_boxes
            o = self.options
            key = (snap.step_version, snap.arena_version, o.overlay, o.overlay_agent)
            if key == self._overlay_key and not force:
                return
            self._overlay_key = key
            agents_too = force or snap.step_version != self._step_version
            self._step_version = snap.step_version
            for layer, run in zip(self.layers, snap.runs):
                layer.draw(run, o.overlay, o.overlay_agent, o.show_squares, agents_too)
