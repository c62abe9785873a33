"""Compile, at start-up, the numba kernels a session's first Play will call, so Play answers at
once. The kernels are cached on disk (cache=True): the first launch compiles them (a minute or
more on a busy 2-core machine, see docs/app-settings.md), every later one loads them.

numba compiles per argument types, not sizes: a throwaway env of the session's configuration,
stepped through every action (moves, stay, comm: the merge kernels), and each policy's `act` on
its observations compile what the live session then reuses. The session is never touched.
"""

from __future__ import annotations

import time
from typing import Any

from explore_viz.app.policies import MANUAL, make_policy
from explore_viz.env.grid import N_ACTIONS
from explore_viz.errors import UserError

WARM_STEPS = N_ACTIONS + 2  # every action once, then the policy's own choices
BASELINES = ("frontier", "coordinated", "random")  # the dropdown's first picks


def warm_up(config: Any, policy_specs: list[str], seed: int = 0) -> float:
    """Run every kernel the session's env and `policy_specs` (and the baselines) use once, on
    throwaway copies; returns the seconds it took. A policy that cannot load is skipped (the
    session reports it when it is chosen)."""
    from explore_viz.env import ExplorationEnv

    t0 = time.perf_counter()
    specs = list(dict.fromkeys([*policy_specs, *BASELINES]))
    for spec in specs:
        if spec == MANUAL:
            continue
        try:
            policy = make_policy(spec, config, seed)
        except UserError:
            continue
        env = ExplorationEnv(config)
        obs, _ = env.reset(seed=seed)
        policy.reset()
        for k in range(WARM_STEPS):
            actions = policy.act(obs)
            if k < N_ACTIONS:  # every action, all agents at once (comm: every agent in range merges)
                actions = {a: k for a in actions}
            obs, *_ = env.step(actions)
    return time.perf_counter() - t0
