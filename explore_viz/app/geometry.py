"""Scene geometry in numpy, without viser: meshes, line segments, click rays, laser hits and
grid paths drawn with the fewest segments. World frame as in scene.py (x right, y up, z up)."""

from __future__ import annotations

import numpy as np

BLOCK_HEIGHT = 0.5  # m; one cell tall


def box_mesh(sx: float, sy: float, sz: float) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box, base on z=0, centred in x/y: (vertices [8, 3], faces [12, 3])."""
    x, y = sx / 2, sy / 2
    v = np.array([[-x, -y, 0], [x, -y, 0], [x, y, 0], [-x, y, 0],
                  [-x, -y, sz], [x, -y, sz], [x, y, sz], [-x, y, sz]], dtype=np.float32)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                  [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], dtype=np.uint32)
    return v, f


def square_segments(half: float, z: float) -> np.ndarray:
    c = np.array([[-half, -half], [half, -half], [half, half], [-half, half]], dtype=np.float32)
    pts = np.zeros((4, 2, 3), dtype=np.float32)
    pts[:, 0, :2] = c
    pts[:, 1, :2] = np.roll(c, -1, axis=0)
    pts[:, :, 2] = z
    return pts


def ray_to_cell(origin: np.ndarray, direction: np.ndarray, arena: np.ndarray, cell: float,
                block_height: float = BLOCK_HEIGHT) -> tuple[int, int] | None:
    """The cell a click ray hits: a block's top face first, else the ground plane."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    if abs(d[2]) < 1e-9:
        return None
    n = arena.shape[0]
    for h in (block_height, 0.0):
        t = (h - o[2]) / d[2]
        if t <= 0:
            continue
        p = o + t * d
        x, y = int(np.floor(p[0] / cell)), int(np.floor(p[1] / cell))
        if not (0 <= x < n and 0 <= y < n):
            continue
        if h == 0.0 or arena[y, x]:
            return y, x
    return None


def scan_points(pose: tuple[float, float, float], ranges: np.ndarray, z: float = 0.15) -> np.ndarray:
    """Laser hits in the world frame, float32 [360, 3]; beams without a hit sit on the robot."""
    x, y, yaw = pose
    r = np.asarray(ranges, dtype=np.float64)
    r = np.where(np.isfinite(r) & (r > 0), r, 0.0)
    ang = yaw + np.deg2rad(np.arange(len(r)))
    out = np.empty((len(r), 3), np.float32)
    out[:, 0] = x + r * np.cos(ang)
    out[:, 1] = y + r * np.sin(ang)
    out[:, 2] = z
    return out


# Canonical directions of a grid move, (dy, dx) with the first nonzero component positive.
_DIRECTIONS = np.array([[0, 1], [1, 0], [1, 1], [1, -1]], dtype=np.int64)


def path_segments(cells: np.ndarray) -> np.ndarray:
    """A grid path ``int [T, 2]`` of (y, x) cells as the fewest segments that draw it:
    ``int [S, 2, 2]`` endpoint cells. Stays are dropped, a move walked more than once (either
    way) is drawn once, and collinear moves that touch are merged into one segment. Why: fat
    line segments cost the browser per segment every frame (software WebGL: ~25 ms per 1000),
    and a 1000-step random walk is ~1000 moves but a few hundred distinct straight pieces.

    Assumes one-cell moves (the grid world); longer jumps are kept as they are.
    """
    p = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if len(p) == 0:
        return np.zeros((0, 2, 2), np.int64)
    p = p[np.concatenate([[True], (np.diff(p, axis=0) != 0).any(axis=1)])]
    if len(p) < 2:
        return np.stack([p[:1], p[:1]], axis=1)
    a, b = p[:-1], p[1:]
    d = b - a
    flip = (d[:, 0] < 0) | ((d[:, 0] == 0) & (d[:, 1] < 0))
    start = np.where(flip[:, None], b, a)
    d = np.where(flip[:, None], -d, d)
    unit = (np.abs(d) <= 1).all(axis=1)
    long = np.stack([start[~unit], start[~unit] + d[~unit]], axis=1)
    start, d = start[unit], d[unit]
    dir_id = (d[:, None, :] == _DIRECTIONS[None]).all(axis=2).argmax(axis=1)
    # the line a move lies on and its position along it, packed into one int key per move:
    # sorted unique keys put the moves of a line in order, and a run is keys one apart
    y, x = start[:, 0], start[:, 1]
    m = 2 * int(np.abs(p).max()) + 2  # |line| <= 2 max|coordinate|
    base = 2 * m + 1
    line = np.select([dir_id == 0, dir_id == 1, dir_id == 2], [y, x, x - y], x + y)
    along = np.where(dir_id == 0, x, y) + m
    keys = np.unique((dir_id * base + line + m) * base + along)
    first = np.flatnonzero(np.concatenate([[True], np.diff(keys) != 1]))
    last = np.r_[first[1:], len(keys)] - 1
    length = keys[last] - keys[first] + 1
    al = keys[first] % base - m
    rest = keys[first] // base
    ly, dirs_id = rest % base - m, rest // base
    sy = np.where(dirs_id == 0, ly, al)
    sx = np.select([dirs_id == 0, dirs_id == 1, dirs_id == 2], [al, ly, al + ly], ly - al)
    s0 = np.stack([sy, sx], axis=1)
    merged = np.stack([s0, s0 + _DIRECTIONS[dirs_id] * length[:, None]], axis=1)
    return np.concatenate([merged, long.reshape(-1, 2, 2)], axis=0)


def grid_heading(traj: np.ndarray) -> float:
    """Yaw (rad, CCW from +x) of the last move in a cell trajectory [T, 2] (y, x); 0 if none."""
    if len(traj) >= 2:
        d = np.diff(traj[-64:], axis=0)
        moved = np.flatnonzero(np.abs(d).sum(axis=1))
        if len(moved):
            dy, dx = d[moved[-1]]
            return float(np.arctan2(dy, dx))
    return 0.0


def ray_at_height(origin: np.ndarray, direction: np.ndarray, z: float) -> tuple[float, float] | None:
    """(x, y) where the ray meets the plane at height `z`, or None when it never does."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    if abs(d[2]) < 1e-9:
        return None
    t = (z - o[2]) / d[2]
    if t <= 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def cells_between(a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]]:
    """The cells on the straight line from cell a to cell b, both included (a fast drag
    reports points a few cells apart; painting fills the cells between)."""
    (y0, x0), (y1, x1) = a, b
    k = max(abs(y1 - y0), abs(x1 - x0))
    if k == 0:
        return [(int(y0), int(x0))]
    t = np.arange(k + 1) / k
    ys = np.rint(y0 + t * (y1 - y0)).astype(int)
    xs = np.rint(x0 + t * (x1 - x0)).astype(int)
    return list(dict.fromkeys(zip(ys.tolist(), xs.tolist())))
