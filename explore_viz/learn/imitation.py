"""Warm start: behaviour cloning of a classical baseline (DAgger-style mixing).

The expert is ``frontier`` or ``coordinated``. Labels are either the action the expert sampled
(``soft_labels=False``, the first warm starts) or the distribution it sampled it from
(``FrontierBatch.last_distribution``: uniform over the moves towards its target, comm where due),
which carries the expert's random tie-breaks without teaching the learner to guess them.

Rollouts run a batched env; each step executes the frontier action with probability ``beta``
(decaying linearly from ``beta_start`` to ``beta_end``) and the learner's own sample otherwise, and
always records the frontier action as the label, so the learner also sees the states its own
mistakes lead to. One actor is trained on all agents' samples (the agents are homogeneous and the
frontier rule is symmetric) by masked cross-entropy from a replay of recent samples, then copied
into every agent's actor; HAPPO fine-tuning differentiates them afterwards.

The frontier's comm timing uses a step counter the observation does not contain, so a memoryless
actor can only learn how often to take comm when linked, not when.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from explore_viz.env import BatchedExplorationEnv, EnvConfig
from explore_viz.learn.baselines import CoordinatedBatch, FrontierBatch
from explore_viz.learn.encoding import encode, forward_encoded, module_device
from explore_viz.learn.happo import TRAIN_SEED_SPACE
from explore_viz.learn.memory import MEMORY_SIZE, CommClock


@dataclass
class ImitationConfig:
    samples: int = 1_000_000  # agent-steps of labels collected
    num_envs: int = 16
    chunk_steps: int = 50  # env steps per collection chunk
    replay: int = 60_000  # samples kept for minibatches
    reuse: float = 2.0  # each collected sample is used this many times on average
    batch_size: int = 256
    lr: float = 5e-4
    beta_start: float = 1.0
    beta_end: float = 0.3
    max_grad_norm: float = 10.0
    expert: str = "frontier"  # frontier | coordinated
    soft_labels: bool = False  # train on the expert's action distribution instead of its sample

    def __post_init__(self) -> None:
        if self.expert not in EXPERTS:
            raise ValueError(f"expert must be one of {', '.join(EXPERTS)}, got {self.expert!r}")


EXPERTS = {"frontier": FrontierBatch, "coordinated": CoordinatedBatch}


def behaviour_clone(actors: Sequence[nn.Module], env_config: EnvConfig, cfg: ImitationConfig, seed: int = 0,
                    progress: Callable[[dict[str, float]], None] | None = None) -> dict[str, float]:
    """Train actors[0] to imitate ``cfg.expert``, then copy it into the other actors."""
    rng = np.random.default_rng(seed + 12_345)
    learner = actors[0]
    device = module_device(learner)
    gen = torch.Generator(device=device).manual_seed(seed + 12_345)
    opt = torch.optim.Adam(learner.parameters(), lr=cfg.lr, eps=1e-5)
    B, N, n = cfg.num_envs, env_config.n_agents, env_config.grid_size
    env = BatchedExplorationEnv(env_config, num_envs=B, autoreset=True)
    obs, masks = env.reset(seed=(seed * 104_729 + 500_000) % (TRAIN_SEED_SPACE - B))
    expert = EXPERTS[cfg.expert](B, N, seed=seed)
    R = cfg.replay
    r_obs = np.zeros((R, 3, n, n), dtype=np.uint8)
    r_mask = np.zeros((R, 10), dtype=np.int8)
    r_lab = np.zeros(R, dtype=np.int64)
    clock = CommClock(B, N)  # the learner's input when its arch has memory: the executed actions' clock
    r_memory = np.zeros((R, MEMORY_SIZE), dtype=np.float32)
    r_dist = np.zeros((R, 10), dtype=np.float32) if cfg.soft_labels else None
    filled, head, collected = 0, 0, 0
    t0 = time.perf_counter()
    stats = {"bc_loss": float("nan"), "bc_accuracy": float("nan")}
    while collected < cfg.samples:
        beta = cfg.beta_start + (cfg.beta_end - cfg.beta_start) * min(1.0, collected / max(cfg.samples, 1))
        for _ in range(cfg.chunk_steps):
            labels = expert.act(obs, masks)
            with torch.no_grad():
                o = torch.from_numpy(obs).reshape(B * N, 3, n, n).to(device)
                m = torch.from_numpy(masks).reshape(B * N, 10).to(device)
                memory = clock.features().reshape(B * N, -1)
                probs = F.softmax(forward_encoded(learner, encode(learner, o, torch.from_numpy(memory).to(device)), m), -1)
                own = torch.multinomial(probs, 1, generator=gen).squeeze(-1).cpu().numpy().reshape(B, N)
            use_expert = rng.random((B, N)) < beta
            actions = np.where(use_expert, labels, own)
            expert.last_action = actions.copy()  # its collision check must see what was executed
            idx = (head + np.arange(B * N)) % R
            r_obs[idx] = obs.reshape(B * N, 3, n, n)
            r_mask[idx] = masks.reshape(B * N, 10)
            r_memory[idx] = memory
            r_lab[idx] = labels.reshape(-1)
            if r_dist is not None:
                r_dist[idx] = expert.last_distribution.reshape(B * N, 10)
            head = (head + B * N) % R
            filled = min(R, filled + B * N)
            collected += B * N
            obs, masks, _, term, trunc, _ = env.step(actions)
            done = term | trunc
            clock.update(actions)
            clock.reset(np.flatnonzero(done))
            if done.any():
                expert.reset(np.flatnonzero(done))
        n_updates = max(1, int(cfg.reuse * cfg.chunk_steps * B * N / cfg.batch_size))
        losses, accs = [], []
        for _ in range(n_updates):
            mb = rng.integers(0, filled, size=cfg.batch_size)
            encoded = encode(learner, torch.from_numpy(r_obs[mb]).to(device), torch.from_numpy(r_memory[mb]).to(device))
            logits = forward_encoded(learner, encoded, torch.from_numpy(r_mask[mb]).to(device))
            lab = torch.from_numpy(r_lab[mb]).to(device)
            target = lab if r_dist is None else torch.from_numpy(r_dist[mb]).to(device)
            loss = F.cross_entropy(logits, target)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(learner.parameters(), cfg.max_grad_norm)
            opt.step()
            losses.append(float(loss.detach()))
            best = logits.argmax(-1)
            # soft labels: the learner's first choice is one the expert could have made
            hit = best == lab if r_dist is None else target.gather(1, best[:, None]).squeeze(1) > 0
            accs.append(float(hit.float().mean()))
        stats = {"bc_loss": float(np.mean(losses)), "bc_accuracy": float(np.mean(accs)), "beta": beta,
                 "samples": collected, "seconds": time.perf_counter() - t0}
        if progress is not None:
            progress(stats)
    state = learner.state_dict()
    for a in actors[1:]:
        a.load_state_dict(state)
    return stats
