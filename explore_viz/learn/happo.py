"""HAPPO (Heterogeneous-Agent PPO, Kuba et al. 2022) for the exploration task, CleanRL style.

What the paper (§3.3, Alg. 1) and HARL (``harl/algorithms/actors/happo.py``,
``harl/runners/on_policy_ha_runner.py``) do, and what this file does:

* one non-shared actor per agent (its own observation + action mask -> 10 masked logits);
* one centralised critic on ``env.state()``;
* per update a random permutation of the agents; the first agent's objective uses the advantage,
  each later agent's clipped objective is weighted by the correction factor
  ``M = prod_{earlier agents j} pi_j_new(a_j|o_j) / pi_j_old(a_j|o_j)``, evaluated after agent j
  was updated (``happo_surrogate`` / ``update_factor`` in happo_update.py, tested against hand numbers);
* GAE (gamma 0.99, lambda 0.95), clip 0.2, Adam lr 5e-4 (eps 1e-5) for actors and critic, 5 epochs,
  entropy bonus 0.01, value normalisation (HARL's ValueNorm), Huber value loss (delta 10) with value
  clipping, max grad norm 10, proper time limits: a truncated episode bootstraps from
  ``V(final_state)``; a terminated one from 0.
* Rewards are per agent. ``advantage="team"`` (default) trains the critic on the team reward
  (mean over agents), giving the joint advantage A(s, a) that HAPPO's theory is written for;
  ``advantage="agent"`` gives the critic one head per agent and each actor its own advantage.

Rollouts are episode-aligned: every update resets all envs with seeds derived from
``(seed, update)`` and collects ``max_steps`` steps (envs that finish early auto-reset, and their
unfinished episode bootstraps from the critic at the end). So a checkpoint between updates
needs no environment state, and ``--resume`` reproduces an uninterrupted run bit for bit.
Training env seeds lie in [0, 10**6); evaluation uses seeds from 10**6 on (see experiments/episodes.py).

Speed: each network's weight-free input encoding (encoding.py) is computed once per sample, not
once per epoch and minibatch (the actors' during the rollout, kept for the update; the critic's
once per update); networks and minibatches live on ``device`` (CPU or CUDA), the
rollout buffers in host memory.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from explore_viz.env import EnvConfig
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn import encoding as enc
from explore_viz.learn.configs import ConfigDistribution, RolloutEnvs
from explore_viz.learn.happo_config import HappoConfig
from explore_viz.learn.happo_update import (happo_surrogate, huber, masked_log_probs, sequential_actor_update,
                                            update_factor)
from explore_viz.learn.memory import CommClock
from explore_viz.learn.networks import SHARED_ARCHS, build_actor, build_critic
from explore_viz.learn.returns import ValueNorm, compute_gae

# This module was HAPPO's whole home: the pieces that moved stay importable from here.
__all__ = ["TRAIN_SEED_SPACE", "Happo", "HappoConfig", "ValueNorm", "compute_gae", "happo_surrogate", "huber",
           "masked_log_probs", "rollout_seed", "sequential_actor_update", "update_factor"]

TRAIN_SEED_SPACE = 10**6  # training env seeds are < this; evaluation seeds start here


def rollout_seed(seed: int, update: int, num_envs: int) -> int:
    """Env seeds of one rollout: envs b get rollout_seed + b, all inside [0, 10**6)."""
    span = TRAIN_SEED_SPACE - num_envs
    return int((seed * 7_919 + update * num_envs) % span)


class Happo:
    """Actors, critic, optimisers, value normaliser, RNGs and the batched env of one run."""

    def __init__(self, cfg: HappoConfig, env_config: EnvConfig, seed: int = 0, threads: int = 1,
                 device: str | torch.device = "cpu", distribution: ConfigDistribution | None = None) -> None:
        torch.set_num_threads(max(1, threads))
        self.cfg, self.env_config, self.seed = cfg, env_config, seed
        self.device = enc.resolve_device(device) if isinstance(device, str) else torch.device(device)
        n, N = env_config.grid_size, env_config.n_agents
        self.n_agents = N
        # A shared actor (parameter sharing): HAPPO's sequential update over one actor is MAPPO's.
        self.shared = cfg.arch in SHARED_ARCHS
        if self.shared and cfg.advantage != "team":
            raise ValueError(f"advantage must be 'team' for the shared {cfg.arch} actor, got {cfg.advantage!r}")
        if distribution is not None and distribution.varied and not self.shared:
            raise ValueError(f"training over several configurations needs a shared architecture "
                             f"({', '.join(SHARED_ARCHS)}), got {cfg.arch!r}")
        self.n_values = 1 if cfg.advantage == "team" else N
        torch.manual_seed(seed)  # weight init (on the CPU: the same initial weights on every device)
        self.actors = [build_actor(cfg.arch, n).to(self.device) for _ in range(1 if self.shared else N)]
        self.critic = build_critic(cfg.arch, n, self.n_values, N).to(self.device)
        self.actor_opts = [torch.optim.Adam(a.parameters(), lr=cfg.actor_lr, eps=cfg.adam_eps) for a in self.actors]
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, eps=cfg.adam_eps)
        self.value_norm = ValueNorm(self.n_values)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.gen = torch.Generator(device=self.device).manual_seed(seed)  # action sampling
        self.rollout_envs = RolloutEnvs(distribution or ConfigDistribution(env_config), cfg.num_envs, seed)
        self.env = self.rollout_envs.env
        self.update_idx = 0
        self.agent_steps = 0
        self.episodes = 0

    # --- acting --------------------------------------------------------------------------------

    @torch.no_grad()
    def sample_actions(self, obs: np.ndarray, masks: np.ndarray, keep: list[enc.Encoded] | None = None,
                       memory: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """obs [B, N, 3, n, n] (and the comm clock's features [B, N, M] for an actor with memory)
        -> (actions int64 [B, N], log-probs float32 [B, N]); appends the actors' encoding of obs
        (rows b·N + k) to ``keep`` when given."""
        o = torch.from_numpy(obs).to(self.device)
        m = torch.from_numpy(masks).to(self.device)
        N = o.shape[1]
        mem = None if memory is None else torch.from_numpy(memory).flatten(0, 1).to(self.device)
        # One encoding call for all agents (encodings are weight-free, the same for every actor of
        # an architecture); rows b·N + k are agent k's.
        encoded = enc.encode(self.actors[0], o.flatten(0, 1), mem)
        if keep is not None:
            keep.append(encoded)
        if self.shared:  # one actor for every agent: one pass over all rows
            logits = enc.forward_encoded(self.actors[0], encoded, m.flatten(0, 1))
            a = torch.multinomial(F.softmax(logits, dim=-1), 1, generator=self.gen).squeeze(-1)
            logp, _ = masked_log_probs(logits, a)
            return a.view(-1, N).cpu().numpy(), logp.view(-1, N).cpu().numpy()
        acts, logps = [], []
        for k, actor in enumerate(self.actors):
            logits = enc.forward_encoded(actor, enc.take(encoded, slice(k, None, N)), m[:, k])
            probs = F.softmax(logits, dim=-1)
            a = torch.multinomial(probs, 1, generator=self.gen).squeeze(-1)
            logp, _ = masked_log_probs(logits, a)
            acts.append(a)
            logps.append(logp)
        return torch.stack(acts, 1).cpu().numpy(), torch.stack(logps, 1).cpu().numpy()

    @torch.no_grad()
    def values(self, states: np.ndarray) -> np.ndarray:
        """Normalised critic outputs [B, V]."""
        s = torch.from_numpy(np.ascontiguousarray(states))
        c = self.cfg.chunk
        return torch.cat([self.critic(s[i:i + c].to(self.device)) for i in range(0, len(s), c)]).cpu().numpy()

    # --- one update ------------------------------------------------------------------------------

    def collect(self) -> dict[str, Any]:
        cfg = self.cfg
        ec, self.env = self.rollout_envs.for_update(self.update_idx)
        B, N, T, n = self.env.num_envs, ec.n_agents, ec.max_steps, ec.grid_size
        V = self.n_values
        memory_actor = enc.memory_size(self.actors[0]) > 0
        # An actor with memory trains on the encodings kept below: no copy of the raw observations.
        obs_buf = np.zeros((T, B, N, 3, n, n) if not memory_actor else (T, B, N, 0, 0, 0), dtype=np.uint8)
        mask_buf = np.zeros((T, B, N, 10), dtype=np.int8)
        act_buf = np.zeros((T, B, N), dtype=np.int64)
        logp_buf = np.zeros((T, B, N), dtype=np.float32)
        rew_buf = np.zeros((T, B, N), dtype=np.float32)
        state_buf = np.zeros((T, B, 3, n, n), dtype=np.uint8)
        val_buf = np.zeros((T, B, V), dtype=np.float32)  # normalised predictions
        next_val = np.zeros((T, B, V), dtype=np.float32)  # denormalised bootstrap values
        done_buf = np.zeros((T, B, 1), dtype=np.float32)
        ep_return = np.zeros(B)
        finished: list[dict[str, float]] = []
        encoded: list[enc.Encoded] = []  # the actors' encodings, reused by the update (no second BFS)

        obs, masks = self.env.reset(seed=rollout_seed(self.seed, self.update_idx, B))
        state = self.env.state()
        clock = CommClock(B, N, enc.comm_phases(self.actors[0])) if memory_actor else None
        for t in range(T):
            if not memory_actor:
                obs_buf[t] = obs
            mask_buf[t], state_buf[t] = masks, state
            val_buf[t] = self.values(state)
            actions, logp = self.sample_actions(obs, masks, encoded, None if clock is None else clock.features())
            act_buf[t], logp_buf[t] = actions, logp
            obs, masks, rewards, term, trunc, info = self.env.step(actions)
            if clock is not None:
                clock.update(actions)
                clock.reset(np.flatnonzero(term | trunc))
            rew_buf[t] = rewards
            ep_return += rewards.mean(axis=1)
            done = term | trunc
            done_buf[t, :, 0] = done
            state = self.env.state()
            if done.any():
                if cfg.use_proper_time_limits and (trunc & ~term).any():
                    tb = np.flatnonzero(trunc & ~term)
                    next_val[t, tb] = self.value_norm.denormalize(self.values(info["final_state"][tb]))
                for b in np.flatnonzero(done):
                    finished.append({"return": float(ep_return[b]), "coverage": float(info["final_coverage"][b]),
                                     "length": int(info["final_steps"][b]), "success": bool(term[b]),
                                     "d_shared": int(info["d_shared"][b])})
                    ep_return[b] = 0.0
        # Continuing envs bootstrap from V(s_{t+1}), the next step's prediction (or the last state).
        last_val = self.values(state)
        den_val = self.value_norm.denormalize(val_buf)
        cont = done_buf[..., 0] == 0
        nxt = np.concatenate([den_val[1:], self.value_norm.denormalize(last_val)[None]], axis=0)
        next_val = np.where(cont[..., None], nxt, next_val)
        self.agent_steps += T * B * N
        self.episodes += len(finished)
        return {"obs": obs_buf, "masks": mask_buf, "actions": act_buf, "logp": logp_buf, "rewards": rew_buf,
                "states": state_buf, "values": val_buf, "den_values": den_val, "next_values": next_val,
                "dones": done_buf, "episodes": finished, "encoded": enc.cat(encoded),
                "coverage_now": float(self.env.coverage.max(axis=1).mean())}

    def train_on(self, batch: dict[str, Any]) -> dict[str, float]:
        cfg = self.cfg
        T, B, N = batch["actions"].shape
        V = self.n_values
        rewards = batch["rewards"].mean(axis=2, keepdims=True) if cfg.advantage == "team" else batch["rewards"]
        adv, returns = compute_gae(rewards, batch["den_values"], batch["next_values"], batch["dones"],
                                   cfg.gamma, cfg.gae_lambda)
        flat_adv = adv.reshape(T * B, V)
        flat_adv = (flat_adv - flat_adv.mean(0)) / (flat_adv.std(0) + 1e-5)
        dev = self.device
        adv_t = torch.from_numpy(flat_adv.astype(np.float32)).to(dev)

        obs = torch.from_numpy(batch["obs"]).reshape(T * B, N, *batch["obs"].shape[3:]) if not self.shared else None
        masks = torch.from_numpy(batch["masks"]).reshape(T * B, N, -1).to(dev)
        actions = torch.from_numpy(batch["actions"]).reshape(T * B, N).to(dev)
        logp_old = torch.from_numpy(batch["logp"]).reshape(T * B, N).to(dev)
        # Encoded once per rollout sample (crop, one-hot codes, BFS), not once per epoch and
        # minibatch: collect() keeps its encodings (rows (t·B + b)·N + k), else encode here.
        if self.shared:  # MAPPO: every agent's samples (rows (t·B + b)·N + k) update the one actor
            flat_team = adv_t[:, 0].repeat_interleave(N)
            stats, _ = sequential_actor_update(self.actors, self.actor_opts, [0], [batch["encoded"]],
                                               [masks.reshape(T * B * N, -1)], [actions.reshape(-1)],
                                               [logp_old.reshape(-1)], [flat_team], cfg, self.rng)
            stats.update(self.train_critic(batch["states"].reshape(T * B, *batch["states"].shape[2:]),
                                           returns.reshape(T * B, V), batch["values"].reshape(T * B, V)))
            return stats
        if "encoded" in batch:
            per_obs = [enc.take(batch["encoded"], slice(k, None, N)) for k in range(N)]
        elif enc.memory_size(self.actors[0]):
            raise ValueError("an actor with memory trains on the encodings collect() keeps")
        else:
            per_obs = [enc.encode_all(actor, obs[:, k], cfg.chunk) for k, actor in enumerate(self.actors)]
        per_mask = [masks[:, k].contiguous() for k in range(N)]
        per_act = [actions[:, k] for k in range(N)]
        per_logp = [logp_old[:, k] for k in range(N)]
        per_adv = [adv_t[:, 0] if V == 1 else adv_t[:, k] for k in range(N)]
        order = self.rng.permutation(N) if cfg.random_order else np.arange(N)
        stats, _ = sequential_actor_update(self.actors, self.actor_opts, [int(k) for k in order], per_obs,
                                           per_mask, per_act, per_logp, per_adv, cfg, self.rng)
        stats.update(self.train_critic(batch["states"].reshape(T * B, *batch["states"].shape[2:]),
                                       returns.reshape(T * B, V), batch["values"].reshape(T * B, V)))
        return stats

    def train_critic(self, states: np.ndarray, returns: np.ndarray, old_values: np.ndarray) -> dict[str, float]:
        cfg = self.cfg
        if cfg.use_value_norm:
            self.value_norm.update(returns)
            targets = self.value_norm.normalize(returns)
        else:
            targets = returns
        dev = self.device
        s = enc.encode_all(self.critic, torch.from_numpy(np.ascontiguousarray(states)), cfg.chunk)
        tgt = torch.from_numpy(targets).to(dev)
        old = torch.from_numpy(old_values).to(dev)
        total, count = 0.0, 0
        for _ in range(cfg.critic_epochs):
            perm = self.rng.permutation(len(states))
            for mb in np.array_split(perm, cfg.critic_minibatches):
                idx = torch.from_numpy(mb).to(dev)
                pred = enc.forward_encoded(self.critic, enc.take(s, idx))
                err = tgt[idx] - pred
                loss = huber(err, cfg.huber_delta)
                if cfg.use_clipped_value_loss:
                    clipped = old[idx] + (pred - old[idx]).clamp(-cfg.clip, cfg.clip)
                    loss = torch.max(loss, huber(tgt[idx] - clipped, cfg.huber_delta))
                loss = cfg.value_loss_coef * loss.mean()
                self.critic_opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
                self.critic_opt.step()
                total += float(loss.detach())
                count += 1
        return {"value_loss": total / max(count, 1)}

    def iteration(self, train_actors: bool = True) -> dict[str, Any]:
        """Collect one rollout and update; returns stats (and the finished episodes)."""
        t0 = time.perf_counter()
        batch = self.collect()
        t1 = time.perf_counter()
        if train_actors:
            stats = self.train_on(batch)
        else:  # critic warm-up after imitation: leave the actors alone
            T, B, N = batch["actions"].shape
            rewards = batch["rewards"].mean(axis=2, keepdims=True) if self.cfg.advantage == "team" else batch["rewards"]
            _, returns = compute_gae(rewards, batch["den_values"], batch["next_values"], batch["dones"],
                                     self.cfg.gamma, self.cfg.gae_lambda)
            stats = self.train_critic(batch["states"].reshape(T * B, *batch["states"].shape[2:]),
                                      returns.reshape(T * B, -1), batch["values"].reshape(T * B, -1))
        t2 = time.perf_counter()
        self.update_idx += 1
        eps = batch["episodes"]
        stats.update({
            "update": self.update_idx, "agent_steps": self.agent_steps, "episodes": self.episodes,
            "collect_s": t1 - t0, "train_s": t2 - t1,
            "mean_reward": float(batch["rewards"].mean()),
            "ep_return": float(np.mean([e["return"] for e in eps])) if eps else float("nan"),
            "ep_coverage": float(np.mean([e["coverage"] for e in eps])) if eps else float("nan"),
            "ep_success": float(np.mean([e["success"] for e in eps])) if eps else float("nan"),
            "ep_length": float(np.mean([e["length"] for e in eps])) if eps else float("nan"),
            "n_finished": len(eps),
        })
        return stats

    # --- state for checkpoints ---------------------------------------------------------------------

    def state_tensors(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        tensors: dict[str, torch.Tensor] = {}
        meta: dict[str, Any] = {"actor_opts": [], "critic_opt": None}
        for k, (a, o) in enumerate(zip(self.actors, self.actor_opts)):
            tensors.update(ckpt.module_tensors(a, f"actor{k}."))
            t, m = ckpt.optimizer_tensors(o, f"actor_opt{k}.")
            tensors.update(t)
            meta["actor_opts"].append(m)
        tensors.update(ckpt.module_tensors(self.critic, "critic."))
        t, m = ckpt.optimizer_tensors(self.critic_opt, "critic_opt.")
        tensors.update(t)
        meta["critic_opt"] = m
        tensors["torch_generator"] = self.gen.get_state()
        tensors["torch_global_rng"] = torch.get_rng_state()
        meta.update({
            "numpy_rng": ckpt.numpy_rng_state(self.rng), "value_norm": self.value_norm.to_dict(),
            "update_idx": self.update_idx, "agent_steps": self.agent_steps, "episodes": self.episodes,
        })
        return tensors, meta

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
        for k, (a, o) in enumerate(zip(self.actors, self.actor_opts)):
            ckpt.load_module_tensors(a, tensors, f"actor{k}.", "checkpoint")
            ckpt.load_optimizer(o, tensors, meta["actor_opts"][k], f"actor_opt{k}.")
        ckpt.load_module_tensors(self.critic, tensors, "critic.", "checkpoint")
        ckpt.load_optimizer(self.critic_opt, tensors, meta["critic_opt"], "critic_opt.")
        self.gen.set_state(tensors["torch_generator"])
        torch.set_rng_state(tensors["torch_global_rng"])
        ckpt.set_numpy_rng_state(self.rng, meta["numpy_rng"])
        self.value_norm.load_dict(meta["value_norm"])
        self.update_idx = int(meta["update_idx"])
        self.agent_steps = int(meta["agent_steps"])
        self.episodes = int(meta["episodes"])
