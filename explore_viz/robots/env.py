"""``TurtleBotEnv``: the paper's Gazebo validation (§5.3, Algorithm 5) in pymunk, no ROS.

Each RL step (Algorithm 5), all agents decide at once from their three maps; a move becomes the
centre of the neighbouring cell, which the robot reaches with the Algorithm 4 controller while
its LDS-01 scans at 5 Hz feed its occupancy-grid mapper; all robots wait for each other (the
step ends at the first scan after the last robot arrived, or at the per-cell timeout). Then the
bridge (Algorithm 3) writes each robot's detection field into its agent-specific and
collaborative maps; agents of one network that took ``comm`` merge collaborative maps; the
grid environment's own rule kernels (:mod:`explore_viz.env.kernels`) compute links, merges,
transmission maps, action masks and rewards; coverage, termination and the info dict are the
grid core's own (``finish_step``). A physical contact (robot with a wall, a box or another
robot) ends the run for everyone, as in the paper (``SimConfig.end_on_contact=False`` lets it
go on: the robots in contact stop, are counted, and the next step starts afresh); robots in
contact get the grid's collision reward.

Differences from the grid environment, by design:
- moves into obstacles or out of the arena are not refused by the grid: the robot drives and
  the physics decides (a contact ends the run). Conflicts between robots are settled first with
  the grid's rule (onto a cell another robot ends on, or a swap: the move fails, the robot stays,
  collision reward), then paths that would touch are ordered, rotations of three or more robots
  driven in lockstep (:mod:`explore_viz.robots.motion`);
- a robot's detection comes from its own laser map, so occluded cells stay unknown and cells can
  be mis-sensed; coverage counts the true free cells known (whatever value they were given) in
  a collaborative map.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from explore_viz.env import kernels
from explore_viz.env.arena import validate_arena, validate_starts
from explore_viz.env.config import EnvConfig
from explore_viz.env.core import COLLABORATIVE, REWARD_TERMS, SPECIFIC, BatchedExplorationEnv
from explore_viz.env.grid import ACTION_DELTAS, COMM, N_ACTIONS, N_MOVES, UNKNOWN
from explore_viz.env.pz_env import ExplorationEnv
from explore_viz.errors import UserError
from explore_viz.robots.bridge import detection_update
from explore_viz.robots.controller import ControllerConfig, control
from explore_viz.robots.laser import Laser, LaserConfig
from explore_viz.robots.localization import Localizer, PoseErrors, ScanMatchConfig
from explore_viz.robots.mapper import MapperConfig, OccupancyMapper
from explore_viz.robots.motion import Lockstep, plan_moves
from explore_viz.robots.odometry import Odometry
from explore_viz.robots.robot import BurgerSpec, RobotSim
from explore_viz.robots.world import World, cell_centre, load_world, metres_to_cell, validate_world


@dataclass(frozen=True)
class SimConfig:
    """Everything physical about the TurtleBot3 world (the RL rules stay in ``EnvConfig``)."""

    dt: float = 0.04  # s per physics/control tick (25 Hz; a scan every 5 ticks)
    spec: BurgerSpec = field(default_factory=BurgerSpec)
    laser: LaserConfig = field(default_factory=LaserConfig)
    mapper: MapperConfig = field(default_factory=MapperConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    # A scan is integrated into the map once the robot moved or turned this much since the last
    # one (slam_toolbox's minimum_travel_distance / _heading, 0.5 m / 0.5 rad by default).
    min_travel_distance: float = 0.1
    min_travel_heading: float = 0.2
    start_yaw: float = 0.0  # rad, every robot's heading at reset (Table 4 gives none)
    clearance_margin: float = 0.1  # m beyond 2 radii under which two robots' paths conflict
    lockstep_margin: float = 0.01  # m beyond 2 radii a rotation driven in lockstep must keep
    end_on_contact: bool = True
    # Optional realism, off by default (a world file's "realism" turns it on, see ``with_realism``):
    # the mapper's pose from noisy wheel odometry, (translation m/√m, rotation rad/√rad).
    odometry_noise: tuple[float, float] = (0.0, 0.0)
    # "scan_matching": each robot's estimate (odometry corrected by registering each scan against
    # its own map) drives its mapper, its controller and its RL cell; "" keeps the above.
    localization: str = ""
    scan_match: ScanMatchConfig = field(default_factory=ScanMatchConfig)

    def __post_init__(self) -> None:
        if not 0 < self.dt <= 0.1:
            raise ValueError(f"dt must be in (0, 0.1] s, got {self.dt}")
        if self.localization not in ("", "scan_matching"):
            raise ValueError(f"localization must be '' or 'scan_matching', got {self.localization!r}")

    def with_realism(self, realism: dict[str, Any]) -> "SimConfig":
        """This config with a world file's ``realism`` block applied (``odometry_noise``:
        ``[translation, rotation]``, ``laser_dropout``: a share of beams, ``localization``:
        ``"scan_matching"``); {} changes nothing."""
        out = self
        if "localization" in realism:
            out = dataclasses.replace(out, localization=str(realism["localization"]))
        if "odometry_noise" in realism:
            t, r = realism["odometry_noise"]
            out = dataclasses.replace(out, odometry_noise=(float(t), float(r)))
        if "laser_dropout" in realism:
            out = dataclasses.replace(out, laser=dataclasses.replace(out.laser, dropout=float(realism["laser_dropout"])))
        return out

    @property
    def scan_every(self) -> int:
        """Ticks between two scans."""
        return max(1, int(round(1.0 / (self.laser.rate_hz * self.dt))))


class _TurtleBotCore(BatchedExplorationEnv):
    """A one-arena core whose moves are driven by physics and whose detection is sensed."""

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
                                   sim.laser.range_min, sim.spec.radius, sim.mapper.robot_filter_margin
                                   ) if sim.localization == "scan_matching" else None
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
        self.pose_errors.reset()
        self.mapper.reset()
        self.ticks = 0
        self.contact_robot = None
        self.first_contact_step = None
        self.contact_count = 0
        self.contacts = []
        self.timed_out[:] = False
        self.step_sim_time = 0.0
        self.arena[0] = grid
        self.positions[0] = np.asarray(cells, dtype=np.int64)
        self.maps[0, :, :2] = UNKNOWN
        self.step_count[0] = 0
        self.free_total[0] = int((grid == 0).sum())
        self.prev_discovered[0] = 0
        self.d_since[0] = 0
        self.d_shared[0] = 0
        self.needs_reset[0] = False
        self.inflight_valid[0] = False  # messages of the last episode never land
        self.failed_links[0] = False  # a reset is no step: no link fails
        if seed is not None:
            self._seed_env(0, seed)  # the link-failure stream (comm_loss) restarts with the episode
        self._scan(force=True)
        self._detect()  # the first detection is no step's discovery
        self._count_known()
        kernels.link_networks(self.positions[0], c.comm_pad, self.links[0], self.reach[0])
        kernels.write_transmission(self.maps[0], self.positions[0], self.positions[0], self.links[0],
                                   c.comm_pad, True)
        kernels.action_masks(self.maps[0], self.positions[0], c.use_action_mask, self.action_masks[0])

    def step(self, actions: np.ndarray):  # type: ignore[override]
        """Algorithm 5, one iteration; the grid rules (links, merges, transmission maps, masks,
        rewards) are the grid environment's own kernels."""
        c = self.config
        N = self.n_agents
        actions = np.asarray(actions)
        if actions.shape != (1, N):
            raise ValueError(f"actions must have shape {(1, N)}, got {actions.shape}")
        if actions.dtype.kind not in "iu" or (actions < 0).any() or (actions >= N_ACTIONS).any():
            raise ValueError(f"actions must be integers in [0, {N_ACTIONS - 1}]")
        if self.needs_reset.any():
            raise RuntimeError("an episode has ended: call reset()")
        act = actions[0].astype(np.int64)
        collided = self._move(act)
        discovered, discovered_free = self._detect()
        self._count_known()  # sensed maps: known cells are counted, not added up
        # From here on the step is the grid world's (kernels.communicate): links, link failures,
        # merges or messages in flight, D_shared, transmission maps, masks, rewards.
        lossy = self.draw_link_failures()
        exchange = np.zeros((1, N, N), dtype=bool)
        gain = np.zeros((1, N), dtype=np.int64)
        n_unknown = np.zeros((1, N), dtype=np.int64)
        rewards = np.zeros((1, N), dtype=np.float32)
        terms = np.zeros((len(REWARD_TERMS), 1, N), dtype=np.float64)
        pos = self.positions[0]
        self.communicate(pos.copy()[None], act[None], collided[None], discovered[None], gain, n_unknown, exchange,
                         rewards, terms, lossy, full=True)
        self._count_known()  # coverage counts true free cells known, whatever value they got
        contact = self.contact_robot is not None and self.sim_config.end_on_contact
        in_contact = np.zeros(N, dtype=bool)
        for k, _ in self.contacts:
            in_contact[k] = True
        out = self.finish_step(act[None], rewards, collided[None], discovered[None],
                               discovered_free[None], gain, exchange, terms, stop=np.array([contact]))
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
            before = sim.pose_list() if odometry else None
            sim.tick()
            if before is not None:
                increments = self.odometry.update(before, sim.pose_list())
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


