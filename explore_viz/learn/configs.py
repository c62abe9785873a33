"""Distributions of environment configurations, for policies that run at any team size, arena
size and range (``--arch general``), and the episode budget that grows with the arena.

``train --env n_agents=2:8 --env grid_size=32:80 --env comm_range=2.5,5,10`` trains over a
distribution: an integer field takes ``low:high`` (every whole value in between, inclusive,
equally likely), any field takes ``v1,v2,...`` (one of them, equally likely), and a single value
fixes the field as before. Each training update draws one configuration from the distribution
(seeded by the run's seed and the update index, so ``--resume`` draws the same ones).
``--base-share p`` trains a share p of the updates at the base configuration itself (``--agents``,
``--grid-size`` and ``--env``'s fixed values: the paper's 4 agents on 50 × 50 at 5 m unless changed)
and draws the others from the distribution: a policy for every configuration that also keeps up at
the one the paper measures.

Episode budget (``scaled_max_steps``): the paper evaluates 4 agents on 50 × 50 cells with 1000
steps, 625 cells per agent. Elsewhere the budget scales with the cells per agent,
``max_steps = max(MIN_EVAL_STEPS, round(1000 · (n² / N) / 625))`` — 1000 at the paper's
configuration, 205 → 250 for 8 agents on 32 × 32, 5120 for 2 agents on 80 × 80.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from explore_viz.env import EnvConfig
from explore_viz.env.config import parse_env_overrides
from explore_viz.errors import UserError

PAPER_CELLS_PER_AGENT = 50 * 50 / 4
PAPER_EVAL_STEPS = 1000
MIN_EVAL_STEPS = 250
# Fields a distribution may vary: what changes the dynamics but not the observation's meaning.
VARIABLE_FIELDS = ("n_agents", "grid_size", "comm_range", "detection_range", "comm_loss", "comm_latency",
                   "comm_bandwidth")


def scaled_max_steps(config: EnvConfig, paper_steps: int = PAPER_EVAL_STEPS, floor: int = MIN_EVAL_STEPS) -> int:
    """The episode budget for ``config``: ``paper_steps`` at 625 cells per agent (the paper's 4 agents
    on 50 × 50), proportional to the cells per agent elsewhere, at least ``floor``."""
    cells_per_agent = config.grid_size ** 2 / config.n_agents
    return max(int(floor), int(round(paper_steps * cells_per_agent / PAPER_CELLS_PER_AGENT)))


@dataclass(frozen=True)
class FieldRange:
    """One varied field: ``choices`` (a tuple of values), or an inclusive integer range ``low..high``."""

    name: str
    choices: tuple[Any, ...] = ()
    low: int | None = None
    high: int | None = None

    def sample(self, rng: np.random.Generator) -> Any:
        if self.choices:
            return self.choices[int(rng.integers(len(self.choices)))]
        return int(rng.integers(self.low, self.high + 1))

    def contains(self, value: Any) -> bool:
        if self.choices:
            return any(_same(value, c) for c in self.choices)
        return isinstance(value, int) and self.low <= value <= self.high

    def values(self) -> list[Any]:
        return list(self.choices) if self.choices else list(range(self.low, self.high + 1))

    def to_dict(self) -> dict[str, Any]:
        return {"choices": list(self.choices)} if self.choices else {"range": [self.low, self.high]}

    def describe(self) -> str:
        return ",".join(f"{c:g}" if isinstance(c, float) else str(c) for c in self.choices) if self.choices \
            else f"{self.low}:{self.high}"


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(float(a), float(b), rel_tol=0, abs_tol=1e-9)
    return a == b


@dataclass(frozen=True)
class ConfigDistribution:
    """A base EnvConfig and the fields varied around it."""

    base: EnvConfig
    fields: tuple[FieldRange, ...] = ()
    base_share: float = 0.0  # share of the updates at ``base`` itself (--base-share)

    def __post_init__(self) -> None:
        if not 0.0 <= self.base_share <= 1.0:
            raise ValueError(f"base_share must be in [0, 1], got {self.base_share}")

    @property
    def varied(self) -> bool:
        return bool(self.fields)

    def sample(self, rng: np.random.Generator) -> EnvConfig:
        """One configuration; redrawn (up to 100 times) while EnvConfig refuses the combination."""
        for _ in range(100):
            changes = {f.name: f.sample(rng) for f in self.fields}
            try:
                return self.base.replace(**changes)
            except ValueError:
                continue
        raise UserError("--env: no valid configuration drawn from the distribution in 100 tries")

    def for_update(self, seed: int, update: int) -> EnvConfig:
        """The configuration of training update ``update`` (the same on --resume)."""
        if not self.fields:
            return self.base
        rng = np.random.default_rng([int(seed), int(update), 0xC0F1])
        if self.base_share > 0.0 and rng.random() < self.base_share:  # no extra draw at 0: old runs resume alike
            return self.base
        return self.sample(rng)

    def contains(self, config: EnvConfig) -> bool:
        """Whether ``config`` lies in the distribution (the fields it varies; the others as the base)."""
        varied = {f.name: f for f in self.fields}
        for name in VARIABLE_FIELDS:
            value = getattr(config, name)
            if name in varied:
                if not varied[name].contains(value):
                    return False
            elif not _same(value, getattr(self.base, name)):
                return False
        return True

    def outside(self, config: EnvConfig) -> list[str]:
        """``field=value`` of each field of ``config`` outside the distribution."""
        varied = {f.name: f for f in self.fields}
        out = []
        for name in VARIABLE_FIELDS:
            value = getattr(config, name)
            ok = varied[name].contains(value) if name in varied else _same(value, getattr(self.base, name))
            if not ok:
                allowed = varied[name].describe() if name in varied else f"{getattr(self.base, name)}"
                out.append(f"{name}={value:g} (trained on {allowed})" if isinstance(value, float)
                           else f"{name}={value} (trained on {allowed})")
        return out

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {f.name: f.to_dict() for f in self.fields}
        if self.base_share > 0.0:
            out["base_share"] = self.base_share
        return out

    @classmethod
    def from_dict(cls, base: EnvConfig, d: dict[str, Any] | None) -> "ConfigDistribution":
        fields = []
        d = dict(d or {})
        base_share = d.pop("base_share", 0.0)
        if isinstance(base_share, bool) or not isinstance(base_share, (int, float)):
            raise ValueError(f"base_share must be a number, got {base_share!r}")
        for name, spec in d.items():
            if name not in VARIABLE_FIELDS or not isinstance(spec, dict):
                raise ValueError(f"train_configs: cannot vary {name!r}")
            if "choices" in spec:
                fields.append(FieldRange(name, choices=tuple(spec["choices"])))
            else:
                low, high = spec["range"]
                fields.append(FieldRange(name, low=int(low), high=int(high)))
        return cls(base, tuple(fields), float(base_share))


def parse_distribution(items: Sequence[str], base: EnvConfig, base_share: float = 0.0) -> ConfigDistribution:
    """``--env`` items, each ``key=value``, ``key=low:high`` (integer fields) or ``key=v1,v2,...``,
    over ``base``. Fixed values replace the base's; varied ones become FieldRanges (checked by
    building an EnvConfig at each end / choice). UserError naming the key on bad input."""
    fixed: list[str] = []
    varied: list[FieldRange] = []
    defaults = {f.name: getattr(EnvConfig(), f.name) for f in dataclasses.fields(EnvConfig)}
    for item in items:
        key, sep, text = str(item).partition("=")
        key = key.strip().replace("-", "_")
        is_int = key in defaults and isinstance(defaults[key], int) and not isinstance(defaults[key], bool)
        if sep and "," in text:
            if key not in VARIABLE_FIELDS:
                raise UserError(f"--env {key}: only {', '.join(VARIABLE_FIELDS)} can take several values in train")
            values = parse_env_overrides([f"{key}={text}"], several=True)[key]
            varied.append(FieldRange(key, choices=tuple(values)))
        elif sep and is_int and ":" in text:
            if key not in VARIABLE_FIELDS:
                raise UserError(f"--env {key}: only {', '.join(VARIABLE_FIELDS)} can take a range in train")
            lo_text, _, hi_text = text.partition(":")
            try:
                lo, hi = int(lo_text), int(hi_text)
            except ValueError:
                raise UserError(f"--env {key}={text}: expected low:high, two integers") from None
            if lo > hi:
                raise UserError(f"--env {key}={text}: low must not exceed high")
            varied.append(FieldRange(key, low=lo, high=hi))
        else:
            fixed.append(item)
    names = [f.name for f in varied]
    if len(set(names)) != len(names):
        raise UserError(f"--env: {names} names a field twice")
    try:
        base = base.replace(**parse_env_overrides(fixed))
    except (TypeError, ValueError) as e:
        raise UserError(f"--env: {e}") from None
    for f in varied:  # every choice and both ends must be a valid EnvConfig on their own
        for value in (f.choices or (f.low, f.high)):
            try:
                base.replace(**{f.name: value})
            except ValueError as e:
                raise UserError(f"--env {f.name}={f.describe()}: {e}") from None
    if not (math.isfinite(base_share) and 0.0 <= base_share <= 1.0):
        raise UserError(f"--base-share must be in [0, 1], got {base_share}")
    if base_share > 0.0 and not varied:
        raise UserError("--base-share needs a distribution to share with (--env key=low:high or key=v1,v2,...)")
    return ConfigDistribution(base, tuple(varied), float(base_share))


TRAIN_STEPS_FLOOR = 100  # shortest training episode (a small arena with a large team)


def training_shape(config: EnvConfig, base: EnvConfig, num_envs: int) -> tuple[EnvConfig, int]:
    """A drawn configuration's training episode length and env count: ``base.max_steps`` (the
    ``--max-steps`` flag) at the paper's 625 cells per agent, scaled with the cells per agent as
    ``scaled_max_steps`` but within [TRAIN_STEPS_FLOOR, 2 · base.max_steps]; the env count keeps an
    update's agent-steps near ``num_envs · 4 · base.max_steps`` (within [2, 4 · num_envs])."""
    steps = scaled_max_steps(config, paper_steps=base.max_steps, floor=TRAIN_STEPS_FLOOR)
    steps = min(steps, 2 * base.max_steps)
    envs = int(round(num_envs * 4 * base.max_steps / (config.n_agents * steps)))
    envs = max(2, min(4 * num_envs, envs))
    latency = min(config.comm_latency, steps)
    return config.replace(max_steps=steps, comm_latency=latency), envs


class RolloutEnvs:
    """The batched env of each training update: the run's one env for a fixed configuration (as
    before distributions existed), else the env of the configuration drawn for that update (kept
    while the configuration repeats)."""

    def __init__(self, distribution: ConfigDistribution, num_envs: int, seed: int) -> None:
        from explore_viz.env import BatchedExplorationEnv

        self._make = BatchedExplorationEnv
        self.distribution, self.num_envs, self.seed = distribution, num_envs, seed
        self._key: tuple[Any, int] | None = None
        self.env = self._make(distribution.base, num_envs=num_envs, seed=seed, autoreset=True)
        self.config = distribution.base

    def for_update(self, update: int) -> tuple[EnvConfig, Any]:
        if not self.distribution.varied:
            return self.config, self.env
        drawn = self.distribution.for_update(self.seed, update)
        config, envs = training_shape(drawn, self.distribution.base, self.num_envs)
        key = (config, envs)
        if key != self._key:
            self.env = self._make(config, num_envs=envs, seed=self.seed, autoreset=True)
            self._key, self.config = key, config
        return self.config, self.env
