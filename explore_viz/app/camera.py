"""Where a tab's camera goes so that given points (every run's arena and label) are in view left
of the control panel: pinhole projection and a framing search, in numpy (no viser)."""

from __future__ import annotations

import numpy as np

PANEL_PX = 24 * 16 + 24  # viser's "large" control panel (24 em of 16 px) and its gap to the edge
VIEW_DIRECTION = (0.0, -0.35, 1.0)  # from the look-at point to the camera: above, a little south
MARGIN_NDC = 0.05  # kept free at each edge of the free area (normalised device coordinates)
UP = np.array([0.0, 0.0, 1.0])


def camera_axes(position: np.ndarray, look_at: np.ndarray, up: np.ndarray = UP) -> tuple[np.ndarray, ...]:
    """(forward, right, camera up), unit vectors, of a camera at `position` looking at `look_at`."""
    forward = np.asarray(look_at, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward)


def project(points: np.ndarray, position: np.ndarray, look_at: np.ndarray, fov: float, aspect: float,
            up: np.ndarray = UP) -> np.ndarray:
    """float [K, 2] normalised device coordinates (x right, y up; the view is -1..1 both ways) of
    world `points` [K, 3] for a camera of vertical field of view `fov` (rad); NaN behind it."""
    forward, right, cam_up = camera_axes(position, look_at, up)
    d = np.asarray(points, float) - np.asarray(position, float)
    depth = d @ forward
    t = np.tan(fov / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([(d @ right) / (depth * t * aspect), (d @ cam_up) / (depth * t)], axis=1)
    out[depth <= 0] = np.nan
    return out


def free_right_ndc(image_width: float) -> float:
    """The right edge (NDC x) of the canvas part the control panel leaves free."""
    return 2.0 * max(0.3 * image_width, image_width - PANEL_PX) / image_width - 1.0


def _centred(points: np.ndarray, distance: float, fov: float, aspect: float,
             x_right: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, look_at, NDC of the points) at `distance`, the points centred in the free area."""
    direction = np.asarray(VIEW_DIRECTION, float) / np.linalg.norm(VIEW_DIRECTION)
    look = points.mean(axis=0)
    look[2] = 0.0
    t = np.tan(fov / 2)
    _, _, cam_up = camera_axes(direction, np.zeros(3))
    for _ in range(12):  # fixed point: move the look-at point by the centring error, in metres
        ndc = project(points, look + distance * direction, look, fov, aspect)
        ex = (np.nanmin(ndc[:, 0]) + np.nanmax(ndc[:, 0])) / 2 - (x_right - 1.0) / 2
        ey = (np.nanmin(ndc[:, 1]) + np.nanmax(ndc[:, 1])) / 2
        look[0] += ex * distance * t * aspect
        look[1] += ey * distance * t / max(cam_up[1], 1e-3)
    position = look + distance * direction
    return position, look, project(points, position, look, fov, aspect)


def framing(points: np.ndarray, fov: float, aspect: float, image_width: float) -> tuple[np.ndarray, np.ndarray]:
    """(position, look_at): the nearest camera along VIEW_DIRECTION that shows every point inside
    the free area (left of the panel) with MARGIN_NDC to spare."""
    pts = np.asarray(points, float)
    x_right = free_right_ndc(image_width)
    m = MARGIN_NDC

    def fits(distance: float) -> bool:
        ndc = _centred(pts, distance, fov, aspect, x_right)[2]
        return bool(np.isfinite(ndc).all() and ndc[:, 0].min() >= -1 + m and ndc[:, 0].max() <= x_right - m
                    and np.abs(ndc[:, 1]).max() <= 1 - m)

    span = float(np.ptp(pts[:, :2], axis=0).max()) + 1.0
    lo, hi = 0.05 * span, 2.0 * span
    while not fits(hi):
        hi *= 2.0
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    position, look, _ = _centred(pts, hi, fov, aspect, x_right)
    return position, look
