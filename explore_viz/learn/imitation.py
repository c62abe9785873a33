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
from explore_viz.learn.configs import ConfigDistribution, training_shape
from explore_viz.learn.encoding import Encoded, comm_phases, encode, forward_encoded, memory_size, module_device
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
                    progress: Callable[[dict[str, float]], None] | None = None,
                    distribution: ConfigDistribution | None = None) -> dict[str, float]:
    """Train actors[0] to imitate ``cfg.expert``, then copy it into the other actors.

    With a ``distribution`` that varies the configuration (a shared architecture), the rollouts
    run in segments, each on a configuration drawn from it (its env, expert and clock anew; a
    segment lasts that configuration's training episode length, configs.training_shape), and the
    replay keeps the learner's encodings, whose shapes do not depend on the configuration."""
    rng = np.random.default_rng(seed + 12_345)
    learner = actors[0]
    device = module_device(learner)
    gen = torch.Generator(device=device).manual_seed(seed + 12_345)
    opt = torch.optim.Adam(learner.parameters(), lr=cfg.lr, eps=1e-5)
    varied = distribution is not None and distribution.varied
    draw_rng = np.random.default_rng([seed, 0xB0C])
    R = cfg.replay
    replay = _Replay(R, env_config.grid_size, encoded=varied, soft=cfg.soft_labels,
                     memory_width=memory_size(learner) or MEMORY_SIZE)
    filled, head, collected = 0, 0, 0
    t0 = time.perf_counter()
    stats = {"bc_loss": float("nan"), "bc_accuracy": float("nan")}
    segment_left = 0
    env = expert = clock = obs = masks = None
    while collected < cfg.samples:
        if segment_left <= 0:  # a new segment (the only one without a distribution)
            config, B = env_config, cfg.num_envs
            if varied:
                config, B = training_shape(distribution.sample(draw_rng), distribution.base, max(1, cfg.num_envs // 4))
                segment_left = config.max_steps
            else:
                segment_left = 1 << 62
            N, n = config.n_agents, config.grid_size
            env = BatchedExplorationEnv(config, num_envs=B, autoreset=True)
            obs, masks = env.reset(seed=(seed * 104_729 + 500_000 + collected) % (TRAIN_SEED_SPACE - B)
                                   if varied else (seed * 104_729 + 500_000) % (TRAIN_SEED_SPACE - B))
            expert = EXPERTS[cfg.expert](B, N, seed=seed + (collected if varied else 0))
            # the learner's input when its arch has memory: the executed actions' clock
            clock = CommClock(B, N, comm_phases(learner))
        beta = cfg.beta_start + (cfg.beta_end - cfg.beta_start) * min(1.0, collected / max(cfg.samples, 1))
        for _ in range(min(cfg.chunk_steps, segment_left)):
            labels = expert.act(obs, masks)
            with torch.no_grad():
                o = torch.from_numpy(obs).reshape(B * N, 3, n, n).to(device)
                m = torch.from_numpy(masks).reshape(B * N, 10).to(device)
                memory = clock.features().reshape(B * N, -1)
                encoded = encode(learner, o, torch.from_numpy(memory).to(device))
                probs = F.softmax(forward_encoded(learner, encoded, m), -1)
                own = torch.multinomial(probs, 1, generator=gen).squeeze(-1).cpu().numpy().reshape(B, N)
            use_expert = rng.random((B, N)) < beta
            actions = np.where(use_expert, labels, own)
            expert.last_action = actions.copy()  # its collision check must see what was executed
            idx = (head + np.arange(B * N)) % R
            replay.store(idx, obs.reshape(B * N, 3, n, n), masks.reshape(B * N, 10), memory, labels.reshape(-1),
                         expert.last_distribution.reshape(B * N, 10) if cfg.soft_labels else None, encoded)
            head = (head + B * N) % R
            filled = min(R, filled + B * N)
            collected += B * N
            segment_left -= 1
            obs, masks, _, term, trunc, _ = env.step(actions)
            done = term | trunc
            clock.update(actions)
            clock.reset(np.flatnonzero(done))
            if done.any():
                expert.reset(np.flatnonzero(done))
        n_updates = max(1, int(cfg.reuse * cfg.chunk_steps * cfg.num_envs * env_config.n_agents / cfg.batch_size))
        losses, accs = [], []
        for _ in range(n_updates):
            mb = rng.integers(0, filled, size=cfg.batch_size)
            batch = replay.encoded_batch(learner, mb, device)
            logits = forward_encoded(learner, batch, torch.from_numpy(replay.masks[mb]).to(device))
            lab = torch.from_numpy(replay.labels[mb]).to(device)
            target = lab if replay.dist is None else torch.from_numpy(replay.dist[mb]).to(device)
            loss = F.cross_entropy(logits, target)
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(learner.parameters(), cfg.max_grad_norm)
            opt.step()
            losses.append(float(loss.detach()))
            best = logits.argmax(-1)
            # soft labels: the learner's first choice is one the expert could have made
            hit = best == lab if replay.dist is None else target.gather(1, best[:, None]).squeeze(1) > 0
            accs.append(float(hit.float().mean()))
        stats = {"bc_loss": float(np.mean(losses)), "bc_accuracy": float(np.mean(accs)), "beta": beta,
                 "samples": collected, "seconds": time.perf_counter() - t0}
        if progress is not None:
            progress(stats)
    state = learner.state_dict()
    for a in actors[1:]:
        a.load_state_dict(state)
    return stats


class _Replay:
    """Recent labelled samples: raw observations (encoded per minibatch, as the first warm starts
    did), or, with ``encoded``, the learner's encodings as collected (any configuration)."""

    def __init__(self, size: int, n: int, encoded: bool, soft: bool, memory_width: int) -> None:
        self.encoded = encoded
        self.obs = None if encoded else np.zeros((size, 3, n, n), dtype=np.uint8)
        self.memory = None if encoded else np.zeros((size, memory_width), dtype=np.float32)
        self.parts: list[torch.Tensor] | None = None
        self.masks = np.zeros((size, 10), dtype=np.int8)
        self.labels = np.zeros(size, dtype=np.int64)
        self.dist = np.zeros((size, 10), dtype=np.float32) if soft else None
        self.size = size

    def store(self, idx: np.ndarray, obs: np.ndarray, masks: np.ndarray, memory: np.ndarray, labels: np.ndarray,
              dist: np.ndarray | None, encoded: Encoded) -> None:
        self.masks[idx] = masks
        self.labels[idx] = labels
        if self.dist is not None:
            self.dist[idx] = dist
        if not self.encoded:
            self.obs[idx] = obs
            self.memory[idx] = memory
            return
        parts = (encoded,) if isinstance(encoded, torch.Tensor) else tuple(encoded)
        if self.parts is None:
            self.parts = [torch.zeros((self.size, *p.shape[1:]), dtype=p.dtype) for p in parts]
        where = torch.from_numpy(idx)
        for store, p in zip(self.parts, parts):
            store[where] = p.cpu()

    def encoded_batch(self, learner: nn.Module, mb: np.ndarray, device: torch.device) -> Encoded:
        if not self.encoded:
            return encode(learner, torch.from_numpy(self.obs[mb]).to(device), torch.from_numpy(self.memory[mb]).to(device))
        where = torch.from_numpy(mb)
        parts = tuple(p[where].to(device) for p in self.parts)
        return parts[0] if len(parts) == 1 else parts
