"""HAPPO's update, the math (Kuba et al. 2022; paper Alg. 1): masked log-probabilities, the clipped
surrogate weighted by the correction factor M, the factor's update after each agent, the Huber value
loss, and the sequential actor update that chains them over a permutation of the agents. Pure
functions of tensors, tested against hand numbers; the trainer (happo.py) calls them."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from explore_viz.learn import encoding as enc
from explore_viz.learn.happo_config import HappoConfig


def masked_log_probs(logits: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """log pi(a) and entropy of the categorical over (already masked) logits."""
    logp_all = F.log_softmax(logits, dim=-1)
    probs = logp_all.exp()
    logp = logp_all.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    entropy = -(probs * logp_all).sum(-1)
    return logp, entropy


def happo_surrogate(logp_new: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor,
                    factor: torch.Tensor, clip: float) -> tuple[torch.Tensor, torch.Tensor]:
    """HAPPO's clipped objective as a loss: -mean(M * min(r A, clip(r, 1±eps) A)).

    ``factor`` is M's product of earlier agents' ratios (Alg. 1 folds it into M^{i_1:k} = factor·A;
    since factor > 0 the two forms agree). Returns (loss, ratio)."""
    ratio = torch.exp(logp_new - logp_old)
    surr1 = ratio * adv
    surr2 = torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * adv
    return -(factor * torch.min(surr1, surr2)).mean(), ratio


def update_factor(factor: torch.Tensor, logp_new: torch.Tensor, logp_old: torch.Tensor) -> torch.Tensor:
    """M^{i_1:k+1} / A = M^{i_1:k} / A * pi_new(a|o) / pi_old(a|o) for the agent just updated."""
    return factor * torch.exp(logp_new - logp_old)



def huber(x: torch.Tensor, delta: float) -> torch.Tensor:
    a = x.abs()
    return torch.where(a <= delta, 0.5 * x**2, delta * (a - 0.5 * delta))


def sequential_actor_update(
    actors: Sequence[nn.Module], optimizers: Sequence[torch.optim.Optimizer], order: Sequence[int],
    obs: Sequence[enc.Encoded], masks: Sequence[torch.Tensor], actions: Sequence[torch.Tensor],
    logp_old: Sequence[torch.Tensor], adv: Sequence[torch.Tensor], cfg: HappoConfig,
    rng: np.random.Generator,
) -> tuple[dict[str, float], list[torch.Tensor]]:
    """HAPPO's sequential actor update (Alg. 1 inner loop). Per-agent tensors are indexed by agent
    id; ``obs[k]`` is agent k's observations or their encoding (encoding.py), on the actors'
    device like every other tensor; ``adv[k]`` is agent k's advantage (the same tensor for all in
    team mode). Returns stats and the factor each agent saw (``factors[i]`` for the i-th agent in
    ``order``)."""
    n = masks[0].shape[0]
    device = masks[0].device
    factor = torch.ones(n, device=device)
    factors: list[torch.Tensor] = []
    stats = {"policy_loss": 0.0, "entropy": 0.0, "clip_frac": 0.0, "approx_kl": 0.0}
    count = 0
    for k in order:
        factors.append(factor.clone())
        actor, opt = actors[k], optimizers[k]
        for _ in range(cfg.ppo_epochs):
            perm = rng.permutation(n)
            for mb in np.array_split(perm, cfg.actor_minibatches):
                idx = torch.from_numpy(mb).to(device)
                logits = enc.forward_encoded(actor, enc.take(obs[k], idx), masks[k][idx])
                logp, ent = masked_log_probs(logits, actions[k][idx])
                loss, ratio = happo_surrogate(logp, logp_old[k][idx], adv[k][idx], factor[idx], cfg.clip)
                total = loss - cfg.entropy_coef * ent.mean()
                opt.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(actor.parameters(), cfg.max_grad_norm)
                opt.step()
                with torch.no_grad():
                    stats["policy_loss"] += float(loss)
                    stats["entropy"] += float(ent.mean())
                    stats["clip_frac"] += float(((ratio - 1).abs() > cfg.clip).float().mean())
                    stats["approx_kl"] += float((logp_old[k][idx] - logp).mean())
                count += 1
        with torch.no_grad():
            logp_new = evaluate_log_probs(actor, obs[k], masks[k], actions[k], cfg.chunk)
        factor = update_factor(factor, logp_new, logp_old[k])
    return {key: v / max(count, 1) for key, v in stats.items()}, factors


@torch.no_grad()
def evaluate_log_probs(actor: nn.Module, obs: enc.Encoded, masks: torch.Tensor, actions: torch.Tensor,
                       chunk: int) -> torch.Tensor:
    out = []
    for i in range(0, masks.shape[0], chunk):
        part = slice(i, i + chunk)
        logits = enc.forward_encoded(actor, enc.take(obs, part), masks[part])
        out.append(masked_log_probs(logits, actions[part])[0])
    return torch.cat(out)

