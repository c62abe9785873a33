"""``TurtleBotCore``: the batched core (one arena) of the TurtleBot3 world. Its physical phase is
Algorithm 5's: robots driven to the centres of their target cells by the Algorithm 4 controller in
pymunk, scans at 5 Hz into each robot's occupancy-grid mapper, detection through the bridge
(Algorithm 3). The rest of a step is the grid core's own (:mod:`explore_viz.env.phases`).
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from explore_viz.env.arena import validate_arena, validate_starts
from explore_viz.env.config import EnvConfig
from explore_viz.env.core import COLLABORATIVE, SPECIFIC, BatchedExplorationEnv
from explore_viz.env.grid import ACTION_DELTAS, N_MOVES, UNKNOWN
from explore_viz.robots.bridge import detection_update
from explore_viz.robots.controller import control
from explore_viz.robots.laser import Laser
from explore_viz.robots.localization import Localizer, PoseErrors
from explore_viz.robots.loop_closure import LoopCloser
from explore_viz.robots.mapper import OccupancyMapper
from explore_viz.robots.motion import Lockstep, plan_moves
from explore_viz.robots.odometry import Odometry
from explore_viz.robots.robot import RobotSim
from explore_viz.robots.sim_config import SimConfig
from explore_viz.robots.world import World, cell_centre, metres_to_cell


class TurtleBotCore(BatchedExplorationEnv):
    """A one-arena core whose moves are driven by physics and whose detection is sensed: it
    replaces the grid core's physical phase (``move_and_detect``) and inherits the rest."""

    full_transmission = True  # a robot's cell may change by more than one

    def __init__(self, config: EnvConfig, world: World, grid: np.ndarray, sim: SimConfig) -> None:
        super().__init__(config, num_envs=1, autoreset=False)
        self.world, self.grid, self.sim_config = world, grid, sim
        N = config.n_agents
        self.sim = RobotSim(world, N, sim.spec, sim.dt)
        self.laser = Laser(sim.laser, world.segments(), sim.spec.radius)
        self.mapper = OccupancyMapper(sim.mapper, N, world.size, world.cell_size,
                                      sim.laser.range_max, sim.spec.radius)
        self.odometry = Odometry(N, *sim.odometry_noise)
        self.localizer = Localizer(sim.scan_match, N, world.size, sim.laser.beam_angles, sim.laser.mount_x,
                                   sim.laser.range_min, sim.spec.radius, sim.mapper.robot_filter_margin,
                                   sim.odometry_noise) if sim.localization == "scan_matching" else None
        self.loop_closer = LoopCloser(self.localizer, sim.odometry_noise
                                      ) if self.localizer is not None and sim.scan_match.loop_closure else None
        self.pose_errors = PoseErrors(N)
        self.scans = np.full((N, sim.laser.n_beams), np.inf, dtype=np.float32)
        self.ticks = 0
        self._last_integrated = np.zeros((N, 3))
        self._occupancy: np.ndarray | None = None
        self.contact_robot: int | None = None  # the first robot in contact this episode
        self.first_contact_step: int | None = None
        self.contact_count = 0  # robots in contact, summed over steps
        self.contacts: list[tuple[int, int | None]] = []
        self.timed_out = np.zeros(N, dtype=bool)
        self.step_sim_time = 0.0
        # Called after every scan inside a step (5 Hz of simulated time) with no arguments, e.g.
        # to animate the robots between two RL steps; read poses/scans from the env meanwhile.
        self.scan_callback: Callable[[], None] | None = None

    # ---------------------------------------------------------------------------------------
    # sensing

    def mapping_poses(self) -> np.ndarray:
        """The poses each robot's mapper believes: its scan-matched estimate (localization on),
        its odometry (when noisy), else the true ones."""
        if self.localizer is not None:
            return self.localizer.poses
        return self.odometry.poses if self.sim_config.odometry_noise != (0.0, 0.0) else self.sim.poses

    def control_poses(self) -> list[tuple[float, float, float]]:
        """The poses the controllers and RL cells go by: the estimates with localization on
        (a bad one can drive a robot into a box), else the true ones."""
        return self.localizer.poses.tolist() if self.localizer is not None else self.sim.pose_list()

    def _scan(self, force: bool = False) -> None:
        truth = self.sim.poses
        self.scans = self.laser.scan(truth)
        if self.localizer is not None and not force:
            self.localizer.correct(self.scans)
        poses = self.mapping_poses()
        self.pose_errors.add(truth, poses, self.odometry.poses)
        moved = np.hypot(*(poses[:, :2] - self._last_integrated[:, :2]).T)
        turned = np.abs((poses[:, 2] - self._last_integrated[:, 2] + math.pi) % (2 * math.pi) - math.pi)
        c = self.sim_config
        which = np.arange(len(poses)) if force else np.flatnonzero(
            (moved >= c.min_travel_distance) | (turned >= c.min_travel_heading))
        if len(which):
            self.mapper.integrate(self.laser.origins(poses[which]), c.laser.beam_angles, self.scans[which],
                                  c.laser.range_min, which=which, all_poses=poses)
            self._last_integrated[which] = poses[which]
            self._occupancy = None
            if self.localizer is not None:
                self.localizer.add_scans(which, self.scans)
            if self.loop_closer is not None:
                for k in self.loop_closer.add_keyframes(which, self.scans, self.sim.time):
                    self.rebuild_map(k)

    def rebuild_map(self, k: int) -> None:
        """After a loop closure moved robot k's keyframes: its occupancy map re-integrated from
        them, and the cells its RL maps already know rewritten from it (the detections were
        drawn from the map before; coverage is unchanged, only values move)."""
        c = self.sim_config
        self.mapper.reset_robot(k)
        for pose, ranges, everyone in self.loop_closer.history(k):
            self.mapper.integrate(self.laser.origins(pose[None]), c.laser.beam_angles, ranges[None],
                                  c.laser.range_min, which=np.array([k]), all_poses=everyone)
        self._last_integrated[k] = self.localizer.poses[k]
        self._occupancy = None
        pos = self.positions[0]
        _, values, known = detection_update(self.occupancy(k), tuple(pos[k]), self.n, np.delete(pos, k, axis=0))
        for m in (self.maps[0, k, COLLABORATIVE], self.maps[0, k, SPECIFIC]):
            rewrite = known & (m != UNKNOWN)
            m[rewrite] = values[rewrite]

    def occupancy(self, k: int) -> np.ndarray:
        """Robot k's occupancy grid at the RL resolution (ROS values), cached until the next scan."""
        if self._occupancy is None:
            self._occupancy = np.stack([self.mapper.occupancy(j) for j in range(self.n_agents)])
        return self._occupancy[k]

    # ---------------------------------------------------------------------------------------
    # the overridden rules

    def reset_env(self, b: int, arena: np.ndarray | None = None, starts: Sequence[Any] | None = None,
                  seed: int | None = None) -> None:
        c = self.config
        if starts is None:
            raise ValueError("the TurtleBot3 world needs starts (a setup or options['starts'])")
        grid = validate_arena(self.grid, c.grid_size, c.n_agents)
        cells = validate_starts(grid, starts, c.n_agents)
        l = self.world.cell_size
        self.sim.reset([(*cell_centre(cell, l), self.sim_config.start_yaw) for cell in cells])
        self.laser.reset(np.random.default_rng(seed))
        self.odometry.reset(self.sim.poses, np.random.default_rng(None if seed is None else [seed, 1]))
        if self.localizer is not None:
            self.localizer.reset(self.sim.poses)
        if self.loop_closer is not None:
            self.loop_closer.reset()
        self.pose_errors.reset()
        self.mapper.reset()
        self.ticks = 0
        self.contact_robot = None
        self.first_contact_step = None
        self.contact_count = 0
        self.contacts = []
        self.timed_out[:] = False
        self.step_sim_time = 0.0
        self.place(0, grid, cells)
        if seed is not None:
            self._seed_env(0, seed)  # the link-failure stream (comm_loss) restarts with the episode
        self._scan(force=True)
        self._detect()  # the first detection is no step's discovery
        self._count_known()
        self.draw_first_views(0)

    # ---------------------------------------------------------------------------------------
    # the phases of a step that differ from the grid world's (the rest is the grid core's own)

    def move_and_detect(self) -> None:
        """Algorithm 5's physical half: the robots drive to their cells (the physics decides), then
        each robot's own map gives its detection (Algorithm 3)."""
        out = self.step_arrays
        out.old_positions[0] = self.positions[0]
        out.collided[0] = self._move(out.actions[0].copy())
        out.discovered[0], out.discovered_free[0] = self._detect()
        self._count_known()  # sensed maps: known cells are counted, not added up

    def communicate(self) -> None:
        super().communicate()
        self._count_known()  # coverage counts true free cells known, whatever value they got

    def stopped(self) -> np.ndarray | None:
        """A contact ends the run for everyone (unless ``SimConfig.end_on_contact`` is off)."""
        return np.array([self.contact_robot is not None and self.sim_config.end_on_contact])

    def step(self, actions: np.ndarray):  # type: ignore[override]
        """Algorithm 5, one iteration: the grid core's step with this world's physical phase; the
        info adds ``contact``, ``timed_out``, ``sim_time`` and ``step_sim_time``."""
        out = super().step(actions)
        in_contact = np.zeros(self.n_agents, dtype=bool)
        for k, _ in self.contacts:
            in_contact[k] = True
        out[-1].update({"contact": in_contact[None], "timed_out": self.timed_out[None].copy(),
                        "sim_time": self.sim.time, "step_sim_time": self.step_sim_time})
        return out

    def _move(self, act: np.ndarray) -> np.ndarray:
        """Drive every moving robot to the centre of its target cell (Algorithm 4), together
        (ordered where paths conflict, rotations in lockstep: :mod:`explore_viz.robots.motion`),
        until each arrived (or timed out) and a scan was taken; ``collided bool[N]``: failed moves
        and robots in contact."""
        c = self.sim_config
        n, l = self.n, self.world.cell_size
        N = self.n_agents
        sim = self.sim
        if not c.end_on_contact:
            sim.contacts = []  # this step's contacts (a run that goes on after one starts afresh)
        clearance = 2 * c.spec.radius + c.clearance_margin
        plan = plan_moves(self.positions[0], act, n, l, clearance, 2 * c.spec.radius + c.lockstep_margin)
        failed, waits = plan.failed, plan.waits
        target = self.positions[0] + ACTION_DELTAS[act]  # (y, x); may lie outside: the wall decides
        goal_list = ((target[:, ::-1] + 0.5) * l).tolist()  # (x, y) metres
        moving = ((act < N_MOVES) & ~failed).tolist()
        waiting = [bool(waits[k]) for k in range(N)]
        group_of = {k: g for g in plan.groups for k in g}
        lockstep = {tuple(g): Lockstep(g, self.control_poses(), goal_list) for g in plan.groups}
        any_moving = any(moving)
        localizer = self.localizer
        odometry = c.odometry_noise != (0.0, 0.0) or localizer is not None
        self.timed_out[:] = False
        start_time = sim.time
        timeout_ticks = int(math.ceil(c.controller.timeout / c.dt))
        ticks = 0
        started = [0] * N
        # the true poses before a tick are those after the last one (nothing else moves a body here)
        last_poses = sim.pose_list() if odometry else None
        while True:
            if any_moving:
                poses = self.control_poses()
                for k in range(N):
                    if not moving[k]:
                        continue
                    if waiting[k]:
                        if any(moving[m] for m in waits[k]):
                            continue
                        waiting[k] = False
                        started[k] = ticks
                    x, y, yaw = poses[k]
                    if k in group_of:
                        v, w, arrived = lockstep[tuple(group_of[k])].command(k, x, y, yaw, ticks, c.controller)
                    else:
                        v, w, arrived = control(x, y, yaw, goal_list[k][0], goal_list[k][1], c.controller)
                    sim.set_command(k, v, w)
                    if arrived or ticks - started[k] >= timeout_ticks:
                        if not arrived:
                            self.timed_out[k] = True
                            sim.set_command(k, 0.0, 0.0)
                        moving[k] = False
                any_moving = any(moving)
            sim.tick()
            if last_poses is not None:
                poses_now = sim.pose_list()
                increments = self.odometry.update(last_poses, poses_now)
                last_poses = poses_now
                if localizer is not None:
                    localizer.predict(increments)
            ticks += 1
            self.ticks += 1
            if self.ticks % c.scan_every == 0:
                self._scan()
                if self.scan_callback is not None:
                    self.scan_callback()
                if not any_moving:
                    break  # all robots arrived and the map holds a scan from where they stand
            if sim.contacts:
                if c.end_on_contact:
                    sim.stop()
                    break
                for k, _ in sim.contacts:  # going on: a robot that touched something stops there
                    if moving[k]:
                        moving[k] = False
                        sim.set_command(k, 0.0, 0.0)
                any_moving = any(moving)
        self.step_sim_time = sim.time - start_time
        if not c.end_on_contact:
            sim.record_touching()  # still against it at the step's end: in contact this step too
        self.positions[0] = [metres_to_cell(p[:2], l, n) for p in self.control_poses()]
        collided = failed.copy()
        for k, _ in sim.contacts:
            collided[k] = True
            if self.contact_robot is None:
                self.contact_robot = k
                self.first_contact_step = int(self.step_count[0]) + 1
        self.contacts = list(sim.contacts)
        self.contact_count += len({k for k, _ in sim.contacts})
        return collided

    def _detect(self) -> tuple[np.ndarray, np.ndarray]:
        """Algorithm 3 for every robot; ``(discovered, discovered_free) int[N]`` new to M_co."""
        N = self.n_agents
        pad = self.config.detection_pad
        pos = self.positions[0]
        maps = self.maps[0]
        truth_free = self.arena[0] == 0
        discovered = np.zeros(N, dtype=np.int64)
        discovered_free = np.zeros(N, dtype=np.int64)
        for k in range(N):
            others = np.delete(pos, k, axis=0)
            win, values, known = detection_update(self.occupancy(k), tuple(pos[k]), pad, others)
            co = maps[k, COLLABORATIVE][win]
            new = known & (co == UNKNOWN)
            discovered[k] = int(new.sum())
            discovered_free[k] = int((new & truth_free[win]).sum())
            co[known] = values[known]  # views: written in place
            sp = maps[k, SPECIFIC][win]
            sp[known] = values[known]
        return discovered, discovered_free

    def _count_known(self) -> None:
        co = self.maps[0, :, COLLABORATIVE] != UNKNOWN
        self.known[0] = co.sum(axis=(1, 2))
        self.known_free[0] = (co & (self.arena[0] == 0)).sum(axis=(1, 2))
