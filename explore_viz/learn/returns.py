"""Advantages and value targets of one rollout: GAE, and HARL's running normalisation of the
value targets (ValueNorm). Pure numpy, tested against hand numbers."""

from __future__ import annotations

from typing import Any

import numpy as np


def compute_gae(rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, dones: np.ndarray,
                gamma: float, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE over time axis 0. ``values[t]`` = V(s_t); ``next_values[t]`` = the bootstrap value of
    s_{t+1} (0 after termination, V(final_state) after truncation, V(s_{t+1}) otherwise);
    ``dones[t]`` stops the trace (episode ended at t). Shapes [T, B, V] (dones [T, B, 1])."""
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float64)
    last = np.zeros(rewards.shape[1:], dtype=np.float64)
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - dones[t]) * last
        adv[t] = last
    return adv.astype(np.float32), (adv + values).astype(np.float32)


class ValueNorm:
    """HARL's running mean / variance of returns (debiased EMA, beta 0.99999)."""

    def __init__(self, size: int, beta: float = 0.99999, eps: float = 1e-5) -> None:
        self.beta, self.eps = beta, eps
        self.mean = np.zeros(size, dtype=np.float64)
        self.mean_sq = np.zeros(size, dtype=np.float64)
        self.debias = 0.0

    def update(self, x: np.ndarray) -> None:
        x = x.reshape(-1, self.mean.size).astype(np.float64)
        self.mean = self.beta * self.mean + (1 - self.beta) * x.mean(0)
        self.mean_sq = self.beta * self.mean_sq + (1 - self.beta) * (x**2).mean(0)
        self.debias = self.beta * self.debias + (1 - self.beta)

    def stats(self) -> tuple[np.ndarray, np.ndarray]:
        d = max(self.debias, self.eps)
        mean = self.mean / d
        var = np.clip(self.mean_sq / d - mean**2, 1e-2, None)
        return mean, var

    def normalize(self, x: np.ndarray) -> np.ndarray:
        mean, var = self.stats()
        return ((x - mean) / np.sqrt(var)).astype(np.float32)

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        mean, var = self.stats()
        return (x * np.sqrt(var) + mean).astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "mean_sq": self.mean_sq.tolist(), "debias": self.debias}

    def load_dict(self, d: dict[str, Any]) -> None:
        self.mean = np.asarray(d["mean"], dtype=np.float64)
        self.mean_sq = np.asarray(d["mean_sq"], dtype=np.float64)
        self.debias = float(d["debias"])

