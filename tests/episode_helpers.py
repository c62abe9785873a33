"""Whole episodes of a policy in the batched env, for the tests that check where a policy gets.

Imported as `episode_helpers` (pytest puts tests/ on sys.path: the folder has no __init__.py).
"""

from __future__ import annotations

import numpy as np

from explore_viz.env import BatchedExplorationEnv, EnvConfig


def targets_reached(spec: str, config: EnvConfig, seeds: list[int]) -> np.ndarray:
    """Whether each episode (one env slot per arena seed) reached the coverage target before
    `config.max_steps`, with the policy `spec` loaded at seed 0."""
    from explore_viz.learn.policy import load_policy

    env = BatchedExplorationEnv(config, num_envs=len(seeds), autoreset=False)
    env.reset(seed=seeds)
    policy = load_policy(spec, config, seed=0)
    reached, live = np.zeros(len(seeds), dtype=bool), np.ones(len(seeds), dtype=bool)
    while live.any():
        _, _, _, term, trunc, _ = env.step(policy.act_batch(env.maps, env.action_masks))
        reached |= term & live
        live &= ~(term | trunc)
        for b in np.flatnonzero(term | trunc):
            env.reset_env(int(b), seed=0)  # keeps the batch stepping; no longer counted
    return reached
