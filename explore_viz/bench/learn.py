"""``explore-viz bench policy``: parameter counts and inference / training speed of the networks,
plus the baselines' acting speed (agent-steps per second)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from explore_viz.env import BatchedExplorationEnv, EnvConfig
from explore_viz.learn.baselines import FrontierBatch
from explore_viz.learn.networks import ARCHS, build_actor, build_critic, n_parameters


def _obs_batch(config: EnvConfig, batch: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    env = BatchedExplorationEnv(config, num_envs=max(1, batch // config.n_agents + 1), autoreset=True)
    obs, masks = env.reset(seed=seed)
    o = torch.from_numpy(obs.reshape(-1, 3, config.grid_size, config.grid_size)[:batch].copy())
    m = torch.from_numpy(masks.reshape(-1, 10)[:batch].copy())
    return o, m


def _rate(fn: Any, samples: int, min_time: float = 0.5) -> float:
    fn()  # warm-up
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < min_time or n == 0:
        fn()
        n += 1
    return samples * n / (time.perf_counter() - t0)


def bench_policy(grid_size: int = 50, n_agents: int = 4, batch: int = 256, threads: int = 1,
                 archs: tuple[str, ...] = ARCHS, quick: bool = False) -> dict[str, Any]:
    """Print and return parameter counts and samples/s (batched inference, one training pass,
    single-observation latency) for each architecture, and the frontier baseline's speed."""
    torch.set_num_threads(threads)
    config = EnvConfig(grid_size=grid_size, n_agents=n_agents)
    obs, masks = _obs_batch(config, batch)
    min_time = 0.2 if quick else 0.5
    out: dict[str, Any] = {"grid_size": grid_size, "batch": batch, "threads": threads, "archs": {}}
    for arch in archs:
        actor = build_actor(arch, grid_size)
        critic = build_critic(arch, grid_size, 1, n_agents)
        opt = torch.optim.Adam(actor.parameters(), lr=1e-4)

        def infer() -> None:
            with torch.no_grad():
                actor(obs, masks)

        def train() -> None:
            loss = torch.log_softmax(actor(obs, masks), -1)[:, 0].mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

        one_o, one_m = obs[:n_agents], masks[:n_agents]

        def single() -> None:
            with torch.no_grad():
                actor(one_o, one_m)

        out["archs"][arch] = {
            "actor_params": n_parameters(actor), "critic_params": n_parameters(critic),
            "infer_per_s": _rate(infer, batch, min_time), "train_per_s": _rate(train, batch, min_time),
            "step_latency_ms": 1000.0 / _rate(single, 1, min_time),
        }
    # frontier baseline: agent-steps per second on a batched env (env stepping included)
    B = 8
    env = BatchedExplorationEnv(config, num_envs=B, autoreset=True)
    o, m = env.reset(seed=0)
    fr = FrontierBatch(B, n_agents)
    t0, steps = time.perf_counter(), 0
    while time.perf_counter() - t0 < (0.5 if quick else 2.0):
        o, m, _, term, trunc, _ = env.step(fr.act(o, m))
        if (term | trunc).any():
            fr.reset(np.flatnonzero(term | trunc))
        steps += 1
    out["frontier_agent_steps_per_s"] = steps * B * n_agents / (time.perf_counter() - t0)

    print(f"policy networks, {grid_size}x{grid_size}, batch {batch}, {threads} threads")
    print(f"{'arch':<8} {'actor params':>13} {'critic params':>13} {'infer/s':>9} {'train/s':>9} {'1-step ms':>9}")
    for arch, r in out["archs"].items():
        print(f"{arch:<8} {r['actor_params']:>13,} {r['critic_params']:>13,} {r['infer_per_s']:>9,.0f} "
              f"{r['train_per_s']:>9,.0f} {r['step_latency_ms']:>9.2f}")
    print(f"frontier baseline (with env): {out['frontier_agent_steps_per_s']:,.0f} agent-steps/s")
    return out


# The shipped policies' training configuration: the assigned_small networks, 16 envs x 400 steps
# per update, 2 PPO / critic epochs of 2 minibatches. HappoConfig's own defaults (the paper's 5
# epochs) stay selectable; ``bench train``'s defaults are these.
NEXT_TRAINING: dict[str, Any] = {"arch": "assigned_small", "num_envs": 16, "max_steps": 400, "ppo_epochs": 2,
                                 "critic_epochs": 2, "actor_minibatches": 2, "critic_minibatches": 2}


# The rest of a shipped policy's run (no effect on throughput): behaviour cloning of the
# coordinated baseline, the structured + rectangle arena mix, snapshots to pick on validation
# arenas (--seed 1); the budgets each shipped run had (docs/results.md "How they were trained").
NEXT_RUN_FLAGS = ("--imitate-coordinated 400000 --critic-warmup 5 --actor-lr 1e-4 --env arena_generator=mix "
                  "--episodes 100000 --seed 0")
