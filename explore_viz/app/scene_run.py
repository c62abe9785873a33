"""One run's copy of the arena in the 3-D scene: blocks, ground overlay, agents, trajectories,
squares and network links, under its own node prefix and offset along x (compare / fork put the
runs side by side, each labelled). Run 0 has the empty prefix: its node names are the plain ones."""

from __future__ import annotations

from typing import Any

import numpy as np
import viser

from explore_viz.app.geometry import BLOCK_HEIGHT, box_mesh, grid_heading, path_segments, scan_points, square_segments
from explore_viz.app.images import palette_png
from explore_viz.app.snapshot import WORLD_GRID, Snapshot
from explore_viz.app.viser_png import set_png
from explore_viz.palette import AGENT_COLORS, FAILED_LINK_COLOR, MAP_COLORS, MERGE_COLOR, TX_COLORS, agent_color

OVERLAY_SCALE = 8  # px per cell on the ground image
COPY_OVERLAY_SCALE = 4  # ... of runs 1..3: a quarter of the pixels to encode (~0.2 instead of ~0.8 ms)
KNOWN_BLOCK = (28, 31, 40)  # dark: lit top faces still read as dark
UNKNOWN_BLOCK = (214, 219, 230)
# Headless Chromium, software WebGL, 1280x800, 573 blocks: a whole frame took 75-77 ms with
# world-unit lines (they draw a second antialiasing pass) and PBR blocks with see-through unknown
# ones; 62 ms with screen-unit lines and opaque toon-shaded blocks (an empty viser scene: 17 ms).
BLOCK_MATERIAL = "toon3"
LINE_PX = {"trajectory": 2.5, "detection": 3.0, "comm": 1.5, "link": 3.0, "merge": 7.0}
SCAN_BEAMS = 360  # LDS-01: one beam per degree
DASHES = 8  # a failed link is drawn as this many short segments (dashed)
FLIGHT_MARKER_STEP = 0.12  # m between the stacked markers of the messages in flight to one agent


def dashed_segments(a: np.ndarray, b: np.ndarray, dashes: int = DASHES) -> np.ndarray:
    """float32 [dashes, 2, 3]: every other piece of the line a -> b cut into 2 * dashes - 1."""
    t = np.arange(2 * dashes - 1, dtype=np.float32) / (2 * dashes - 1)
    step = 1.0 / (2 * dashes - 1)
    starts = t[::2, None] * (b - a) + a
    return np.stack([starts, starts + step * (b - a)], axis=1).astype(np.float32)


def failed_link_segments(snap: Snapshot, centres: np.ndarray) -> np.ndarray:
    """float32 [K, 2, 3]: the dashes of every link that failed this step (K = 0 when none)."""
    if snap.failed_links is None or snap.config.comm_loss <= 0:
        return np.zeros((0, 2, 3), np.float32)
    n = len(snap.agents)
    pieces = [dashed_segments(centres[i], centres[j]) for i in range(n) for j in range(i + 1, n)
              if snap.failed_links[i, j]]
    return np.concatenate(pieces) if pieces else np.zeros((0, 2, 3), np.float32)


def flight_markers(snap: Snapshot, centres: np.ndarray) -> np.ndarray:
    """float32 [M, 3]: one marker per message in flight, stacked above its receiver (the env
    keeps a message per receiver and send step, without a single sender to draw it from)."""
    if snap.in_flight is None:
        return np.zeros((0, 3), np.float32)
    pts = [centres[k] + (0.0, 0.0, 0.6 + FLIGHT_MARKER_STEP * m)
           for k, count in enumerate(snap.in_flight) for m in range(int(count))]
    return np.asarray(pts, np.float32).reshape(-1, 3)


def overlay_index(snap: Snapshot, kind: str, agent: int) -> tuple[np.ndarray, np.ndarray]:
    """(class image [n, n] unflipped: row 0 = y 0 lies at -Y in the image node, palette)."""
    if kind == "team knowledge":
        known = (snap.maps[:, 1] != 2).any(axis=0)
        return np.where(known, snap.arena, 2).astype(np.uint8), MAP_COLORS
    if kind == "transmission":
        return snap.maps[agent, 2], TX_COLORS
    layer = 0 if kind == "agent-specific" else 1
    return snap.maps[agent, layer], MAP_COLORS


