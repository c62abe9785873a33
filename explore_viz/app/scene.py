"""The 3-D scene: arena blocks, ground map overlay, agents, trajectories, squares, network.

All nodes live on `server.scene`, so every browser tab sees the same scene. World frame:
x right, y up (REP-103), z up; cell (y, x) has its centre at ((x+0.5)·l, (y+0.5)·l, 0).
Cheap per-step updates only: agent frame positions, instance colours of the block batch, one
ground PNG, trajectory points and fixed-size edge arrays (points and colours never change
shape within a node, so the client never sees a half-updated node).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from explore_viz.app.geometry import (BLOCK_HEIGHT, box_mesh, grid_heading, path_segments, ray_to_cell,
                                      scan_points, square_segments)
from explore_viz.app.images import palette_png
from explore_viz.app.snapshot import WORLD_GRID, Snapshot
from explore_viz.app.viser_png import set_png
from explore_viz.palette import AGENT_COLORS, MAP_COLORS, MERGE_COLOR, TX_COLORS, agent_color

OVERLAY_SCALE = 8  # px per cell on the ground image
KNOWN_BLOCK = (28, 31, 40)  # dark: lit top faces still read as dark
UNKNOWN_BLOCK = (214, 219, 230)
# Headless Chromium, software WebGL, 1280x800, 573 blocks: a whole frame took 75-77 ms with
# world-unit lines (they draw a second antialiasing pass) and PBR blocks with see-through unknown
# ones; 62 ms with screen-unit lines and opaque toon-shaded blocks (an empty viser scene: 17 ms).
BLOCK_MATERIAL = "toon3"
LINE_PX = {"trajectory": 2.5, "detection": 3.0, "comm": 1.5, "link": 3.0, "merge": 7.0}
SCAN_BEAMS = 360  # LDS-01: one beam per degree
OVERLAYS = ("team knowledge", "agent-specific", "collaborative", "transmission", "none")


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


def overlay_index(snap: Snapshot, kind: str, agent: int) -> tuple[np.ndarray, np.ndarray]:
    """(class image [n, n] unflipped: row 0 = y 0 lies at -Y in the image node, palette)."""
    if kind == "team knowledge":
        known = (snap.maps[:, 1] != 2).any(axis=0)
        return np.where(known, snap.arena, 2).astype(np.uint8), MAP_COLORS
    if kind == "transmission":
        return snap.maps[agent, 2], TX_COLORS
    layer = 0 if kind == "agent-specific" else 1
    return snap.maps[agent, layer], MAP_COLORS


class SceneView:
    """Owns every scene node; `update(snap)` redraws what changed since the last call."""

    def __init__(self, server: viser.ViserServer, snap: Snapshot,
                 on_cell_click: Callable[[Any, int, int], None],
                 on_start_drag: Callable[[Any, str, float, float], None],
                 on_box_drag: Callable[[Any, int, float, float, float], None] | None = None) -> None:
        self.server = server
        self.scene = server.scene
        self.options = ViewOptions()
        self._arena_version = -1
        self._step_version = -1
        self._overlay_key: Any = None
        self._on_cell_click = on_cell_click
        self._on_start_drag = on_start_drag
        self._on_box_drag = on_box_drag
        self.box_gizmos: list[Any] = []
        self._build_static(snap)
        self.update(snap, force=True)

    # ----- construction -----
    def _build_static(self, snap: Snapshot) -> None:
        n, l = snap.n, snap.cell_size
        side = n * l
        sc = self.scene
        sc.set_up_direction("+z")
        # Top-down view: shadows and the HDR environment cost a lot under software WebGL.
        sc.configure_default_lights(True, cast_shadow=False)
        sc.configure_environment_map(None)
        # Looking down from the south, aimed right of centre so the panel does not hide the arena.
        self.server.initial_camera.position = (0.62 * side, -0.16 * side, 0.86 * side)
        self.server.initial_camera.look_at = (0.62 * side, 0.44 * side, 0.0)
        self.overlay = sc.add_image("/arena/overlay", np.zeros((2, 2, 3), np.uint8), side, side,
                                    format="png", position=(side / 2, side / 2, 0.001),
                                    cast_shadow=False, receive_shadow=False)
        self.blocks: Any = None
        self.agent_frames: list[Any] = []
        self.robot_frames: list[Any] = []
        self.scan_clouds: list[Any] = []
        self.squares: list[tuple[Any, Any]] = []
        self.trajs: list[Any] = []
        self.start_gizmos: list[Any] = []
        dpad, cpad = snap.detection_pad, snap.comm_pad
        for i, name in enumerate(snap.agents):
            col = agent_color(i)
            # Cell frame (squares, label: axis-aligned, at the agent's cell) and robot frame
            # (TurtleBot3-like body: turns with the heading; at the pose in the TurtleBot3 world).
            fr = sc.add_frame(f"/agents/{name}", show_axes=False)
            rb = sc.add_frame(f"/robots/{name}", show_axes=False)
            sc.add_cylinder(f"/robots/{name}/body", radius=0.2, height=0.22, color=col,
                            position=(0.0, 0.0, 0.11), cast_shadow=False, receive_shadow=False)
            sc.add_cylinder(f"/robots/{name}/lidar", radius=0.09, height=0.07, color=(30, 30, 34),
                            position=(0.0, 0.0, 0.255), cast_shadow=False, receive_shadow=False)
            sc.add_box(f"/robots/{name}/heading", dimensions=(0.12, 0.05, 0.03), color=(250, 250, 250),
                       position=(0.14, 0.0, 0.235), cast_shadow=False, receive_shadow=False)
            sc.add_label(f"/agents/{name}/label", name, position=(0.0, 0.0, 0.45))
            self.robot_frames.append(rb)
            det = sc.add_line_segments(f"/agents/{name}/detection", square_segments((dpad + 0.5) * l, 0.03),
                                       col, thickness=LINE_PX["detection"], thickness_units="screen")
            com = sc.add_line_segments(f"/agents/{name}/comm", square_segments((cpad + 0.5) * l, 0.02),
                                       col, thickness=LINE_PX["comm"], thickness_units="screen")
            self.agent_frames.append(fr)
            self.squares.append((det, com))
            self.trajs.append(sc.add_line_segments(f"/trajectories/{name}", np.zeros((1, 2, 3), np.float32),
                                                   col, thickness=LINE_PX["trajectory"], thickness_units="screen"))
            self.scan_clouds.append(sc.add_point_cloud(f"/scans/{name}", np.zeros((SCAN_BEAMS, 3), np.float32),
                                                       col, point_size=0.06, point_shape="circle", visible=False))
            gz = sc.add_transform_controls(f"/starts/{name}", scale=1.2, active_axes=(True, True, False),
                                           disable_rotations=True, disable_sliders=False, visible=False)
            sc.add_icosphere(f"/starts/{name}/marker", radius=0.12, color=col, position=(0, 0, 0.05),
                             cast_shadow=False, receive_shadow=False)
            gz.on_update(self._make_drag_cb(name))
            self.start_gizmos.append(gz)
        n_ag = len(snap.agents)
        self.pairs = [(i, j) for i in range(n_ag) for j in range(i + 1, n_ag)]
        empty = np.zeros((max(1, len(self.pairs)), 2, 3), np.float32)
        self.edges = sc.add_line_segments("/network/links", empty, np.zeros_like(empty, np.uint8),
                                          thickness=LINE_PX["link"], thickness_units="screen")
        self.merges = sc.add_line_segments("/network/merges", empty, np.zeros_like(empty, np.uint8),
                                           thickness=LINE_PX["merge"], thickness_units="screen")

        @sc.on_click()
        def _(event: viser.SceneClickEvent) -> None:
            cell = ray_to_cell(np.array(event.ray_origin), np.array(event.ray_direction),
                               self._arena, self._cell)
            if cell is not None:
                self._on_cell_click(event.client, cell[0], cell[1])

    def _make_drag_cb(self, name: str) -> Callable[[viser.TransformControlsEvent], None]:
        def cb(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                p = event.target.position
                self._on_start_drag(event.client, name, float(p[0]), float(p[1]))
        return cb

    def _build_boxes(self, snap: Snapshot) -> None:
        """TurtleBot3 world: its real (rotated) boxes, one batched mesh, plus move/rotate gizmos."""
        self._occ = np.zeros((0, 2), int)
        v, f = box_mesh(1.0, 1.0, 1.0)
        k = max(1, len(snap.boxes))
        pos = np.full((k, 3), -100.0, np.float32)
        wxyz = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (k, 1))
        scales = np.ones((k, 3), np.float32)
        for i, (x, y, w, h, yaw) in enumerate(snap.boxes):
            pos[i] = (x, y, 0.0)
            wxyz[i] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
            scales[i] = (w, h, BLOCK_HEIGHT)
        self.blocks = self.scene.add_batched_meshes_simple(
            "/arena/blocks", v, f, wxyz, pos, batched_scales=scales,
            batched_colors=np.tile(np.array(KNOWN_BLOCK, np.uint8), (k, 1)), lod="off", flat_shading=True,
            material=BLOCK_MATERIAL, cast_shadow=False, receive_shadow=False)
        for gz in self.box_gizmos:
            gz.remove()
        self.box_gizmos = []
        for i, (x, y, _w, _h, yaw) in enumerate(snap.boxes):
            gz = self.scene.add_transform_controls(
                f"/box_handles/box_{i}", scale=1.5, active_axes=(True, True, False), disable_sliders=True,
                position=(x, y, BLOCK_HEIGHT + 0.05), wxyz=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)),
                visible=self.options.edit_boxes)
            gz.on_update(self._make_box_cb(i))
            self.box_gizmos.append(gz)

    def _make_box_cb(self, index: int) -> Callable[[viser.TransformControlsEvent], None]:
        def cb(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end" and self._on_box_drag is not None:
                w, x, y, z = (float(v) for v in event.target.wxyz)
                yaw = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))  # drop roll/pitch
                p = event.target.position
                self._on_box_drag(event.client, index, float(p[0]), float(p[1]), yaw)
        return cb

    def _build_blocks(self, snap: Snapshot) -> None:
        if snap.world != WORLD_GRID:
            self._build_boxes(snap)
            return
        for gz in self.box_gizmos:
            gz.remove()
        self.box_gizmos = []
        l = snap.cell_size
        occ = np.argwhere(snap.arena > 0)
        self._occ = occ
        v, f = box_mesh(l, l, BLOCK_HEIGHT)
        pos = np.zeros((max(1, len(occ)), 3), np.float32)
        pos[: len(occ), 0] = (occ[:, 1] + 0.5) * l
        pos[: len(occ), 1] = (occ[:, 0] + 0.5) * l
        if len(occ) == 0:
            pos[0] = (-100.0, -100.0, -100.0)  # no obstacles: one instance parked far away
        wxyz = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (len(pos), 1))
        self.blocks = self.scene.add_batched_meshes_simple(
            "/arena/blocks", v, f, wxyz, pos, batched_colors=np.tile(np.array(KNOWN_BLOCK, np.uint8), (len(pos), 1)),
            lod="off", flat_shading=True, material=BLOCK_MATERIAL, cast_shadow=False, receive_shadow=False)

    # ----- per-update -----
    def set_options(self, options: ViewOptions) -> None:
        """Takes effect at the next `update` (force it to redraw at once)."""
        self.options = options

    def update(self, snap: Snapshot, force: bool = False) -> None:
        self._arena, self._cell = snap.arena, snap.cell_size
        l = snap.cell_size
        with self.server.atomic():
            if force or snap.arena_version != self._arena_version:
                self._build_blocks(snap)
                for i, (y, x) in enumerate(snap.starts):
                    self.start_gizmos[i].position = ((x + 0.5) * l, (y + 0.5) * l, 0.02)
                self._arena_version = snap.arena_version
                self._overlay_key = None
            for gz in self.start_gizmos:
                gz.visible = self.options.drag_starts
            for gz in self.box_gizmos:
                gz.visible = self.options.edit_boxes
            key = (snap.step_version, snap.arena_version, self.options.overlay, self.options.overlay_agent)
            if key == self._overlay_key and not force:
                return
            self._overlay_key = key
            self._draw_overlay_and_blocks(snap)
            if force or snap.step_version != self._step_version:
                self._step_version = snap.step_version
                self._draw_agents(snap)

    def _draw_overlay_and_blocks(self, snap: Snapshot) -> None:
        kind, k = self.options.overlay, min(self.options.overlay_agent, len(snap.agents) - 1)
        self.overlay.visible = kind != "none"
        if kind != "none":
            idx, pal = overlay_index(snap, kind, k)
            set_png(self.overlay, palette_png(idx, pal, OVERLAY_SCALE))
        if len(self._occ):
            if kind in ("agent-specific", "collaborative"):
                known = snap.maps[k, 0 if kind == "agent-specific" else 1] != 2
            else:
                known = (snap.maps[:, 1] != 2).any(axis=0)
            kb = known[self._occ[:, 0], self._occ[:, 1]]
            cols = np.where(kb[:, None], np.array(KNOWN_BLOCK, np.uint8), np.array(UNKNOWN_BLOCK, np.uint8))
            self.blocks.batched_colors = cols.astype(np.uint8)

    def _draw_agents(self, snap: Snapshot) -> None:
        l = snap.cell_size
        for i, name in enumerate(snap.agents):
            y, x = snap.positions[i]
            cell = ((x + 0.5) * l, (y + 0.5) * l, 0.0)
            self.agent_frames[i].position = cell
            if snap.robot_poses is not None and name in snap.robot_poses:
                px, py, yaw = snap.robot_poses[name]
                self.robot_frames[i].position = (px, py, 0.0)
            else:
                self.robot_frames[i].position = cell
                yaw = grid_heading(snap.trajectories[i])
            self.robot_frames[i].wxyz = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
            if snap.scans is not None and snap.robot_poses is not None:
                self.scan_clouds[i].points = scan_points(snap.robot_poses[name], snap.scans[i])
                self.scan_clouds[i].visible = True
            else:
                self.scan_clouds[i].visible = False
            for h in self.squares[i]:
                h.visible = self.options.show_squares
            if snap.pose_trails is not None:
                xy = snap.pose_trails[i][:, :2].astype(np.float32)
                pts = np.zeros((max(1, len(xy) - 1), 2, 3), np.float32)
                if len(xy) >= 2:
                    pts[:, 0, :2], pts[:, 1, :2] = xy[:-1], xy[1:]
                elif len(xy) == 1:
                    pts[0, 0, :2] = pts[0, 1, :2] = xy[0]
            else:
                seg = path_segments(snap.trajectories[i])
                pts = np.zeros((max(1, len(seg)), 2, 3), np.float32)
                pts[: len(seg), :, :2] = (seg[:, :, ::-1].astype(np.float32) + 0.5) * l
            pts[:, :, 2] = 0.04
            self.trajs[i].points = pts
        self._draw_edges(snap)

    def _draw_edges(self, snap: Snapshot) -> None:
        l = snap.cell_size
        centres = np.zeros((len(snap.agents), 3), np.float32)
        centres[:, 0] = (snap.positions[:, 1] + 0.5) * l
        centres[:, 1] = (snap.positions[:, 0] + 0.5) * l
        if snap.robot_poses is not None:
            for i, name in enumerate(snap.agents):
                if name in snap.robot_poses:
                    centres[i, :2] = snap.robot_poses[name][:2]
        merged = set(snap.merge_pairs)
        lp = np.zeros((max(1, len(self.pairs)), 2, 3), np.float32)
        lc = np.zeros_like(lp, dtype=np.uint8)
        mp = np.zeros_like(lp)
        mc = np.zeros_like(lc)
        mc[:] = MERGE_COLOR
        for s, (i, j) in enumerate(self.pairs):
            if snap.links[i, j]:
                lp[s, 0], lp[s, 1] = centres[i], centres[j]
                lp[s, :, 2] = 0.32
                lc[s] = AGENT_COLORS[int(snap.networks[i]) % len(AGENT_COLORS)]
            if (i, j) in merged:
                mp[s, 0], mp[s, 1] = centres[i], centres[j]
                mp[s, :, 2] = 0.36
        self.edges.points, self.edges.colors = lp, lc
        self.merges.points, self.merges.colors = mp, mc
