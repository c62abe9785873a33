"""TurtleBot3 worlds: a square arena bounded by walls with rotated boxes (metres), the paper's
four setups of starting positions (Table 4), and rasterization to the RL grid.

World JSON (``static/worlds/*.json``)::

    {"name": "paper", "size": 25.0, "cell_size": 0.5,
     "boxes": [{"x": 6.0, "y": 8.5, "w": 4.0, "h": 1.5, "yaw": 0.5236}, ...],
     "setups": {"1": [[1.25, 1.25], [1.25, 23.75], [23.75, 1.25], [23.75, 23.75]], ...},
     "realism": {"odometry_noise": [0.02, 0.02], "laser_dropout": 0.05,
                 "localization": "scan_matching"}}

``realism`` is optional and off when absent (the mapper uses the true pose, every beam returns):
``odometry_noise`` ``[translation, rotation]`` makes each robot's mapper use its noisy wheel
odometry (:mod:`explore_viz.robots.odometry`); ``laser_dropout`` is the share of beams that return
nothing; ``localization`` ``"scan_matching"`` makes each robot go by its odometry corrected by
matching every scan against its own map (:mod:`explore_viz.robots.localization`): the estimate
drives the mapper, the controller and the RL cell; ``loop_closure`` ``true`` (with
``localization``) adds a pose graph over each robot's scans (:mod:`explore_viz.robots.loop_closure`).

``x, y`` is a box's centre, ``w`` its extent along its own x axis, ``h`` along its y axis,
``yaw`` its rotation in radians, counter-clockwise (REP-103). Setup positions are ``[x, y]``
metres, one per robot (Table 4 lists them as [x, y]). The arena is ``[0, size]²``; its walls
stand just outside it.

Rasterization: a cell is occupied when a box inflated by the robot's radius covers any part of
it (the distance from the cell square to the box is below the radius). Then a robot at the
centre of a free cell, or driving the straight line between the centres of two 4-adjacent free
cells (or of two diagonal ones whose two orthogonal neighbours are free too), keeps at least its
radius away from every box. The boundary walls are not rasterized: they lie on the grid's
border, which the grid model already treats as out of bounds, and every centre-to-centre
segment inside the grid stays at least half a cell (0.25 m > 0.105 m) from them.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
from scipy import ndimage

from explore_viz.env.config import MAX_GRID_SIZE
from explore_viz.fileio import atomic_write_text, read_json
from explore_viz.paths import STATIC_DIR
from explore_viz.errors import UserError
from explore_viz.robots.map_boxes import wall_boxes

if TYPE_CHECKING:
    from explore_viz.env.arena import Arena

ROBOT_RADIUS = 0.105  # TurtleBot3 Burger footprint radius (m)
MAP_WALL_MARGIN = ROBOT_RADIUS + 0.01  # a map's wall face stands this far inside its cell (rasterizes back exactly)
WORLDS_DIR = STATIC_DIR / "worlds"


@dataclass(frozen=True)
class Box:
    """A cuboid obstacle seen from above: centre ``(x, y)``, size ``w × h`` (m), ``yaw`` (rad)."""

    x: float
    y: float
    w: float
    h: float
    yaw: float = 0.0

    def corners(self) -> np.ndarray:
        """``float[4, 2]`` corners, counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hw, hh = self.w / 2, self.h / 2
        local = np.array([(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array([self.x, self.y])

    def to_dict(self) -> dict[str, float]:
        return {"x": self.x, "y": self.y, "w": self.w, "h": self.h, "yaw": self.yaw}


@dataclass
class World:
    """An arena ``[0, size]²`` (m) with box obstacles and named setups of starting positions."""

    name: str
    boxes: list[Box]
    size: float = 25.0
    cell_size: float = 0.5
    setups: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    realism: dict[str, Any] = field(default_factory=dict)  # optional realism (module doc); {} = off

    @property
    def grid_size(self) -> int:
        return int(round(self.size / self.cell_size))

    def segments(self) -> np.ndarray:
        """``float[S, 2, 2]``: every box edge and the four inner faces of the walls (for rays).

        Box edges run counter-clockwise and the walls clockwise, so each segment's normal
        ``(e_y, -e_x)`` points to the side a ray can come from (the laser culls back faces)."""
        s = self.size
        walls = np.array([[(0, 0), (0, s)], [(0, s), (s, s)], [(s, s), (s, 0)], [(s, 0), (0, 0)]], float)
        if not self.boxes:
            return walls
        c = np.stack([b.corners() for b in self.boxes])  # [K, 4, 2]
        edges = np.stack([c, np.roll(c, -1, axis=1)], axis=2).reshape(-1, 2, 2)
        return np.concatenate([walls, edges])

    def start_cells(self, setup: int) -> list[tuple[int, int]]:
        """The setup's starting positions as grid cells ``(y, x)``."""
        if setup not in self.setups:
            raise UserError(f"world {self.name!r} has no setup {setup} (has {sorted(self.setups)})")
        return [metres_to_cell(p, self.cell_size, self.grid_size) for p in self.setups[setup]]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "size": self.size, "cell_size": self.cell_size,
            "boxes": [b.to_dict() for b in self.boxes],
            "setups": {str(k): [[float(x), float(y)] for x, y in v] for k, v in sorted(self.setups.items())},
            **({"realism": dict(self.realism)} if self.realism else {}),
        }


def metres_to_cell(p: Sequence[float], cell_size: float, n: int) -> tuple[int, int]:
    """``(x, y)`` metres -> the ``(y, x)`` cell holding it (clipped to the grid)."""
    x, y = float(p[0]), float(p[1])
    cx = min(max(int(math.floor(x / cell_size)), 0), n - 1)
    cy = min(max(int(math.floor(y / cell_size)), 0), n - 1)
    return cy, cx


def cell_centre(cell: Sequence[int], cell_size: float) -> tuple[float, float]:
    """``(y, x)`` cell -> its centre ``(x, y)`` in metres."""
    return (cell[1] + 0.5) * cell_size, (cell[0] + 0.5) * cell_size


# ---------------------------------------------------------------------------------------------
# rasterization


def _box_square_distance(box: Box, x0: np.ndarray, y0: np.ndarray, side: float) -> np.ndarray:
    """Exact distance between a box and axis-aligned squares ``[x0, x0+side] × [y0, y0+side]``
    (0 where they overlap): separating axes for overlap, else the nearest vertex-edge pair."""
    P = box.corners()  # [4, 2]
    sq = np.stack([np.stack([x0, y0], -1), np.stack([x0 + side, y0], -1),
                   np.stack([x0 + side, y0 + side], -1), np.stack([x0, y0 + side], -1)], axis=-2)  # [M,4,2]
    # Overlap test (SAT) over the square's axes and the box's two axes.
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    overlap = np.ones(x0.shape, dtype=bool)
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([c, s]), np.array([-s, c])):
        pb = P @ axis
        ps = sq @ axis
        overlap &= (ps.max(-1) >= pb.min()) & (ps.min(-1) <= pb.max())

    def vert_edge(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        # points [..., V, 2]; edges a, b [..., E, 2] -> min distance [...]
        ab = b - a
        ap = points[..., :, None, :] - a[..., None, :, :]
        t = np.clip((ap * ab[..., None, :, :]).sum(-1) / (ab * ab).sum(-1)[..., None, :], 0, 1)
        d = ap - t[..., None] * ab[..., None, :, :]
        return np.sqrt((d * d).sum(-1)).min(axis=(-1, -2))

    Pa, Pb = P, np.roll(P, -1, axis=0)
    sa, sb = sq, np.roll(sq, -1, axis=-2)
    d1 = vert_edge(sq, np.broadcast_to(Pa, sq.shape), np.broadcast_to(Pb, sq.shape))
    d2 = vert_edge(np.broadcast_to(P, sq.shape), sa, sb)
    return np.where(overlap, 0.0, np.minimum(d1, d2))


def rasterize(world: World, inflation: float = ROBOT_RADIUS) -> np.ndarray:
    """``uint8[n, n]`` (``[y, x]``, row 0 at the bottom): 1 where a box inflated by
    ``inflation`` metres covers part of the cell, else 0."""
    n, l = world.grid_size, world.cell_size
    ys, xs = np.mgrid[0:n, 0:n]
    x0, y0 = (xs * l).ravel().astype(float), (ys * l).ravel().astype(float)
    grid = np.zeros(n * n, dtype=bool)
    for b in world.boxes:
        grid |= _box_square_distance(b, x0, y0, l) < inflation
    return grid.reshape(n, n).astype(np.uint8)


def world_to_arena(world: World, setup: int | None = None, inflation: float = ROBOT_RADIUS) -> "Arena":
    """The world as a grid-environment arena (``explore_viz.env.Arena``): the rasterized grid
    and, with ``setup``, that setup's starting cells — so the same world runs in both envs."""
    from explore_viz.env.arena import Arena

    grid = validate_world(world, inflation)
    starts = world.start_cells(setup) if setup is not None else None
    return Arena(name=world.name, grid=grid, cell_size=world.cell_size, starts=starts)


# ---------------------------------------------------------------------------------------------
# validation and files


def _number(d: dict, key: str, source: str, positive: bool = False) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UserError(f"{source}: '{key}' must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise UserError(f"{source}: '{key}' must be positive, got {v!r}")
    return float(v)


def validate_world(world: World, inflation: float = ROBOT_RADIUS, source: str | None = None) -> np.ndarray:
    """Check a world and return its rasterized grid; ``UserError`` (one line) naming the problem:
    boxes leaving the arena, disconnected free space, starts off the free cells or shared."""
    src = source or f"world {world.name!r}"
    n = world.grid_size
    if n < 3 or abs(n * world.cell_size - world.size) > 1e-6:
        raise UserError(f"{src}: size {world.size} must be a multiple (>= 3) of cell_size {world.cell_size}")
    if n > MAX_GRID_SIZE:  # checked before the grid is rasterized
        raise UserError(f"{src}: size {world.size:g} / cell_size {world.cell_size:g} is {n} cells a side, "
                        f"more than the {MAX_GRID_SIZE} allowed")
    for i, b in enumerate(world.boxes):
        if b.w <= 0 or b.h <= 0:
            raise UserError(f"{src}: box {i} must have positive w and h, got {b.w} x {b.h}")
        c = b.corners()
        if (c < -1e-9).any() or (c > world.size + 1e-9).any():
            raise UserError(f"{src}: box {i} at ({b.x:g}, {b.y:g}) reaches outside the {world.size:g} m arena")
    grid = rasterize(world, inflation)
    labels, count = ndimage.label(grid == 0)
    if count == 0:
        raise UserError(f"{src}: the boxes cover every cell")
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        raise UserError(f"{src}: free space is split into {count} disconnected parts (sizes "
                        f"{sorted(sizes.tolist(), reverse=True)[:4]}); move the boxes apart")
    for k, pts in world.setups.items():
        seen: dict[tuple[int, int], int] = {}
        for r, p in enumerate(pts):
            if not (0 <= p[0] <= world.size and 0 <= p[1] <= world.size):
                raise UserError(f"{src}: setup {k} robot {r + 1} at {tuple(p)} is outside the arena")
            cell = metres_to_cell(p, world.cell_size, n)
            if grid[cell]:
                raise UserError(f"{src}: setup {k} robot {r + 1} at {tuple(p)} stands on an obstacle cell")
            if cell in seen:
                raise UserError(f"{src}: setup {k} robots {seen[cell] + 1} and {r + 1} share cell {cell}")
            seen[cell] = r
    return grid


def _realism(r: object, source: str) -> dict[str, Any]:
    """The optional ``realism`` block, checked: ``odometry_noise`` two numbers >= 0,
    ``laser_dropout`` a number in [0, 1), ``localization`` ``"scan_matching"``, ``loop_closure``
    a bool (true only with ``localization``)."""
    if not isinstance(r, dict):
        raise UserError(f"{source}: 'realism' must be an object")
    unknown = set(r) - {"odometry_noise", "laser_dropout", "localization", "loop_closure"}
    if unknown:
        raise UserError(f"{source}: unknown realism key(s) {sorted(unknown)} "
                        "(odometry_noise, laser_dropout, localization, loop_closure)")
    out: dict[str, Any] = {}
    if "odometry_noise" in r:
        v = r["odometry_noise"]
        if (not isinstance(v, list) or len(v) != 2 or any(isinstance(x, bool) or not isinstance(x, (int, float))
                                                          or not 0 <= x < 10 for x in v)):
            raise UserError(f"{source}: realism 'odometry_noise' must be [translation, rotation], two numbers >= 0")
        out["odometry_noise"] = [float(v[0]), float(v[1])]
    if "laser_dropout" in r:
        v = r["laser_dropout"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
            raise UserError(f"{source}: realism 'laser_dropout' must be a number in [0, 1), got {v!r}")
        out["laser_dropout"] = float(v)
    if "localization" in r:
        if r["localization"] != "scan_matching":
            raise UserError(f"{source}: realism 'localization' must be \"scan_matching\", got {r['localization']!r}")
        out["localization"] = "scan_matching"
    if "loop_closure" in r:
        if not isinstance(r["loop_closure"], bool):
            raise UserError(f"{source}: realism 'loop_closure' must be true or false, got {r['loop_closure']!r}")
        if r["loop_closure"] and "localization" not in r:
            raise UserError(f"{source}: realism 'loop_closure' needs \"localization\": \"scan_matching\"")
        out["loop_closure"] = r["loop_closure"]
    return out


def world_from_dict(d: object, source: str = "world") -> World:
    """Parse and validate a world dict; ``UserError`` naming the problem."""
    if not isinstance(d, dict):
        raise UserError(f"{source}: expected a JSON object with 'boxes'")
    name = d.get("name", "world")
    if not isinstance(name, str):
        raise UserError(f"{source}: 'name' must be a string")
    size = _number(d, "size", source, positive=True) if "size" in d else 25.0
    cell = _number(d, "cell_size", source, positive=True) if "cell_size" in d else 0.5
    raw_boxes = d.get("boxes", [])
    if not isinstance(raw_boxes, list):
        raise UserError(f"{source}: 'boxes' must be a list")
    boxes = []
    for i, b in enumerate(raw_boxes):
        if not isinstance(b, dict):
            raise UserError(f"{source}: box {i} must be an object with x, y, w, h, yaw")
        bs = f"{source}: box {i}"
        boxes.append(Box(_number(b, "x", bs), _number(b, "y", bs), _number(b, "w", bs, True),
                         _number(b, "h", bs, True), _number(b, "yaw", bs) if "yaw" in b else 0.0))
    raw_setups = d.get("setups", {})
    if not isinstance(raw_setups, dict):
        raise UserError(f"{source}: 'setups' must be an object mapping a number to [[x, y], ...]")
    setups: dict[int, list[tuple[float, float]]] = {}
    for key, pts in raw_setups.items():
        try:
            k = int(key)
        except ValueError:
            raise UserError(f"{source}: setup name {key!r} must be an integer") from None
        if (not isinstance(pts, list) or not pts
                or not all(isinstance(p, list) and len(p) == 2
                           and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
                           for p in pts)):
            raise UserError(f"{source}: setup {key} must be a non-empty list of [x, y] pairs")
        setups[k] = [(float(p[0]), float(p[1])) for p in pts]
    world = World(name=name, boxes=boxes, size=size, cell_size=cell, setups=setups,
                  realism=_realism(d.get("realism", {}), source))
    validate_world(world, source=source)
    return world


def shipped_worlds() -> list[str]:
    """Names of the worlds in ``static/worlds`` (``--world NAME``), the paper's first."""
    names = sorted(p.stem for p in WORLDS_DIR.glob("*.json"))
    return sorted(names, key=lambda n: n != "paper")


def resolve_world_path(path: str | os.PathLike) -> Path:
    """A path as given, or a bare name (``paper``) looked up in ``static/worlds``."""
    p = Path(path)
    if not p.exists() and p.suffix == "" and (WORLDS_DIR / f"{p.name}.json").exists():
        return WORLDS_DIR / f"{p.name}.json"
    return p


def world_from_arena(arena: "Arena", n_agents: int = 4, seed: int = 0) -> World:
    """A world whose boxes are the arena's occupied cells merged into few axis-aligned walls
    (:mod:`explore_viz.robots.map_boxes`); it rasterizes back to the arena's grid. Setup 1: the
    arena's starts, else ``n_agents`` free cells drawn from ``seed``."""
    grid = np.asarray(arena.grid, dtype=np.uint8)
    l = float(arena.cell_size)
    boxes = [Box(x, y, w, h) for x, y, w, h in wall_boxes(grid, l, MAP_WALL_MARGIN)]
    starts = arena.starts
    if not starts:
        free = np.flatnonzero(grid.ravel() == 0)
        if free.size < n_agents:
            raise UserError(f"map {arena.name!r} has {free.size} free cells for {n_agents} robots")
        chosen = np.random.default_rng(seed).choice(free, size=n_agents, replace=False)
        starts = [divmod(int(c), grid.shape[1]) for c in chosen]
    world = World(name=arena.name, boxes=boxes, size=grid.shape[0] * l, cell_size=l,
                  setups={1: [cell_centre(c, l) for c in starts]})
    if not np.array_equal(validate_world(world), grid):  # the margin keeps it exact; say so if not
        raise UserError(f"map {arena.name!r}: its walls do not rasterize back to its grid at {l} m per cell")
    return world


def world_from_map(path: str | os.PathLike, n_agents: int = 4, seed: int = 0, cell_size: float = 0.5) -> World:
    """A TurtleBot3 world from a ROS map YAML (or arena JSON) file; see :func:`world_from_arena`."""
    from explore_viz.env.arena import load_arena

    try:
        arena = load_arena(path, cell_size=cell_size)
    except ValueError as e:
        raise UserError(str(e)) from None
    return world_from_arena(arena, n_agents=n_agents, seed=seed)


def load_world(path: str | os.PathLike = "paper", n_agents: int = 4, seed: int = 0) -> World:
    """Read a world JSON file (or a name in ``static/worlds``), or build one from a ROS map
    ``.yaml`` (its starts, else ``n_agents`` drawn from ``seed``); one-line ``UserError`` on any
    problem. Loading runs no code."""
    if Path(path).suffix.lower() in (".yaml", ".yml"):
        return world_from_map(path, n_agents=n_agents, seed=seed)
    p = resolve_world_path(path)
    try:
        data = read_json(p, "world")
    except ValueError as e:
        raise UserError(str(e)) from None
    return world_from_dict(data, source=str(p))


def save_world(world: World, path: str | os.PathLike) -> None:
    """Validate, then write atomically (temp file in the same folder, then rename)."""
    validate_world(world)
    d = world.to_dict()
    lines = ["{", f'  "name": {json.dumps(d["name"])},', f'  "size": {d["size"]},',
             f'  "cell_size": {d["cell_size"]},', '  "boxes": [']
    lines.append(",\n".join(f"    {json.dumps(b)}" for b in d["boxes"]))
    lines += ["  ],", '  "setups": {']
    lines.append(",\n".join(f"    {json.dumps(k)}: {json.dumps(v)}" for k, v in d["setups"].items()))
    lines += ["  }" + ("," if "realism" in d else "")]
    if "realism" in d:
        lines.append(f'  "realism": {json.dumps(d["realism"])}')
    lines += ["}"]
    try:
        atomic_write_text(path, "\n".join(lines) + "\n")
    except OSError as e:
        raise UserError(f"{path}: cannot write world ({e.strerror})") from None
