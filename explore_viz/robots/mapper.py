"""A log-odds occupancy-grid mapper per robot, standing in for slam_toolbox.

Scope: mapping only. Each robot's map is built from its scans and its ground-truth pose;
pose estimation (odometry drift, scan matching, loop closure) is out of scope, so maps never
smear. Maps are exposed with ROS ``nav_msgs/OccupancyGrid`` values: -1 unknown, 0..100
occupancy probability in percent, row-major from the map origin (the arena's corner (0, 0)).

Two resolutions:
- the fine map (``resolution``, 0.1 m by default; slam_toolbox's default is 0.05 m) where the
  scans are integrated: every beam marks the cells it crosses free (once per scan) and its end
  cell occupied;
- the RL-resolution map (``occupancy``, one value per 0.5 m grid cell) that the bridge reads,
  like a costmap: a cell takes the highest occupancy found within the robot's radius of it (so
  a cell is an obstacle when an obstacle seen by the laser would touch a robot standing in it,
  the rule the world's rasterization uses), else its free value when enough of it was seen,
  else -1.

Hits on other robots are not mapped as obstacles (their position is known to the team, the
paper's Algorithm 3 clears them too); the beam still clears the space before them. Wall hits
land on the fine map's outer ring and are shown there, but are not inflated into the grid
cells along the border (the grid's border already stands for the walls). The environment
integrates a robot's scan only once it moved 0.1 m or turned 0.2 rad since its last one
(slam_toolbox's ``minimum_travel_distance`` / ``minimum_travel_heading`` idea).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class MapperConfig:
    resolution: float = 0.1  # m per fine cell; must divide the grid's cell size
    l_occ: float = 0.85  # log-odds added to a beam's end cell (p = 0.70)
    l_free: float = -0.4  # log-odds added to a crossed cell (p = 0.40)
    l_min: float = -2.0
    l_max: float = 3.5
    known_fraction: float = 0.5  # share of a grid cell's fine cells that must be seen to know it
    robot_filter_margin: float = 0.06  # hits within robot_radius + this of another robot: ignored

    def __post_init__(self) -> None:
        if self.resolution <= 0 or self.l_occ <= 0 or self.l_free >= 0 or self.l_min >= 0 >= -self.l_max:
            raise ValueError("mapper needs resolution > 0, l_occ > 0 > l_free and l_min < 0 < l_max")


class OccupancyMapper:
    """Fine log-odds maps ``[R, H, W]`` for R robots over a ``size × size`` m arena."""

    def __init__(self, config: MapperConfig, n_robots: int, size: float, cell_size: float,
                 range_max: float, robot_radius: float) -> None:
        self.config = config
        res = config.resolution
        self.block = int(round(cell_size / res))
        if self.block < 1 or abs(self.block * res - cell_size) > 1e-9:
            raise ValueError(f"mapper resolution {res} must divide the cell size {cell_size}")
        self.n = int(round(size / cell_size))
        self.H = self.W = self.n * self.block
        self.R = n_robots
        self.size = size
        self.robot_radius = robot_radius
        self.range_max = range_max
        self.logodds = np.zeros((n_robots, self.H, self.W), dtype=np.float32)
        self.seen = np.zeros((n_robots, self.H, self.W), dtype=bool)
        # Samples along a beam, one per fine cell crossed on average.
        # Sample distances along a beam, in fine cells (one sample per cell crossed on average).
        self._t32 = (np.arange(int(math.ceil(range_max / res))) + 0.5).astype(np.float32)
        # Inflation footprint: fine cells whose centres lie within radius + half a cell.
        k = int(math.ceil((robot_radius + res / 2) / res))
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
        self._footprint = (np.hypot(yy, xx) * res <= robot_radius + res / 2 + 1e-9)

    def reset(self) -> None:
        self.logodds[:] = 0.0
        self.seen[:] = False

    def reset_robot(self, k: int) -> None:
        """Robot k's map back to unknown (a loop closure re-integrates its scans)."""
        self.logodds[k] = 0.0
        self.seen[k] = False

    def integrate(self, poses: np.ndarray, angles_rel: np.ndarray, ranges: np.ndarray,
                  range_min: float, which: np.ndarray | None = None,
                  all_poses: np.ndarray | None = None) -> None:
        """Add one scan per robot: poses ``[R', 3]`` (x, y, yaw), beam angles ``[B]`` in the robot
        frame, ranges ``[R', B]`` (REP-117: inf no return, -inf too close). ``which`` names the
        robots these rows belong to (default all); ``all_poses`` are every robot's poses (to drop
        hits on other robots; default ``poses``)."""
        c = self.config
        res, W, H = c.resolution, self.W, self.H
        poses = np.asarray(poses, dtype=np.float64)
        which = np.arange(self.R) if which is None else np.asarray(which, dtype=np.int64)
        everyone = poses if all_poses is None else np.asarray(all_poses, dtype=np.float64)
        if len(which) == 0:
            return
        r = np.asarray(ranges, dtype=np.float64)
        ang = poses[:, 2:3] + angles_rel[None, :]
        cos, sin = np.cos(ang), np.sin(ang)
        hit = np.isfinite(r) & (r >= range_min)
        free_len = np.where(hit, r, np.where(r == np.inf, self.range_max, 0.0))
        # The end cell is taken a hair past the hit, on the obstacle's side of its surface (a
        # face lying on a cell boundary belongs to the cell behind it).
        rh = np.where(hit, r + 1e-4, 0.0)
        hx = poses[:, 0:1] + rh * cos
        hy = poses[:, 1:2] + rh * sin
        occ = hit
        if len(everyone) > 1:  # hits on another robot are not obstacles in the map
            dx = hx[:, :, None] - everyone[None, None, :, 0]
            dy = hy[:, :, None] - everyone[None, None, :, 1]
            near = (dx * dx + dy * dy) < (self.robot_radius + c.robot_filter_margin) ** 2
            near[np.arange(len(which)), :, which] = False
            occ = hit & ~near.any(axis=-1)
        base = (which * (H * W)).astype(np.int64)[:, None]
        # Free cells: samples (one per fine cell on average) strictly before the end cell.
        t = self._t32
        inv = 1.0 / res
        keep = t[None, None, :] < (free_len * inv - 0.5).astype(np.float32)[:, :, None]  # [R',B,K]
        cx = cos.astype(np.float32)[:, :, None]
        cy = sin.astype(np.float32)[:, :, None]
        sx = (poses[:, 0] * inv).astype(np.float32)[:, None, None] + t[None, None, :] * cx
        sy = (poses[:, 1] * inv).astype(np.float32)[:, None, None] + t[None, None, :] * cy
        np.clip(sx, 0.0, W - 1e-3, out=sx)
        np.clip(sy, 0.0, H - 1e-3, out=sy)
        idx = sy.astype(np.int64)
        idx *= W
        idx += sx.astype(np.int64)
        idx += base[:, :, None]
        flat_free = idx[keep]
        L = self.logodds.reshape(-1)
        S = self.seen.reshape(-1)
        L[flat_free] += c.l_free  # fancy-index += applies once per cell: one update per scan
        S[flat_free] = True
        # Walls stand on the map's border: their hits (a hair outside) go to the edge cells.
        ox = np.clip(np.floor(hx * inv).astype(np.int64), 0, W - 1)
        oy = np.clip(np.floor(hy * inv).astype(np.int64), 0, H - 1)
        flat_occ = (base + oy * W + ox)[occ]
        L[flat_occ] += c.l_occ
        S[flat_occ] = True
        for k in which.tolist():
            np.clip(self.logodds[k], c.l_min, c.l_max, out=self.logodds[k])

    # -----------------------------------------------------------------------------------------
    # ROS views

    def fine_occupancy(self, k: int) -> np.ndarray:
        """Robot k's fine map as ROS values, ``int8[H, W]`` (row = y, row 0 at the origin)."""
        p = 1.0 / (1.0 + np.exp(-self.logodds[k].astype(np.float64)))
        out = np.rint(100.0 * p).astype(np.int8)
        out[~self.seen[k]] = -1
        return out

    def occupancy(self, k: int) -> np.ndarray:
        """Robot k's map at the RL grid's resolution, ROS values ``int8[n, n]`` (see module doc)."""
        fine = self.fine_occupancy(k).astype(np.int16)
        n, b = self.n, self.block
        # Wall hits land on the fine map's outermost ring; the grid's border already stands for
        # the walls (out of bounds), so they are not inflated into the cells along it.
        walls = fine.copy()
        for edge in (walls[0], walls[-1], walls[:, 0], walls[:, -1]):
            edge[edge >= 50] = -1
        inflated = ndimage.maximum_filter(walls, footprint=self._footprint, mode="constant", cval=-1)
        block_max = inflated.reshape(n, b, n, b).max(axis=(1, 3))
        known = self.seen[k].reshape(n, b, n, b).mean(axis=(1, 3)) >= self.config.known_fraction
        free_val = np.where(walls >= 0, walls, -1).reshape(n, b, n, b).max(axis=(1, 3))
        out = np.where(block_max >= 50, block_max, np.where(known, free_val, -1))
        return out.astype(np.int8)
