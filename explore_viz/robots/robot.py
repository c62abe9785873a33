"""TurtleBot3 Burgers in a pymunk space: differential-drive kinematics and contact detection.

Each robot is a dynamic pymunk body (a disc of the Burger's footprint radius) whose velocity is
set from the commanded ``(v, omega)`` every tick, after the wheel-speed limits. Walls are thick
static boxes just outside the arena, obstacles are static polygons. Any contact (robot-wall,
robot-box, robot-robot) is recorded; the environment ends the run on it, as the paper does.

Tunnelling: pymunk's default ``collision_slop`` (0.1) is pixel-scale and lets a metre-scale
body sink or pass; it is set to 1 mm. On top of pymunk's contacts, every tick sweeps each
robot's disc along its motion (``segment_query_first`` with the robot's radius) so no
displacement, however large, can carry a robot through a wall unseen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from explore_viz.robots.world import World

ROBOT_TYPE, STATIC_TYPE = 1, 2


@dataclass(frozen=True)
class BurgerSpec:
    """ROBOTIS TurtleBot3 Burger."""

    max_linear: float = 0.22  # m/s
    max_angular: float = 2.84  # rad/s
    wheel_separation: float = 0.160  # m
    wheel_radius: float = 0.033  # m
    radius: float = 0.105  # m, footprint
    mass: float = 1.0  # kg

    @property
    def max_wheel_speed(self) -> float:
        """rad/s a wheel may turn: enough for either published limit alone (0.22 m/s straight,
        or 2.84 rad/s in place, which with a 0.160 m separation needs 0.227 m/s per wheel)."""
        return max(self.max_linear, self.max_angular * self.wheel_separation / 2) / self.wheel_radius


def limit_command(v: float, w: float, spec: BurgerSpec) -> tuple[float, float]:
    """Clamp ``(v, omega)`` to the robot's limits, then to its wheel speeds (scaling both wheels
    together keeps the path's curvature)."""
    v = max(-spec.max_linear, min(spec.max_linear, v))
    w = max(-spec.max_angular, min(spec.max_angular, w))
    half = spec.wheel_separation / 2
    wr = (v + w * half) / spec.wheel_radius
    wl = (v - w * half) / spec.wheel_radius
    peak = max(abs(wr), abs(wl))
    if peak > spec.max_wheel_speed:
        s = spec.max_wheel_speed / peak
        wr, wl = wr * s, wl * s
    v = spec.wheel_radius * (wr + wl) / 2
    w = spec.wheel_radius * (wr - wl) / spec.wheel_separation
    return v, w


