"""The runs of a lab-bench session: each one an env, a policy and its episode readouts.

Run 0 is the ordinary single-run session; compare and fork add runs 1..3 that step in lockstep
on the same arena, starts, seed and study case (run 0's); a finished run waits. Reset and edits
restart every run at step 0 with its own policy (a fork then replays from the start). Force
comm acts on the selected run ("maps of run"); All communicate and Always communicate on every
run; manual actions drive every run whose policy is manual. A fork starts as an exact copy of another run's current state
(env.state_dict / load_state_dict, the episode history and the policy object). `Runs` holds
them and the selection; the session makes their envs and policies.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
import threading
from collections.abc import Callable, Iterator
from typing import Any

from explore_viz.app.episode import Episode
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


class Runs:
    """The runs of a session and which one the per-agent panels show: `items[0]` is run 0.

    Reads like a list (`runs[0]`, `len(runs)`, `for r in runs`). Compare and fork take what they
    need from the session explicitly: its `lock`, `make_policy(spec)`, `fork_env()` (a fresh env
    of the session's world and config, or UserError where forks are not possible),
    `restart(policy)` (every run back to step 0 with run 0 on `policy`) and `changed(arena)`
    (what the view shows changed; `arena`: the scene's arenas too).
    """

    def __init__(self, first: Run, lock: threading.RLock, make_policy: Callable[[str], Any],
                 fork_env: Callable[[], Any], restart: Callable[[Any], None],
                 changed: Callable[[bool], None]) -> None:
        self.items: list[Run] = [first]
        self.selected = 0
        self.lock = lock
        self.make_policy, self.fork_env, self.restart, self.changed = make_policy, fork_env, restart, changed

    def __getitem__(self, i: Any) -> Any:
        return self.items[i]

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self) -> Iterator[Run]:
        return iter(self.items)

    @property
    def chosen(self) -> Run:
        """The selected run (the last one when the selection is gone)."""
        return self.items[min(self.selected, len(self.items) - 1)]

    def compare(self, specs: list[str]) -> None:
        """Run 2-4 policies side by side from step 0 on this arena and starts; run 0 takes the
        first. Every policy is loaded first: one that cannot load changes nothing."""
        specs = [str(p).strip() for p in specs if str(p).strip()]
        if not 2 <= len(specs) <= MAX_RUNS:
            raise UserError(f"compare needs 2 to {MAX_RUNS} policies, got {len(specs)}")
        with self.lock:
            policies = [self.make_policy(p) for p in specs]
            names: list[str] = []
            for p in specs:
                names.append(run_name(p, names))
            first = self.items[0]
            self.items = [Run(n, p, pol, first.env, {}, first.episode) for n, p, pol in zip(names, specs, policies)]
            self.selected = 0
            self.restart(policies[0])

    def fork(self, source: int | None = None, policy: str | None = None) -> int:
        """A new run beside the others in exactly run `source`'s current state (default: the
        selected run), stepping with `policy` (default: the same). Returns its index."""
        with self.lock:
            src_index = self.selected if source is None else int(source)
            if not 0 <= src_index < len(self.items):
                raise UserError(f"there is no run {src_index} to fork")
            if len(self.items) >= MAX_RUNS:
                raise UserError(f"at most {MAX_RUNS} runs side by side: close the others first")
            env = self.fork_env()
            src = self.items[src_index]
            if src.episode.done:
                raise UserError(f"{src.name} has finished: fork it before its last step")
            spec = src.policy_spec if policy in (None, "") else str(policy)
            new_policy = None if spec == src.policy_spec else self.make_policy(spec)
            name = run_name(f"{src.name} fork@{src.env.step_count}"
                            + ("" if spec == src.policy_spec else f" {Path(spec).name or spec}"),
                            [r.name for r in self.items])
            self.items.append(forked(src, env, name, spec, new_policy))
            self.selected = len(self.items) - 1
            self.changed(True)  # the scene grows a copy of the arena
            return self.selected

    def single_run(self) -> None:
        """Back to run 0 alone (the others are dropped; run 0 goes on where it is)."""
        with self.lock:
            self.items = self.items[:1]
            self.selected = 0
            self.changed(True)

    def select(self, index: Any) -> None:
        """Whose agents the per-agent panels show."""
        with self.lock:
            i = int(index)
            if not 0 <= i < len(self.items):
                raise UserError(f"there is no run {index}")
            self.selected = i
            self.changed(False)
