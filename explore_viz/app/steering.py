"""What a person overrides in the policies' actions: Always communicate, Force comm (the selected
run's agents, at the next step) and the actions of a 'manual' policy.

`Steering` holds that state for the session's team; the session's `lock` guards it and its
`runs` (runs.Runs) hold each run's forced agents.
"""

from __future__ import annotations

import threading
from typing import Any

from explore_viz.app.runs import Run, Runs
from explore_viz.env.grid import COMM, N_ACTIONS, STAY
from explore_viz.errors import UserError


class Steering:
    """Always communicate, Force comm and manual actions (`agents`: the team's names)."""

    def __init__(self, lock: threading.RLock, runs: Runs, agents: list[str]) -> None:
        self.lock = lock
        self.runs = runs
        self.always_comm = False
        self.agents = list(agents)
        self.manual_actions: dict[str, int] = {a: STAY for a in self.agents}

    def new_team(self, agents: list[str], manual_actions: dict[str, int] | None = None) -> None:
        """Another team: its manual actions (default: every agent stays)."""
        self.agents = list(agents)
        self.manual_actions = {a: STAY for a in self.agents} if manual_actions is None else manual_actions

    def check_agent(self, agent: str) -> None:
        if agent not in self.agents:
            raise UserError(f"unknown agent {agent!r}")

    def force_comm(self, agent: str) -> None:
        """`agent` of the selected run takes comm at the next step."""
        with self.lock:
            self.check_agent(agent)
            self.runs.chosen.forced.add(agent)

    def set_always_comm(self, on: bool) -> None:
        with self.lock:
            self.always_comm = bool(on)

    def set_manual_action(self, agent: str, action: Any) -> None:
        with self.lock:
            self.check_agent(agent)
            if not 0 <= int(action) < N_ACTIONS:
                raise UserError(f"action {action} is not in 0..{N_ACTIONS - 1}")
            self.manual_actions[agent] = int(action)

    def actions(self, run: Run) -> dict[str, int]:
        """`run`'s joint action: its policy's (the manual actions without one), comm where forced."""
        if run.policy is None:
            actions = dict(self.manual_actions)
        else:
            obs = {a: run.obs[a] for a in self.agents if a in run.obs}
            actions = {a: int(v) for a, v in run.policy.act(obs).items()}
        for a in self.agents:
            if self.always_comm or a in run.forced:
                actions[a] = int(COMM)
        return actions