class RobotSim:
    """R Burgers in a world; ``tick()`` advances ``dt`` seconds."""

    def __init__(self, world: World, n_robots: int, spec: BurgerSpec | None = None,
                 dt: float = 0.02, wall_thickness: float = 0.5) -> None:
        self.world = world
        self.spec = spec or BurgerSpec()
        self.n = n_robots
        self.dt = dt
        self.wall_thickness = wall_thickness
        self.contacts: list[tuple[int, int | None]] = []  # (robot, other robot or None)
        self.time = 0.0
        self._build([(1.0 + i, 1.0, 0.0) for i in range(n_robots)])

    def _build(self, poses: list[tuple[float, float, float]]) -> None:
        s, t = self.world.size, self.wall_thickness
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.collision_slop = 0.001  # metres: the default 0.1 is pixel-scale
        space.iterations = 10
        statics = space.static_body
        walls = [((-t, -t), (s + t, 0)), ((-t, s), (s + t, s + t)), ((-t, 0), (0, s)), ((s, 0), (s + t, s))]
        for (x0, y0), (x1, y1) in walls:
            wall = pymunk.Poly(statics, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
            wall.collision_type = STATIC_TYPE
            space.add(wall)
        for b in self.world.boxes:
            poly = pymunk.Poly(statics, [tuple(map(float, p)) for p in b.corners()])
            poly.collision_type = STATIC_TYPE
            space.add(poly)
        self.bodies: list[pymunk.Body] = []
        self.shapes: list[pymunk.Circle] = []
        r, m = self.spec.radius, self.spec.mass
        for k, (x, y, yaw) in enumerate(poses):
            body = pymunk.Body(m, pymunk.moment_for_circle(m, 0, r))
            body.position = (x, y)
            body.angle = yaw
            shape = pymunk.Circle(body, r)
            shape.collision_type = ROBOT_TYPE
            shape.filter = pymunk.ShapeFilter(group=k + 1)
            shape.robot_index = k  # type: ignore[attr-defined]
            space.add(body, shape)
            self.bodies.append(body)
            self.shapes.append(shape)
        space.on_collision(ROBOT_TYPE, STATIC_TYPE, begin=self._on_static)
        space.on_collision(ROBOT_TYPE, ROBOT_TYPE, begin=self._on_robot)
        self.space = space
        self.commands: list[tuple[float, float]] = [(0.0, 0.0)] * self.n
        self._applied: list[tuple[float, float]] = [(0.0, 0.0)] * self.n
        self._wall_filters = [pymunk.ShapeFilter(group=k + 1) for k in range(self.n)]

    def _on_static(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        a, b = arbiter.shapes
        robot = a if a.collision_type == ROBOT_TYPE else b
        self._add_contact(robot.robot_index, None)

    def _on_robot(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        a, b = arbiter.shapes
        self._add_contact(a.robot_index, b.robot_index)
        self._add_contact(b.robot_index, a.robot_index)

    def _add_contact(self, k: int, other: int | None) -> None:
        if (k, other) not in self.contacts:
            self.contacts.append((k, other))

    def reset(self, poses: list[tuple[float, float, float]]) -> None:
        if len(poses) != self.n:
            raise ValueError(f"expected {self.n} poses, got {len(poses)}")
        self.contacts = []
        self.time = 0.0
        self._build([tuple(map(float, p)) for p in poses])  # type: ignore[misc]
        self.record_touching()  # starting inside something is a contact at t = 0

    def record_touching(self) -> None:
        """Add every robot now touching something to ``contacts`` (pymunk reports a contact
        only when it begins; a run that goes on after one asks again at the end of each step)."""
        for k, shape in enumerate(self.shapes):
            for hit in self.space.shape_query(shape):
                self._add_contact(k, getattr(hit.shape, "robot_index", None))

    @property
    def poses(self) -> np.ndarray:
        """``float64[R, 3]``: x, y (m), yaw (rad, wrapped to [-pi, pi))."""
        return np.array(self.pose_list())

    def pose_list(self) -> list[tuple[float, float, float]]:
        out = []
        for b in self.bodies:
            x, y = b.position
            out.append((x, y, (b.angle + math.pi) % (2 * math.pi) - math.pi))
        return out

    def set_command(self, k: int, v: float, w: float) -> None:
        self.commands[k] = limit_command(v, w, self.spec)

    def stop(self) -> None:
        self.commands = [(0.0, 0.0)] * self.n

    def tick(self) -> None:
        """Advance one ``dt``: set body velocities from the commands, step, check sweeps."""
        before = []
        last = self._applied
        for k, body in enumerate(self.bodies):
            v, w = self.commands[k]
            # pymunk attribute writes are slow: only when the command (or, with v and w both
            # non-zero, the heading) changed.
            if last[k] != (v, w) or (v != 0.0 and w != 0.0):
                a = body.angle
                body.velocity = (v * math.cos(a), v * math.sin(a))
                body.angular_velocity = w
                last[k] = (v, w)
            before.append(body.position)
        self.space.step(self.dt)
        self.time += self.dt
        r = self.spec.radius
        for k, body in enumerate(self.bodies):
            if self.commands[k][0] == 0.0:
                continue  # turning in place sweeps nothing new
            hit = self.space.segment_query_first(before[k], body.position, r * 0.999, self._wall_filters[k])
            if hit is not None and hit.alpha > 0:  # alpha 0: touching already (a known contact)
                self._add_contact(k, getattr(hit.shape, "robot_index", None))
