"""BatchedExplorationEnv: autoreset, final state, seeding and input checks."""

from __future__ import annotations

import numpy as np
import pytest

from explore_viz.env import BatchedExplorationEnv, EnvConfig, ExplorationEnv

STAY = 8


def test_autoreset_reports_the_finished_episode_and_starts_a_new_one():
    cfg = EnvConfig(grid_size=12, n_agents=2, max_steps=3)
    env = BatchedExplorationEnv(cfg, num_envs=2, seed=5)
    env.reset(seed=5)
    stay = np.full((2, 2), STAY)
    for t in range(2):
        _, _, _, term, trunc, info = env.step(stay)
        assert not trunc.any() and "final_state" not in info
    last_state = env.state()
    _, _, rewards, term, trunc, info = env.step(stay)
    assert trunc.all() and not term.any()
    assert (info["final_state"] == last_state).all()  # staying changed nothing
    assert (info["final_steps"] == 3).all()
    assert (rewards == -1.0).all()  # case 4: r_rep only (no r_ndi, no r_bou)
    assert (env.step_count == 0).all()  # already reset


def test_without_autoreset_stepping_a_finished_env_raises():
    cfg = EnvConfig(grid_size=12, n_agents=2, max_steps=1)
    env = BatchedExplorationEnv(cfg, num_envs=1, seed=0, autoreset=False)
    env.reset(seed=0)
    env.step(np.full((1, 2), STAY))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.full((1, 2), STAY))


def test_seed_plus_index_matches_single_env():
    cfg = EnvConfig()
    env = BatchedExplorationEnv(cfg, num_envs=3)
    env.reset(seed=40)
    single = ExplorationEnv(cfg)
    single.reset(seed=42)
    assert (env.arena[2] == single.arena).all()
    assert [tuple(p) for p in env.positions[2].tolist()] == list(single.positions.values())


@pytest.mark.parametrize("actions,match", [
    (np.zeros((2, 3), dtype=int), "shape"),
    (np.full((2, 2), 10), "integers"),
    (np.full((2, 2), -1), "integers"),
    (np.full((2, 2), 1.5), "integers"),
])
def test_bad_actions(actions, match):
    env = BatchedExplorationEnv(EnvConfig(grid_size=12, n_agents=2), num_envs=2, seed=0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