class TurtleBotEnv(ExplorationEnv):
    """Four TurtleBot3 Burgers exploring a box world; the interface of ``ExplorationEnv``.

    ``TurtleBotEnv(world, config, setup=1, seed=0)``: ``world`` is a :class:`World` or a path /
    name of ``static/worlds``; ``setup`` picks the starting positions (Table 4).
    ``reset(seed, options)`` accepts ``{"setup": k}`` or ``{"starts": [(y, x), ...]}`` (cells;
    robots start at their centres); ``options["arena"]`` is ignored (the world defines it).
    Extra views: ``robot_poses``, ``scans``, ``sim_time``, ``occupancy(agent)``, ``world``,
    ``collided_robot``; infos also carry ``contact``, ``timed_out`` and ``pose``.
    ``env.scan_callback = fn`` makes every scan inside a step call ``fn()`` (5 Hz of simulated
    time): a viewer can draw the robots between two decisions.
    """

    metadata = {"render_modes": ["rgb_array"], "name": "explore_viz_turtlebot_v0", "is_parallelizable": True}

    def __init__(self, world: World | str | os.PathLike = "paper", config: EnvConfig | None = None,
                 setup: int = 1, seed: int | None = 0, sim: SimConfig | None = None,
                 render_mode: str | None = None) -> None:
        config = config or EnvConfig()
        super().__init__(config, render_mode)
        self.sim_config = sim or SimConfig()
        self.setup = setup
        self._default_seed = seed
        self.set_world(world)

    def set_world(self, world: World | str | os.PathLike) -> None:
        """Use another world (e.g. edited in the app); call ``reset`` next."""
        w = world if isinstance(world, World) else load_world(world)
        grid = validate_world(w, inflation=self.sim_config.spec.radius)
        c = self.config
        if w.grid_size != c.grid_size or abs(w.cell_size - c.cell_size) > 1e-9:
            raise UserError(f"world {w.name!r} rasterizes to {w.grid_size}x{w.grid_size} cells of "
                            f"{w.cell_size} m, the config wants {c.grid_size}x{c.grid_size} of {c.cell_size} m")
        callback = getattr(self.core, "scan_callback", None)
        self.core = _TurtleBotCore(c, w, grid, self.sim_config.with_realism(w.realism))
        self.core.scan_callback = callback
        self._done = True
        self.agents = []

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        options = options or {}
        if seed is None and not self._seeded:
            seed = self._default_seed
        starts = options.get("starts")
        if starts is None:
            setup = options.get("setup", self.setup)
            starts = self.world.start_cells(int(setup))
            if len(starts) != self.config.n_agents:
                raise UserError(f"setup {setup} of world {self.world.name!r} places {len(starts)} robots, "
                                f"the config has {self.config.n_agents} agents")
            self.setup = int(setup)
        return super().reset(seed=seed, options={"arena": self.core.grid, "starts": starts})

    def step(self, actions: dict[str, int]):
        obs, rewards, terms, truncs, infos = super().step(actions)
        info = self.core.last_info
        poses = self.core.sim.poses
        for k, a in enumerate(self.possible_agents):
            infos[a]["contact"] = bool(info["contact"][0, k])
            infos[a]["timed_out"] = bool(info["timed_out"][0, k])
            infos[a]["pose"] = tuple(float(v) for v in poses[k])
        return obs, rewards, terms, truncs, infos

    # -----------------------------------------------------------------------------------------
    # views

    @property
    def world(self) -> World:
        return self.core.world

    @property
    def scan_callback(self) -> Callable[[], None] | None:
        return self.core.scan_callback

    @scan_callback.setter
    def scan_callback(self, fn: Callable[[], None] | None) -> None:
        self.core.scan_callback = fn

    @property
    def robot_poses(self) -> dict[str, tuple[float, float, float]]:
        """agent -> ``(x, y, yaw)`` in metres / radians (REP-103)."""
        p = self.core.sim.poses.tolist()
        return {a: (p[k][0], p[k][1], p[k][2]) for k, a in enumerate(self.possible_agents)}

    @property
    def scans(self) -> dict[str, np.ndarray]:
        """agent -> latest ``float32[360]`` ranges (m; REP-117 inf / -inf), beam i at yaw + i°."""
        return {a: self.core.scans[k] for k, a in enumerate(self.possible_agents)}

    @property
    def sim_time(self) -> float:
        return float(self.core.sim.time)

    @property
    def collided_robot(self) -> str | None:
        """The first robot that touched something this episode (None: no contact yet)."""
        k = self.core.contact_robot
        return None if k is None else self.possible_agents[k]

    @property
    def first_contact_step(self) -> int | None:
        """The RL step (1-based) that had the first contact, or None."""
        return self.core.first_contact_step

    @property
    def contact_count(self) -> int:
        """Robots in contact, summed over the episode's steps (a run that goes on after contacts)."""
        return self.core.contact_count

    @property
    def mapping_poses(self) -> dict[str, tuple[float, float, float]]:
        """agent -> the pose its mapper believes (equal to ``robot_poses`` without odometry noise)."""
        p = self.core.mapping_poses().tolist()
        return {a: (p[k][0], p[k][1], p[k][2]) for k, a in enumerate(self.possible_agents)}

    @property
    def estimated_poses(self) -> dict[str, tuple[float, float, float]] | None:
        """agent -> the pose the robot believes (``mapping_poses``) where it localizes itself
        (odometry noise or scan matching); None where it goes by the true pose."""
        return self.mapping_poses if self.localizes else None

    @property
    def localizes(self) -> bool:
        """Whether robots go by a pose estimate of their own (odometry noise or scan matching)."""
        c = self.core.sim_config
        return c.localization != "" or c.odometry_noise != (0.0, 0.0)

    @property
    def pose_errors(self) -> dict[str, dict[str, float]]:
        """agent -> RMS error of its estimate (``mapping_poses``) against the truth over the
        episode's scans: ``position_m``, ``heading_deg``, and of its dead reckoning alone
        (``odometry_position_m``, ``odometry_heading_deg``)."""
        rms = self.core.pose_errors.rms()
        keys = (("position_m", 0, 0), ("heading_deg", 0, 1), ("odometry_position_m", 1, 0),
                ("odometry_heading_deg", 1, 1))
        return {a: {key: float(rms[i, j, k]) for key, i, j in keys} for k, a in enumerate(self.possible_agents)}

    def occupancy(self, agent: str) -> np.ndarray:
        """The agent's occupancy grid at the RL resolution: ``int8[n, n]``, ROS values (-1
        unknown, 0..100), row = y from the origin (so ``.ravel()`` is the ROS data order)."""
        view = self.core.occupancy(self._index[agent]).view()
        view.flags.writeable = False
        return view

    def fine_occupancy(self, agent: str) -> np.ndarray:
        """The mapper's fine grid (``sim_config.mapper.resolution`` m per cell), ROS values."""
        return self.core.mapper.fine_occupancy(self._index[agent])

    def replace_sim(self, **changes: Any) -> SimConfig:
        """A copy of the sim config with changes (use with a new ``TurtleBotEnv``)."""
        return dataclasses.replace(self.sim_config, **changes)
