"""``TurtleBotEnv``: the paper's Gazebo validation (§5.3, Algorithm 5) in pymunk, no ROS.

Each RL step (Algorithm 5), all agents decide at once from their three maps; a move becomes the
centre of the neighbouring cell, which the robot reaches with the Algorithm 4 controller while
its LDS-01 scans at 5 Hz feed its occupancy-grid mapper; all robots wait for each other (the
step ends at the first scan after the last robot arrived, or at the per-cell timeout). Then the
bridge (Algorithm 3) writes each robot's detection field into its agent-specific and
collaborative maps; agents of one network that took ``comm`` merge collaborative maps; the
grid core's own phases (:mod:`explore_viz.env.phases`) compute links, merges, transmission maps,
action masks and rewards; coverage, termination and the info dict are the grid core's own
(``finish_step``): :class:`~explore_viz.robots.core.TurtleBotCore` replaces the physical phase
only. A physical contact (robot with a wall, a box or another robot) ends the run for everyone,
as in the paper (``SimConfig.end_on_contact=False`` lets it go on: the robots in contact stop,
are counted, and the next step starts afresh); robots in contact get the grid's collision reward.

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
import os
from typing import Any, Callable

import numpy as np

from explore_viz.env.config import EnvConfig
from explore_viz.env.pz_env import ExplorationEnv
from explore_viz.errors import UserError
from explore_viz.robots.core import TurtleBotCore
from explore_viz.robots.sim_config import SimConfig
from explore_viz.robots.world import World, load_world, validate_world

__all__ = ["SimConfig", "TurtleBotCore", "TurtleBotEnv"]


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
        self.core = TurtleBotCore(c, w, grid, self.sim_config.with_realism(w.realism))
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
