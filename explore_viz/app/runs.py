"""The runs of a lab-bench session: each one an env, a policy and its episode readouts.

Run 0 is the ordinary single-run session; compare and fork add runs 1..3 that step in lockstep
on the same arena and starts. A fork starts as an exact copy of another run's current state
(env.state_dict / load_state_dict, the episode history and the policy object).
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

from explore_viz.app.episode import Episode

MAX_RUNS = 4


@dataclasses.dataclass
class Run:
    """One run: what it steps (env, policy) and what it has shown so far (episode)."""

    name: str
    policy_spec: str
    policy: Any  # a learn.policy Policy, or None for manual
    env: Any
    obs: dict
    episode: Episode
    forced: set[str] = dataclasses.field(default_factory=set)  # agents taking comm next step


def run_name(spec: str, taken: list[str]) -> str:
    """A short unique label for a run of policy `spec` ("case4", "frontier", "random 2")."""
    base = Path(spec).name or spec
    name, k = base, 2
    while name in taken:
        name, k = f"{base} {k}", k + 1
    return name


def forked(src: Run, env: Any, name: str, policy_spec: str, policy: Any) -> Run:
    """A new run in exactly `src`'s current state, stepping `env` (a fresh env of the same
    config). With the same policy the policy object is copied too (its RNG and memory), so
    the fork steps as the original would; another policy starts from its reset."""
    env.load_state_dict(copy.deepcopy(src.env.state_dict()))
    if policy_spec == src.policy_spec:
        policy = copy.deepcopy(src.policy)
    elif policy is not None:
        policy.reset()
    return Run(name=name, policy_spec=policy_spec, policy=policy, env=env, obs=copy.deepcopy(src.obs),
               episode=copy.deepcopy(src.episode))
