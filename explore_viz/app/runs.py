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
from explore_viz.app.policies import make_policy
from explore_viz.app.snapshot import WORLD_GRID
from explore_viz.errors import UserError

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


class RunsControl:
    """The compare / fork half of the live `Session` (a mixin): `Session` inherits it. The
    host provides `lock`, `runs`, `selected`, `config`, `seed`, `world`, `episode`,
    `step_version`, `arena_version`, `make_env()` and `replay(policy)`."""

    # ----- compare and fork -----
    def compare(self, specs: list[str]) -> None:
        """Run 2-4 policies side by side from step 0 on this arena and starts; run 0 takes the
        first. Every policy is loaded first: one that cannot load changes nothing."""
        specs = [str(p).strip() for p in specs if str(p).strip()]
        if not 2 <= len(specs) <= MAX_RUNS:
            raise UserError(f"compare needs 2 to {MAX_RUNS} policies, got {len(specs)}")
        with self.lock:
            policies = [make_policy(p, self.config, self.seed) for p in specs]
            names: list[str] = []
            for p in specs:
                names.append(run_name(p, names))
            env0 = self.runs[0].env
            self.runs = [Run(n, p, pol, env0, {}, self.episode) for n, p, pol in zip(names, specs, policies)]
            self.selected = 0
            self.replay(policies[0])

    def fork(self, source: int | None = None, policy: str | None = None) -> int:
        """A new run beside the others in exactly run `source`'s current state (default: the
        selected run), stepping with `policy` (default: the same). Returns its index."""
        with self.lock:
            src_index = self.selected if source is None else int(source)
            if not 0 <= src_index < len(self.runs):
                raise UserError(f"there is no run {src_index} to fork")
            if len(self.runs) >= MAX_RUNS:
                raise UserError(f"at most {MAX_RUNS} runs side by side: close the others first")
            if self.world != WORLD_GRID:
                raise UserError("forks copy the grid world's state; switch World to grid")
            src = self.runs[src_index]
            if src.episode.done:
                raise UserError(f"{src.name} has finished: fork it before its last step")
            spec = src.policy_spec if policy in (None, "") else str(policy)
            new_policy = None if spec == src.policy_spec else make_policy(spec, self.config, self.seed)
            name = run_name(f"{src.name} fork@{src.env.step_count}"
                            + ("" if spec == src.policy_spec else f" {Path(spec).name or spec}"),
                            [r.name for r in self.runs])
            self.runs.append(forked(src, self.make_env(), name, spec, new_policy))
            self.selected = len(self.runs) - 1
            self.step_version += 1
            self.arena_version += 1  # the scene grows a copy of the arena
            return self.selected

    def single_run(self) -> None:
        """Back to run 0 alone (the others are dropped; run 0 goes on where it is)."""
        with self.lock:
            self.runs = self.runs[:1]
            self.selected = 0
            self.arena_version += 1
            self.step_version += 1

    def select_run(self, index: Any) -> None:
        with self.lock:
            i = int(index)
            if not 0 <= i < len(self.runs):
                raise UserError(f"there is no run {index}")
            self.selected = i
            self.step_version += 1
