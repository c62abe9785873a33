"""The Settings half of the live `Session` (a mixin): team size, grid size and the two ranges.

A change is checked whole before anything moves: the values (settings.py's ranges; a range a
whole number of cells), then every run's policy loaded at the new configuration (a policy
trained for another size says so, as `learn.policy.load_policy` words it). Only then does the
session take the configuration and start a new episode on the seed's arena of that size, starts
drawn from the seed as for "New random arena".
"""

from __future__ import annotations

import dataclasses
from typing import Any

from explore_viz.app.policies import make_policy
from explore_viz.app.settings import (AGENTS_RANGE, GRID_RANGE, app_max_steps, checked_range_m,
                                      checked_whole)
from explore_viz.app.snapshot import WORLD_GRID
from explore_viz.env.grid import STAY
from explore_viz.errors import UserError


@dataclasses.dataclass(frozen=True)
class TeamSettings:
    """What the Settings folder sets (None: keep the current value)."""

    n_agents: Any = None
    grid_size: Any = None
    comm_range: Any = None  # metres
    detection_range: Any = None  # metres


def team_config(cfg: Any, team: TeamSettings) -> Any:
    """`cfg` (an EnvConfig) with `team`'s values, checked against the Settings' ranges, or
    UserError saying why not."""
    n_agents = cfg.n_agents if team.n_agents is None else checked_whole(team.n_agents, "agents", *AGENTS_RANGE)
    grid = cfg.grid_size if team.grid_size is None else checked_whole(team.grid_size, "grid size", *GRID_RANGE)
    comm = cfg.comm_range if team.comm_range is None else team.comm_range
    det = cfg.detection_range if team.detection_range is None else team.detection_range
    comm = checked_range_m(comm, cfg.cell_size, grid, "comm range (m)")
    det = checked_range_m(det, cfg.cell_size, grid, "detection range (m)")
    try:  # EnvConfig's own checks (e.g. the agents fit the arena)
        return dataclasses.replace(cfg, n_agents=n_agents, grid_size=grid, comm_range=comm,
                                   detection_range=det, max_steps=app_max_steps(grid, n_agents))
    except ValueError as err:
        raise UserError(str(err)) from err


class TeamControl:
    """`set_team`. The host provides `lock`, `world`, `config`, `runs`, `seed`, `agents`,
    `manual_actions`, `selected`, `playing`, `recording`, `starts`, `make_env()`,
    `reset_env(env, options)` and `env_starts()`."""

    def set_team(self, team: TeamSettings) -> bool:
        """Take `team`'s configuration and start a new episode on the seed's arena of that size.
        False when it is the configuration already running (nothing restarts)."""
        with self.lock:
            if self.world != WORLD_GRID:
                raise UserError("agents, grid size and ranges apply to the grid world: switch World to grid")
            config = team_config(self.config, team)
            if config == self.config:
                return False
            policies = [make_policy(r.policy_spec, config, self.seed) for r in self.runs]  # says why not
            if self.recording.active:
                self.recording.stop()  # a recording keeps one team and arena: it ends here, exportable
            old = (self.config, self.agents, self.manual_actions, [r.policy for r in self.runs])
            self.config, self.agents = config, list(config.agent_names)
            self.manual_actions = {a: STAY for a in self.agents}
            for run, policy in zip(self.runs, policies):
                run.policy = policy
                run.forced.clear()
            try:
                self.playing = False
                self.reset_env(self.make_env(), options={})
            except (UserError, ValueError) as err:  # put everything back
                self.config, self.agents, self.manual_actions = old[:3]
                for run, policy in zip(self.runs, old[3]):
                    run.policy = policy
                raise UserError(str(err)) from err
            self.starts = self.env_starts()
            return True
