"""HAPPO's hyper-parameters: one dataclass, the single source of every one of them and its default
(``explore-viz train``'s TrainArgs derives its flags from it; a checkpoint stores ``to_dict()``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


@dataclass
class HappoConfig:
    """Every HAPPO hyper-parameter and its default: the single source (``explore-viz train``'s
    TrainArgs derives from it). Defaults: paper Table 3 / HARL happo.yaml, except
    ``actor_minibatches`` 4 (HARL: 1), what every shipped policy was trained with."""

    arch: str = "compact"  # network architecture (networks.ARCHS: compact, paper, ...)
    num_envs: int = 8  # parallel envs per rollout (each rollout = num_envs x max_steps steps)
    gamma: float = 0.99  # discount factor
    gae_lambda: float = 0.95  # GAE lambda
    clip: float = 0.2  # PPO ratio clip
    actor_lr: float = 5e-4  # actor learning rate (the paper's); a warm-started policy may prefer less (e.g. 1e-4)
    critic_lr: float = 5e-4  # critic learning rate
    adam_eps: float = 1e-5  # Adam's epsilon
    ppo_epochs: int = 5  # actor epochs per update
    critic_epochs: int = 5  # critic epochs per update
    actor_minibatches: int = 4  # minibatches per PPO epoch (HARL: 1)
    critic_minibatches: int = 1  # minibatches per critic epoch
    entropy_coef: float = 0.01  # weight of the entropy bonus
    value_loss_coef: float = 1.0  # weight of the value loss
    max_grad_norm: float = 10.0  # gradient clipping (global norm)
    huber_delta: float = 10.0  # delta of the Huber value loss
    use_value_norm: bool = True  # normalize value targets (running mean and variance)
    use_clipped_value_loss: bool = True  # clip the value update as PPO clips the ratio
    use_proper_time_limits: bool = True  # bootstrap the value at a time-limit truncation
    advantage: str = "team"  # team (joint advantage, HAPPO theory) | agent (per-agent rewards and critic heads)
    random_order: bool = True  # HAPPO's random agent permutation per update
    chunk: int = 1024  # forward-pass chunk for no-grad evaluation

    def __post_init__(self) -> None:
        if self.advantage not in ("team", "agent"):
            raise ValueError(f"advantage must be 'team' or 'agent', got {self.advantage!r}")
        if self.num_envs <= 0:
            raise ValueError(f"num_envs must be positive, got {self.num_envs}")
        for name in ("ppo_epochs", "critic_epochs", "actor_minibatches", "critic_minibatches", "chunk"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(HappoConfig)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "HappoConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

