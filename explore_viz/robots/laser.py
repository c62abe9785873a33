"""LDS-01 laser scanner: exact, vectorized ray casting against segments and circles.

Every robot's 360 beams are intersected at once with every wall face and box edge (zero-width
segments, so ranges are exact) and with the other robots' footprints (circles); a robot never
sees its own shape. Ranges follow REP-117: ``+inf`` no return within ``range_max``, ``-inf``
an object closer than ``range_min``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np


@dataclass(frozen=True)
class LaserConfig:
    """ROBOTIS LDS-01 on the TurtleBot3 Burger (the Gazebo model's values)."""

    n_beams: int = 360
    angle_min: float = 0.0  # rad, in the robot frame (beam 0 looks forward, +x)
    angle_increment: float = 2 * math.pi / 360
    range_min: float = 0.12  # m
    range_max: float = 3.5  # m
    rate_hz: float = 5.0
    noise_std: float = 0.01  # m, Gaussian range noise (0 disables it)
    # The LDS-01 sits 32 mm behind the Burger's base centre (ROBOTIS URDF: base_scan at
    # x = -0.032 m from base_link): rays start there, ranges are measured from there.
    mount_x: float = -0.032  # m along the robot's heading
    dropout: float = 0.0  # share of beams returning nothing (NaN, REP-117 "invalid"); optional realism

    def __post_init__(self) -> None:
        if self.n_beams <= 0 or not 0 < self.range_min < self.range_max or self.rate_hz <= 0:
            raise ValueError("laser needs n_beams > 0, 0 < range_min < range_max and rate_hz > 0")
        if self.noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"laser dropout must be in [0, 1), got {self.dropout}")

    @property
    def beam_angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.n_beams)


def segment_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """``float[P, S]``: distance from each point ``[P, 2]`` to each segment ``[S, 2, 2]``."""
    a = segments[None, :, 0, :]
    ab = segments[None, :, 1, :] - a
    ap = np.asarray(points, dtype=np.float64)[:, None, :] - a
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    d = ap - t[..., None] * ab
    return np.sqrt((d * d).sum(-1))


def cast_rays(origins: np.ndarray, angles: np.ndarray, segments: np.ndarray,
              circles: np.ndarray | None = None, circle_radius: float = 0.0,
              exclude_circle: np.ndarray | None = None, max_range: float | None = None) -> np.ndarray:
    """Distance along each ray to the first hit, ``inf`` for none.

    origins ``[R, 2]``; angles ``[R, B]`` (world frame); segments ``[S, 2, 2]``; circles
    ``[C, 2]`` centres of radius ``circle_radius``; ``exclude_circle[R]`` the circle index each
    ray origin must ignore (its own body), -1 for none. With ``max_range`` each origin only
    tests the segments within that distance (hits beyond it may then be missed: callers treat
    them as no return anyway). Returns ``float64[R, B]``.
    """
    origins = np.asarray(origins, dtype=np.float64)
    o = origins[:, None, None, :]  # [R,1,1,2]
    d = np.stack([np.cos(angles), np.sin(angles)], axis=-1)[:, :, None, :]  # [R,B,1,2]
    if max_range is not None and len(segments):
        # Cull, per origin: segments out of range, and segments seen from behind (a ray leaving a
        # closed outline's outside meets a front face first); pad with a far, null segment.
        near = segment_distances(origins, segments) <= max_range  # [R, S]
        e_all = segments[:, 1] - segments[:, 0]
        normal = np.stack([e_all[:, 1], -e_all[:, 0]], axis=-1)  # outward for counter-clockwise
        facing = ((origins[:, None, :] - segments[None, :, 0]) * normal[None]).sum(-1) > 0
        near &= facing
        width = max(int(near.sum(axis=1).max()), 1)
        order = np.argsort(~near, axis=1, kind="stable")[:, :width]  # kept ones first
        padded = np.concatenate([segments, np.full((1, 2, 2), 1e9)])
        idx = np.where(np.take_along_axis(near, order, axis=1), order, len(segments))
        seg = padded[idx]  # [R, width, 2, 2]
        best = np.empty(angles.shape)
        first_segment_hits(origins, np.ascontiguousarray(d[:, :, 0, 0]), np.ascontiguousarray(d[:, :, 0, 1]),
                           np.ascontiguousarray(seg), best)
    else:
        a = segments[None, None, :, 0, :]  # [1,1,S,2]
        e = segments[None, None, :, 1, :] - a
        ao = a - o  # [R,1,S,2]
        denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]  # [R,B,S]
        num_t = ao[..., 0] * e[..., 1] - ao[..., 1] * e[..., 0]  # [R,1,S]
        num_u = ao[..., 0] * d[..., 1] - ao[..., 1] * d[..., 0]  # [R,B,S]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num_t / denom
            u = num_u / denom
        hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
        best = np.where(hit, t, np.inf).min(axis=-1)  # [R,B]
    if circles is not None and len(circles) and max_range is not None:
        # Only circles that some origin (other than its own) can reach.
        cc = np.asarray(circles, dtype=np.float64)
        gap = np.hypot(*(origins[:, None, :] - cc[None, :, :]).transpose(2, 0, 1))
        if exclude_circle is not None:
            gap[np.arange(len(origins)), np.asarray(exclude_circle)] = np.inf
        if not (gap <= max_range + circle_radius).any():
            circles = None
    if circles is not None and len(circles):
        c = np.asarray(circles, dtype=np.float64)[None, None, :, :]  # [1,1,C,2]
        oc = c - o  # [R,1,C,2]
        proj = (oc * d).sum(-1)  # [R,B,C]
        dist2 = (oc * oc).sum(-1)  # [R,1,C]
        disc = proj * proj - (dist2 - circle_radius**2)
        with np.errstate(invalid="ignore"):
            tc = proj - np.sqrt(disc)
        ok = (disc >= 0) & (tc > 1e-9)
        if exclude_circle is not None:
            own = np.asarray(exclude_circle)[:, None, None] == np.arange(c.shape[2])[None, None, :]
            ok &= ~own
        best = np.minimum(best, np.where(ok, tc, np.inf).min(axis=-1))
    return best


