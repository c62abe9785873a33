"""``explore-viz bench env``: agent-steps per second, single env and batched, against pursuit_v5."""

from __future__ import annotations

import time

import numpy as np

from explore_viz.env.config import EnvConfig
from explore_viz.env.core import BatchedExplorationEnv
from explore_viz.env.grid import random_actions
from explore_viz.env.pz_env import ExplorationEnv


def single_env_rate(config: EnvConfig, seconds: float = 3.0, seed: int = 0) -> float:
    """Agent-steps/s of the PettingZoo env under random masked actions, observations built."""
    env = ExplorationEnv(config)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    agents = env.possible_agents
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if not env.agents:
            obs, _ = env.reset()
        masks = np.stack([obs[a]["action_mask"] for a in agents])
        actions = random_actions(masks, rng).tolist()
        obs, *_ = env.step(dict(zip(agents, actions)))
        steps += 1
    return steps * config.n_agents / (time.perf_counter() - t0)


def batched_rate(config: EnvConfig, num_envs: int, seconds: float = 2.0, seed: int = 0) -> float:
    env = BatchedExplorationEnv(config, num_envs=num_envs, seed=seed)
    rng = np.random.default_rng(seed)
    _, masks = env.reset(seed=seed)
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, masks, *_ = env.step(random_actions(masks, rng))
        steps += 1
    return steps * num_envs * config.n_agents / (time.perf_counter() - t0)


def pursuit_rate(seconds: float = 3.0, seed: int = 0) -> float | None:
    """PettingZoo's SISL pursuit_v5 under random actions (the reference grid env)."""
    try:
        from pettingzoo.sisl import pursuit_v5
    except Exception:  # pygame or the sisl extra missing
        return None
    env = pursuit_v5.parallel_env()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    agent_steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if not env.agents:
            env.reset()
        actions = {a: int(rng.integers(env.action_space(a).n)) for a in env.agents}
        agent_steps += len(actions)
        env.step(actions)
    env.close()
    return agent_steps / (time.perf_counter() - t0)


def bench_env(seconds: float = 3.0, batch_sizes: tuple[int, ...] = (1, 16, 64, 256, 1024)) -> dict:
    config = EnvConfig()
    ExplorationEnv(config).reset(seed=0)  # compile the kernels outside the timed loops
    results: dict = {"config": "paper defaults (50x50, 4 agents, case 4)"}
    results["single_env_agent_steps_per_s"] = single = single_env_rate(config, seconds)
    print(f"ExplorationEnv (PettingZoo parallel, 1 env):  {single:12,.0f} agent-steps/s")
    curve = {}
    for b in batch_sizes:
        curve[b] = batched_rate(config, b, seconds=max(1.0, seconds * 2 / 3))
        print(f"BatchedExplorationEnv B={b:<5d}:             {curve[b]:12,.0f} agent-steps/s")
    results["batched_agent_steps_per_s"] = curve
    ref = pursuit_rate(seconds)
    results["pursuit_v5_agent_steps_per_s"] = ref
    if ref:
        results["ratio_single_vs_pursuit"] = single / ref
        print(f"pettingzoo.sisl pursuit_v5 (reference):      {ref:12,.0f} agent-steps/s"
              f"  -> ExplorationEnv is {single / ref:.1f}x")
    else:
        print("pursuit_v5 reference unavailable (pip install 'pettingzoo[sisl]')")
    return results