RUN_BUDGET = {1: "--minutes 22 --snapshot-every 10", 2: "--minutes 15 --snapshot-every 5",
              3: "--minutes 15 --snapshot-every 5", 4: "--minutes 80 --snapshot-every 20"}


# The general policy's training distribution (policies/general's command).
GENERAL_ENV = ("arena_generator=mix", "n_agents=2:8", "grid_size=32:80", "comm_range=2.5,5,10")


def next_training_command(case: int, out: str = "runs/case{case}") -> str:
    """The ``explore-viz train`` command of a shipped policy (NEXT_TRAINING) for one study case."""
    flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in NEXT_TRAINING.items())
    return f"explore-viz train --case {case} {flags} {NEXT_RUN_FLAGS} {RUN_BUDGET[case]} --out {out.format(case=case)}"


def bench_train(grid_size: int = 50, n_agents: int = 4, num_envs: int = NEXT_TRAINING["num_envs"],
                max_steps: int = NEXT_TRAINING["max_steps"], updates: int = 1, arch: str = NEXT_TRAINING["arch"],
                ppo_epochs: int = NEXT_TRAINING["ppo_epochs"], critic_epochs: int = NEXT_TRAINING["critic_epochs"],
                actor_minibatches: int = NEXT_TRAINING["actor_minibatches"],
                critic_minibatches: int = NEXT_TRAINING["critic_minibatches"], threads: int = 1,
                device: str = "cpu", env: tuple[str, ...] = ()) -> dict[str, Any]:
    """Print and return HAPPO throughput: agent-steps/s of collection, of the update, end to end.

    Defaults: NEXT_TRAINING, the configuration of ``next_training_command`` (every other
    hyper-parameter HappoConfig's default). The previous release's policies trained with
    ``--arch compact --num-envs 8 --ppo-epochs 5 --critic-epochs 5 --actor-minibatches 4
    --critic-minibatches 1``.

    ``env``: ``--env`` items as in ``train`` (a distribution needs ``--arch general``); with
    ``--arch general`` and none given, the shipped general policy's distribution (GENERAL_ENV),
    each update on the configuration it draws (use several ``--updates``)."""
    from explore_viz.learn.configs import parse_distribution
    from explore_viz.learn.happo import Happo, HappoConfig

    config = EnvConfig(grid_size=grid_size, n_agents=n_agents, max_steps=max_steps)
    items = list(env) or (list(GENERAL_ENV) if arch == "general" else [])
    distribution = parse_distribution(items, config)
    config = distribution.base
    cfg = HappoConfig(arch=arch, num_envs=num_envs, ppo_epochs=ppo_epochs, critic_epochs=critic_epochs,
                      actor_minibatches=actor_minibatches, critic_minibatches=critic_minibatches)
    h = Happo(cfg, config, seed=0, threads=threads, device=device, distribution=distribution)
    obs, _ = h.env.reset(seed=0)  # load the env's and networks' compiled kernels before timing
    h.env.step(np.full((num_envs, n_agents), 8, dtype=np.int64))
    h.actors[0](torch.from_numpy(obs[:1, 0]).to(h.device))
    collect = train = 0.0
    for _ in range(updates):
        s = h.iteration()
        collect += s["collect_s"]
        train += s["train_s"]
    steps = h.agent_steps  # a distribution's updates differ in length and team size
    out = {"arch": arch, "env": items, "grid_size": grid_size, "agents": n_agents, "num_envs": num_envs, "max_steps": max_steps,
           "ppo_epochs": cfg.ppo_epochs, "critic_epochs": cfg.critic_epochs, "actor_minibatches": cfg.actor_minibatches,
           "critic_minibatches": cfg.critic_minibatches, "device": str(h.device),
           "agent_steps": steps, "collect_agent_steps_per_s": steps / collect,
           "update_agent_steps_per_s": steps / train, "end_to_end_agent_steps_per_s": steps / (collect + train)}
    print(f"HAPPO ({arch}, {grid_size}x{grid_size}, {n_agents} agents, {num_envs} envs x {max_steps} steps per update, "
          f"{cfg.ppo_epochs} epochs x {cfg.actor_minibatches} actor minibatches, {cfg.critic_epochs} critic epochs x "
          f"{cfg.critic_minibatches} minibatches, {updates} update(s), {threads} thread(s), {h.device}"
          f"{', --env ' + ' '.join(items) if items else ''}): "
          f"collection {out['collect_agent_steps_per_s']:,.0f}, update {out['update_agent_steps_per_s']:,.0f}, "
          f"end to end {out['end_to_end_agent_steps_per_s']:,.0f} agent-steps/s")
    if all(out[k] == v for k, v in NEXT_TRAINING.items()):
        print(f"(the configuration of: {next_training_command(4)})")
    return out