@numba.njit(cache=True, nogil=True)
def first_segment_hits(origins: np.ndarray, dx: np.ndarray, dy: np.ndarray, segments: np.ndarray,
                       out: np.ndarray) -> None:
    """``out[r, b]``: distance along ray (origin r, direction (dx, dy)[r, b]) to the first of
    origin r's ``segments[r]`` it crosses, inf for none: the [R, B, S] numpy form's arithmetic,
    operation for operation (the same bits), without its R·B·S temporaries."""
    n_origins, n_beams = dx.shape
    for r in range(n_origins):
        ox, oy = origins[r, 0], origins[r, 1]
        for b in range(n_beams):
            ddx, ddy = dx[r, b], dy[r, b]
            best = np.inf
            for s in range(segments.shape[1]):
                ax, ay = segments[r, s, 0, 0], segments[r, s, 0, 1]
                ex, ey = segments[r, s, 1, 0] - ax, segments[r, s, 1, 1] - ay
                aox, aoy = ax - ox, ay - oy
                denom = ddx * ey - ddy * ex
                if abs(denom) > 1e-12:
                    t = (aox * ey - aoy * ex) / denom
                    u = (aox * ddy - aoy * ddx) / denom
                    if t > 1e-9 and u >= 0.0 and u <= 1.0 and t < best:
                        best = t
            out[r, b] = best


class Laser:
    """Scans for R robots at once: ``scan(poses[R, 3]) -> float32[R, n_beams]`` (REP-117)."""

    def __init__(self, config: LaserConfig, segments: np.ndarray, robot_radius: float,
                 rng: np.random.Generator | None = None) -> None:
        self.config = config
        self.segments = np.asarray(segments, dtype=np.float64)
        self.robot_radius = robot_radius
        self.rng = rng or np.random.default_rng(0)
        self._angles = config.beam_angles
        self._clean: np.ndarray | None = None  # last noiseless ranges [R, B]
        self._last: np.ndarray | None = None  # the poses they were cast from

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Forget cached ranges (and reseed the noise)."""
        self._clean = self._last = None
        if rng is not None:
            self.rng = rng

    def origins(self, poses: np.ndarray) -> np.ndarray:
        """The laser's poses ``[R, 3]`` for robot base poses ``[R, 3]`` (mounted ``mount_x`` ahead)."""
        poses = np.asarray(poses, dtype=np.float64)
        m = self.config.mount_x
        if m == 0.0:
            return poses
        out = poses.copy()
        out[:, 0] += m * np.cos(poses[:, 2])
        out[:, 1] += m * np.sin(poses[:, 2])
        return out

    def scan(self, poses: np.ndarray) -> np.ndarray:
        """Ranges from each robot's laser (robot base poses ``[R, 3]``; the robots' footprints are
        discs around the base centres, each laser ignores its own)."""
        c = self.config
        poses = np.asarray(poses, dtype=np.float64)
        R = len(poses)
        reach = c.range_max + 4 * c.noise_std + 1e-6
        # Exact ranges only change when the robot or another robot within reach moved: the
        # others reuse their last noiseless ranges (fresh noise is still drawn for every beam).
        if self._clean is None or self._last is None or len(self._last) != R:
            dirty = np.ones(R, dtype=bool)
        else:
            moved = (poses != self._last).any(axis=1)
            gap = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
            gap_before = np.hypot(*(poses[:, None, :2] - self._last[None, :, :2]).transpose(2, 0, 1))
            near = np.minimum(gap, gap_before) <= reach + self.robot_radius + abs(c.mount_x)
            dirty = moved | (near & moved[None, :]).any(axis=1)
        if dirty.any():
            k = np.flatnonzero(dirty)
            angles = poses[k, 2:3] + self._angles[None, :]
            clean = cast_rays(self.origins(poses[k])[:, :2], angles, self.segments, circles=poses[:, :2],
                              circle_radius=self.robot_radius, exclude_circle=k, max_range=reach)
            if self._clean is None or len(self._clean) != R:
                self._clean = np.full((R, c.n_beams), np.inf)
            self._clean[k] = clean
        self._last = poses.copy()
        r = self._clean.copy()
        if c.noise_std > 0:
            finite = np.isfinite(r)
            r = np.where(finite, r + self.rng.normal(0.0, c.noise_std, size=r.shape), r)
        r = np.where(r > c.range_max, np.inf, r)
        r = np.where(r < c.range_min, -np.inf, r)
        if c.dropout > 0:  # drawn after the range noise: without dropouts the noise is unchanged
            r = np.where(self.rng.random(r.shape) < c.dropout, np.nan, r)
        return r.astype(np.float32)
