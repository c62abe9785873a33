"""The Settings of the live `Session` (`Session.set_team`): team size, grid size and the two ranges.

A change is checked whole before anything moves: the values (settings.py's ranges; a range a
whole number of cells), then every run's policy loaded at the new configuration (a policy
trained for another size says so, as `learn.policy.load_policy` words it). Only then does the
session take the configuration and start a new episode on the seed's arena of that size, starts
drawn from the seed as for "New random arena".
"""

from __future__ import annotations

import dataclasses
from typing import Any

from explore_viz.app.settings import (AGENTS_RANGE, GRID_RANGE, app_max_steps, checked_range_m,
                                      checked_whole)
from explore_viz.env import EnvConfig
from explore_viz.env.config import check_study_case
from explore_viz.errors import UserError


@dataclasses.dataclass(frozen=True)
class TeamSettings:
    """What the Settings folder sets (None: keep the current value)."""

    n_agents: Any = None
    grid_size: Any = None
    comm_range: Any = None  # metres
    detection_range: Any = None  # metres


SETTINGS_LABELS = {"n_agents": "agents", "grid_size": "grid size", "comm_range": "comm range (m)",
                   "detection_range": "detection range (m)"}  # the Settings folder's names
FLAG_LABELS = {"n_agents": "--agents", "grid_size": "--grid-size", "comm_range": "--comm-range",
               "detection_range": "--detection-range"}  # serve's flags


def team_config(cfg: Any, team: TeamSettings, labels: dict[str, str] = SETTINGS_LABELS) -> Any:
    """`cfg` (an EnvConfig) with `team`'s values, checked against the Settings' ranges, or
    UserError saying why not, naming each value by `labels` (the Settings' names, or FLAG_LABELS)."""
    n_agents = cfg.n_agents if team.n_agents is None else checked_whole(team.n_agents, labels["n_agents"], *AGENTS_RANGE)
    grid = cfg.grid_size if team.grid_size is None else checked_whole(team.grid_size, labels["grid_size"], *GRID_RANGE)
    comm = cfg.comm_range if team.comm_range is None else team.comm_range
    det = cfg.detection_range if team.detection_range is None else team.detection_range
    comm = checked_range_m(comm, cfg.cell_size, grid, labels["comm_range"])
    det = checked_range_m(det, cfg.cell_size, grid, labels["detection_range"])
    try:  # EnvConfig's own checks (e.g. the agents fit the arena)
        return dataclasses.replace(cfg, n_agents=n_agents, grid_size=grid, comm_range=comm,
                                   detection_range=det, max_steps=app_max_steps(grid, n_agents))
    except ValueError as err:
        raise UserError(str(err)) from err


def first_config(n_agents: int, grid_size: int, study_case: int | None, comm_range: float | None,
                 detection_range: float | None) -> EnvConfig:
    """A session's configuration before its policy is known (study case None: 4): any size
    EnvConfig takes (the Settings folder and serve's flags keep to settings' ranges), or UserError."""
    if study_case is not None:
        check_study_case(study_case)
    ranges = {k: v for k, v in (("comm_range", comm_range), ("detection_range", detection_range)) if v is not None}
    try:
        return EnvConfig(grid_size=grid_size, n_agents=n_agents, study_case=study_case or 4,
                         max_steps=app_max_steps(grid_size, n_agents), **ranges)
    except ValueError as err:
        raise UserError(str(err)) from err