class RunLayer:
    """The nodes of one run, under `prefix` (a frame at (offset_x, 0, 0) unless empty)."""

    def __init__(self, server: viser.ViserServer, snap: Snapshot, prefix: str = "", offset_x: float = 0.0) -> None:
        self.scene = sc = server.scene
        self.prefix = p = prefix
        self.offset_x = float(offset_x)
        self.overlay_scale = COPY_OVERLAY_SCALE if p else OVERLAY_SCALE
        n, l = snap.n, snap.config.cell_size
        side = n * l
        self.root = sc.add_frame(p, show_axes=False, position=(offset_x, 0.0, 0.0)) if p else None
        # The run's name above its arena's far edge (shown when runs are side by side).
        self.label = sc.add_label(f"{p}/run_label", snap.run_name, position=(side / 2, side + 0.8, 0.6),
                                  visible=bool(p))
        self.overlay = sc.add_image(f"{p}/arena/overlay", np.zeros((2, 2, 3), np.uint8), side, side,
                                    format="png", position=(side / 2, side / 2, 0.001),
                                    cast_shadow=False, receive_shadow=False)
        self.blocks: Any = None
        self.occ = np.zeros((0, 2), int)
        self.occ_positions = np.zeros((0, 3), np.float32)
        self._poses: dict[int, Any] = {}  # agent -> the pose drawn
        self._traj_len: dict[int, int] = {}  # agent -> length of the path drawn
        self.agent_frames: list[Any] = []
        self.robot_frames: list[Any] = []
        self.scan_clouds: list[Any] = []
        self.squares: list[tuple[Any, Any]] = []
        self.trajs: list[Any] = []
        dpad, cpad = snap.config.detection_pad, snap.config.comm_pad
        for i, name in enumerate(snap.agents):
            col = agent_color(i)
            # Cell frame (squares, label: axis-aligned, at the agent's cell) and robot frame
            # (TurtleBot3-like body: turns with the heading; at the pose in the TurtleBot3 world).
            fr = sc.add_frame(f"{p}/agents/{name}", show_axes=False)
            rb = sc.add_frame(f"{p}/robots/{name}", show_axes=False)
            sc.add_cylinder(f"{p}/robots/{name}/body", radius=0.2, height=0.22, color=col,
                            position=(0.0, 0.0, 0.11), cast_shadow=False, receive_shadow=False)
            sc.add_cylinder(f"{p}/robots/{name}/lidar", radius=0.09, height=0.07, color=(30, 30, 34),
                            position=(0.0, 0.0, 0.255), cast_shadow=False, receive_shadow=False)
            sc.add_box(f"{p}/robots/{name}/heading", dimensions=(0.12, 0.05, 0.03), color=(250, 250, 250),
                       position=(0.14, 0.0, 0.235), cast_shadow=False, receive_shadow=False)
            sc.add_label(f"{p}/agents/{name}/label", name, position=(0.0, 0.0, 0.45))
            self.robot_frames.append(rb)
            det = sc.add_line_segments(f"{p}/agents/{name}/detection", square_segments((dpad + 0.5) * l, 0.03),
                                       col, thickness=LINE_PX["detection"], thickness_units="screen")
            com = sc.add_line_segments(f"{p}/agents/{name}/comm", square_segments((cpad + 0.5) * l, 0.02),
                                       col, thickness=LINE_PX["comm"], thickness_units="screen")
            self.agent_frames.append(fr)
            self.squares.append((det, com))
            self.trajs.append(sc.add_line_segments(f"{p}/trajectories/{name}", np.zeros((1, 2, 3), np.float32),
                                                   col, thickness=LINE_PX["trajectory"], thickness_units="screen"))
            self.scan_clouds.append(sc.add_point_cloud(f"{p}/scans/{name}", np.zeros((SCAN_BEAMS, 3), np.float32),
                                                       col, point_size=0.06, point_shape="circle", visible=False))
        n_ag = len(snap.agents)
        self.pairs = [(i, j) for i in range(n_ag) for j in range(i + 1, n_ag)]
        empty = np.zeros((max(1, len(self.pairs)), 2, 3), np.float32)
        self.edges = sc.add_line_segments(f"{p}/network/links", empty, np.zeros_like(empty, np.uint8),
                                          thickness=LINE_PX["link"], thickness_units="screen")
        self.merges = sc.add_line_segments(f"{p}/network/merges", empty, np.zeros_like(empty, np.uint8),
                                           thickness=LINE_PX["merge"], thickness_units="screen")
        self.failed: Any = None  # dashed failed links, made on first need (knobs at 0: no node)
        self.flight: Any = None  # markers of the messages in flight, likewise
        self.estimates: Any = None  # robots that localize: a ghost heading at the estimate, a line to it

    def remove(self) -> None:
        """Drop every node of this run (a run that is closed, or a team / arena of another size)."""
        if self.root is not None:
            self.root.remove()  # children go with it
            return
        nodes = [self.label, self.overlay, self.blocks, self.edges, self.merges, self.failed, self.flight, self.estimates,
                 *self.agent_frames, *self.robot_frames, *self.scan_clouds, *self.trajs]
        for node in nodes:  # run 0 has no root frame: its nodes keep their plain names
            if node is not None:
                node.remove()

    # ----- blocks -----
    def build_blocks(self, snap: Snapshot) -> None:
        """The arena's obstacles as one batched mesh: grid cells, or the TurtleBot3 world's boxes."""
        self._poses.clear()  # a new layout (restart): draw everything again
        self._traj_len.clear()
        v_scale = None  # a node of the same name replaces the old one in the client
        if snap.world != WORLD_GRID:
            self.occ = np.zeros((0, 2), int)
            v, f = box_mesh(1.0, 1.0, 1.0)
            k = max(1, len(snap.boxes))
            pos = np.full((k, 3), -100.0, np.float32)
            wxyz = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (k, 1))
            v_scale = np.ones((k, 3), np.float32)
            for i, (x, y, w, h, yaw) in enumerate(snap.boxes):
                pos[i] = (x, y, 0.0)
                wxyz[i] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
                v_scale[i] = (w, h, BLOCK_HEIGHT)
        else:
            l = snap.config.cell_size
            occ = np.argwhere(snap.arena > 0)
            self.occ = occ
            v, f = box_mesh(l, l, BLOCK_HEIGHT)
            pos = np.zeros((max(1, len(occ)), 3), np.float32)
            pos[: len(occ), 0] = (occ[:, 1] + 0.5) * l
            pos[: len(occ), 1] = (occ[:, 0] + 0.5) * l
            if len(occ) == 0:
                pos[0] = (-100.0, -100.0, -100.0)  # no obstacles: one instance parked far away
            wxyz = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (len(pos), 1))
        self.occ_positions = pos
        self.blocks = self.scene.add_batched_meshes_simple(
            f"{self.prefix}/arena/blocks", v, f, wxyz, pos, batched_scales=v_scale,
            batched_colors=np.tile(np.array(KNOWN_BLOCK, np.uint8), (len(pos), 1)), lod="off", flat_shading=True,
            material=BLOCK_MATERIAL, cast_shadow=False, receive_shadow=False)

    def preview_shift(self, cells: np.ndarray, dx: float, dy: float) -> None:
        """Draw the blocks of `cells` shifted by (dx, dy) metres (an obstacle block being dragged)."""
        pos = self.occ_positions.copy()
        moving = (self.occ[:, None, :] == cells[None, :, :]).all(axis=2).any(axis=1)
        pos[: len(self.occ)][moving] += np.array([dx, dy, 0.0], np.float32)
        self.blocks.batched_positions = pos

    # ----- per step -----
    def draw(self, snap: Snapshot, kind: str, agent: int, show_squares: bool, agents_too: bool) -> None:
        text = snap.run_name if snap.done_step is None else f"{snap.run_name} (done at step {snap.done_step})"
        if self.label.text != text:
            self.label.text = text
        k = min(agent, len(snap.agents) - 1)
        self.overlay.visible = kind != "none"
        if kind != "none":
            idx, pal = overlay_index(snap, kind, k)
            set_png(self.overlay, palette_png(idx, pal, self.overlay_scale))
        if len(self.occ):
            if kind in ("agent-specific", "collaborative"):
                known = snap.maps[k, 0 if kind == "agent-specific" else 1] != 2
            else:
                known = (snap.maps[:, 1] != 2).any(axis=0)
            kb = known[self.occ[:, 0], self.occ[:, 1]]
            cols = np.where(kb[:, None], np.array(KNOWN_BLOCK, np.uint8), np.array(UNKNOWN_BLOCK, np.uint8))
            self.blocks.batched_colors = cols.astype(np.uint8)
        if agents_too:
            self._draw_agents(snap, show_squares)

    def _draw_agents(self, snap: Snapshot, show_squares: bool) -> None:
        l = snap.config.cell_size
        for i, name in enumerate(snap.agents):
            y, x = snap.positions[i]
            cell = ((x + 0.5) * l, (y + 0.5) * l, 0.0)
            if snap.robot_poses is not None and name in snap.robot_poses:
                px, py, yaw = snap.robot_poses[name]
                pose = (cell, (px, py, 0.0), yaw)
            else:
                pose = (cell, cell, grid_heading(snap.trajectories[i]))
            # viser compares every pose it is given (allclose): skip the agents that did not move
            if self._poses.get(i) != pose:
                self._poses[i] = pose
                self.agent_frames[i].position = cell
                self.robot_frames[i].position = pose[1]
                self.robot_frames[i].wxyz = (np.cos(pose[2] / 2), 0.0, 0.0, np.sin(pose[2] / 2))
            if snap.scans is not None and snap.robot_poses is not None:
                self.scan_clouds[i].points = scan_points(snap.robot_poses[name], snap.scans[i])
                self.scan_clouds[i].visible = True
            else:
                self.scan_clouds[i].visible = False
            for h in self.squares[i]:
                h.visible = show_squares
            traj = snap.trajectories[i]
            drawn = self._traj_len.get(i)
            if (snap.pose_trails is None and drawn is not None and drawn <= len(traj)
                    and (traj[drawn - 1:] == traj[-1]).all()):
                continue  # only stays since the last drawing (not drawn): the path stands; a restart clears this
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
            self._traj_len[i] = len(snap.trajectories[i])
        self._draw_edges(snap)

    def _draw_edges(self, snap: Snapshot) -> None:
        l = snap.config.cell_size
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
        self._draw_comm(snap, centres)
        self._draw_estimates(snap)

    def _draw_estimates(self, snap: Snapshot) -> None:
        """Where each robot believes it is (scan matching, odometry): a line from its true pose to
        the estimate and a ghost heading there; nothing where robots go by the true pose."""
        if snap.estimated_poses is None or snap.robot_poses is None:
            if self.estimates is not None:
                self.estimates.visible = False
            return
        segments = estimate_segments(snap)
        if self.estimates is None:
            self.estimates = self.scene.add_line_segments(
                f"{self.prefix}/robots/estimates", segments, np.zeros_like(segments, np.uint8),
                thickness=LINE_PX["link"], thickness_units="screen")
        colors = np.repeat(np.array([agent_color(i) for i in range(len(snap.agents))], np.uint8), 2, axis=0)
        self.estimates.points = segments
        self.estimates.colors = np.repeat(colors[:, None, :], 2, axis=1)
        self.estimates.visible = True

    def _draw_comm(self, snap: Snapshot, centres: np.ndarray) -> None:
        """Failed links dashed (comm_loss > 0) and the messages in flight (comm_latency > 0)."""
        dashes = failed_link_segments(snap, centres)
        dashes[:, :, 2] = 0.32
        if len(dashes) or self.failed is not None:
            if self.failed is None:
                self.failed = self.scene.add_line_segments(
                    f"{self.prefix}/network/failed_links", np.zeros((1, 2, 3), np.float32), FAILED_LINK_COLOR,
                    thickness=LINE_PX["link"], thickness_units="screen")
            self.failed.visible = len(dashes) > 0
            if len(dashes):
                self.failed.points = dashes
        markers = flight_markers(snap, centres)
        if len(markers) or self.flight is not None:
            if self.flight is None:
                self.flight = self.scene.add_point_cloud(
                    f"{self.prefix}/network/in_flight", np.zeros((1, 3), np.float32), MERGE_COLOR,
                    point_size=0.1, point_shape="diamond")
            self.flight.visible = len(markers) > 0
            if len(markers):
                self.flight.points = markers  # one colour for all: any count of points


def estimate_segments(snap: Snapshot) -> np.ndarray:
    """float32 [2 N, 2, 3]: per robot, true position -> estimated position, then the estimate's
    heading (0.3 m long), just above the floor."""
    out = np.zeros((2 * len(snap.agents), 2, 3), np.float32)
    for i, name in enumerate(snap.agents):
        (tx, ty, _), (ex, ey, eyaw) = snap.robot_poses[name], snap.estimated_poses[name]
        out[2 * i] = [(tx, ty, 0.3), (ex, ey, 0.3)]
        out[2 * i + 1] = [(ex, ey, 0.3), (ex + 0.3 * np.cos(eyaw), ey + 0.3 * np.sin(eyaw), 0.3)]
    return out
