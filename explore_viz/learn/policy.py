"""Policies usable wherever one is needed (app, recorder, robots, evaluation).

``load_policy(spec, config, seed)`` with spec a policy folder, a baseline: ``"frontier"``,
``"coordinated"`` or ``"random"``, or the user's code: ``FILE.py:NAME`` / ``package.module:NAME``
(:mod:`explore_viz.learn.user_policy`). The two frontier baselines take ``comm`` every 5 steps while
linked; ``"frontier:comm=2"`` / ``"coordinated:comm=never"`` set the period (steps, or never).
Every policy acts on observations only, through two entry points:

* ``act(observations: dict[agent, {"observation", "action_mask"}]) -> dict[agent, int]``
  (one ExplorationEnv / TurtleBotEnv step);
* ``act_batch(obs uint8[B, N, 3, n, n], masks int8[B, N, 10]) -> int64[B, N]`` (a batched env), with
  ``reset(envs=None)`` to start new episodes in some or all envs.

A policy folder (docs/design.md "Files"): ``agent_<k>.safetensors`` per agent (actor weights, float32
or float16 — loading restores float32) and ``policy.json``::

    {"format": "explore-viz-policy", "version": 1, "arch": "compact", "grid_size": 50,
     "n_agents": 4, "study_case": 4, "env_config": {...EnvConfig...},
     "training": {"command", "seed", "agent_steps", "episodes", "updates", "wall_clock_s", "happo": {...}},
     "evaluation": {...results it was shipped with...}}
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Protocol, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from explore_viz.env import EnvConfig
from explore_viz.env.config import MAX_GRID_SIZE, STUDY_CASES
from explore_viz.env.grid import random_actions
from explore_viz.errors import UserError
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn.baselines import DEFAULT_COMM_EVERY as DEFAULT_COMM_EVERY  # re-exported
from explore_viz.learn.baselines import CoordinatedBatch, FrontierBatch
from explore_viz.learn.configs import ConfigDistribution
from explore_viz.learn.encoding import comm_phases, memory_size, module_device
from explore_viz.learn.memory import CommClock
from explore_viz.learn.networks import ARCHS, SHARED_ARCHS, build_actor
from explore_viz.learn.user_policy import load_user_policy, user_policy_spec

POLICY_FORMAT = "explore-viz-policy"
POLICY_VERSION = 1
BUILTIN = ("frontier", "coordinated", "random")


def baseline_spec(spec: str | os.PathLike) -> tuple[str, dict[str, Any]] | None:
    """``(name, options)`` of a baseline spec such as ``"coordinated"`` or ``"frontier:comm=2"``
    (options: ``comm_every``, an int or None for ``comm=never``); None when ``spec`` names no
    baseline (a policy folder). A bad option raises ``UserError``."""
    s = str(spec)
    name, sep, rest = s.partition(":")
    if name not in BUILTIN:
        return None
    options: dict[str, Any] = {}
    if sep:
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if name == "random" or key != "comm" or not eq:
                raise UserError(f"policy {s!r}: unknown option {item!r} (frontier and coordinated take "
                                "comm=N or comm=never, e.g. frontier:comm=2)")
            if value == "never":
                options["comm_every"] = None
            elif value.isdigit() and int(value) >= 1:
                options["comm_every"] = int(value)
            else:
                raise UserError(f"policy {s!r}: comm must be a positive number of steps or 'never', got {value!r}")
    return name, options


def is_user_policy(spec: str | os.PathLike) -> bool:
    """True when ``spec`` names the user's code (``FILE.py:NAME``, ``package.module:NAME``)."""
    return baseline_spec(spec) is None and user_policy_spec(spec) is not None


def is_baseline(spec: str | os.PathLike) -> bool:
    """True when ``spec`` names a baseline (with or without options) rather than a policy folder."""
    return baseline_spec(spec) is not None


class Policy(Protocol):
    name: str
    n_agents: int

    def reset(self, envs: np.ndarray | None = None) -> None: ...

    def act(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]: ...

    def act_batch(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray: ...


def _stack_observations(observations: dict[str, dict[str, np.ndarray]], n_agents: int) -> tuple[list[str], np.ndarray, np.ndarray]:
    agents = sorted(observations, key=lambda a: int(a.rsplit("_", 1)[-1]) if a.rsplit("_", 1)[-1].isdigit() else a)
    if len(agents) != n_agents:
        raise UserError(f"the policy controls {n_agents} agents, the environment has {len(agents)}")
    obs = np.stack([np.asarray(observations[a]["observation"], dtype=np.uint8) for a in agents])[None]
    masks = np.stack([np.asarray(observations[a]["action_mask"], dtype=np.int8) for a in agents])[None]
    return agents, obs, masks


class _BasePolicy:
    name = "policy"
    n_agents = 0
    study_case: int | None = None  # the reward case a trained policy was trained under
    warning: str | None = None  # one line when the policy runs outside what it was trained on
    shared = False  # one actor for any number of agents

    def act(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
        agents, obs, masks = _stack_observations(observations, len(observations) if self.shared else self.n_agents)
        actions = self.act_batch(obs, masks)[0]
        return {a: int(actions[k]) for k, a in enumerate(agents)}

    def reset(self, envs: np.ndarray | None = None) -> None:
        pass

    def act_batch(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


class RandomPolicy(_BasePolicy):
    """Uniform over each agent's allowed actions (action mask)."""

    def __init__(self, n_agents: int, seed: int = 0) -> None:
        self.name, self.n_agents = "random", n_agents
        self.rng = np.random.default_rng(seed)

    def act_batch(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        return random_actions(masks, self.rng)


class FrontierPolicy(_BasePolicy):
    """Decentralized nearest-frontier (see baselines.py); memory per env and agent."""

    batch_type: type[FrontierBatch] = FrontierBatch

    def __init__(self, n_agents: int, seed: int = 0, comm_every: int | None = DEFAULT_COMM_EVERY,
                 name: str = "frontier") -> None:
        self.name, self.n_agents = name, n_agents
        self.seed, self.comm_every = seed, comm_every
        self._batch: FrontierBatch | None = None

    def _ensure(self, num_envs: int) -> FrontierBatch:
        if self._batch is None or self._batch.B != num_envs:
            self._batch = self.batch_type(num_envs, self.n_agents, seed=self.seed, comm_every=self.comm_every)
        return self._batch

    def reset(self, envs: np.ndarray | None = None) -> None:
        if self._batch is not None:
            self._batch.reset(envs)

    def act_batch(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        return self._ensure(obs.shape[0]).act(obs, masks)


class CoordinatedPolicy(FrontierPolicy):
    """Decentralized coordinated frontier exploration (Burgard et al.; see baselines.py)."""

    batch_type = CoordinatedBatch

    def __init__(self, n_agents: int, seed: int = 0, comm_every: int | None = DEFAULT_COMM_EVERY,
                 name: str = "coordinated") -> None:
        super().__init__(n_agents, seed=seed, comm_every=comm_every, name=name)


class NetworkPolicy(_BasePolicy):
    """One actor per agent, or one shared by all (``shared``: any number of agents, n_agents set
    by the env it runs in); samples from the masked categorical (or argmax if deterministic).
    Acts on the device the actors are on (observations go there, actions come back as numpy)."""

    def __init__(self, actors: Sequence[torch.nn.Module], arch: str, name: str = "network",
                 deterministic: bool = False, seed: int = 0, meta: dict[str, Any] | None = None,
                 n_agents: int | None = None) -> None:
        self.actors = list(actors)
        for a in self.actors:
            a.eval()
        self.shared = arch in SHARED_ARCHS
        self.arch, self.name = arch, name
        self.n_agents = int(n_agents) if self.shared and n_agents else len(self.actors)
        self.deterministic = deterministic
        self.device = module_device(self.actors[0])
        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        self.meta = meta or {}
        case = self.meta.get("study_case")
        self.study_case = int(case) if case in STUDY_CASES else None

        self.clock: CommClock | None = None  # an actor with memory: its comm clock per env and agent

    def reset(self, envs: np.ndarray | None = None) -> None:
        if self.clock is not None:
            self.clock.reset(envs)

    @torch.no_grad()
    def act_batch(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        o = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.uint8)).to(self.device)
        m = torch.from_numpy(np.ascontiguousarray(masks, dtype=np.int8)).to(self.device)
        memory = None
        if memory_size(self.actors[0]):
            if self.clock is None or self.clock.since.shape != o.shape[:2]:
                self.clock = CommClock(o.shape[0], o.shape[1], comm_phases(self.actors[0]))
            memory = torch.from_numpy(self.clock.features()).to(self.device)
        if self.shared:  # every agent through the one actor, in one pass
            B, N = o.shape[:2]
            flat_memory = None if memory is None else memory.flatten(0, 1)
            logits = self.actors[0](o.flatten(0, 1), m.flatten(0, 1), flat_memory)
            if self.deterministic:
                picked = logits.argmax(-1)
            else:
                picked = torch.multinomial(F.softmax(logits, -1), 1, generator=self.gen).squeeze(-1)
            actions = picked.view(B, N).cpu().numpy().astype(np.int64)
            if self.clock is not None:
                self.clock.update(actions)
            return actions
        out = []
        for k, actor in enumerate(self.actors):
            logits = actor(o[:, k], m[:, k]) if memory is None else actor(o[:, k], m[:, k], memory[:, k])
            if self.deterministic:
                out.append(logits.argmax(-1))
            else:
                out.append(torch.multinomial(F.softmax(logits, -1), 1, generator=self.gen).squeeze(-1))
        actions = torch.stack(out, 1).cpu().numpy().astype(np.int64)
        if self.clock is not None:
            self.clock.update(actions)
        return actions


# ---------------------------------------------------------------------------------------------
# policy folders


def save_policy_folder(path: str | Path, actors: Sequence[torch.nn.Module], arch: str, env_config: EnvConfig,
                       training: dict[str, Any] | None = None, evaluation: dict[str, Any] | None = None,
                       half: bool = False, train_configs: dict[str, Any] | None = None) -> Path:
    """Write agent_<k>.safetensors + policy.json (each file atomically). A shared architecture
    writes its one actor as agent_0.safetensors, ``"shared_actor": true`` and, in
    ``train_configs``, the configurations it was trained on (configs.ConfigDistribution.to_dict,
    around ``env_config``)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    for k, actor in enumerate(actors):
        ckpt.save_tensors_atomic(path / f"agent_{k}.safetensors", ckpt.module_tensors(actor, half=half),
                                 metadata={"arch": arch, "agent": f"agent_{k}"})
    meta = {
        "format": POLICY_FORMAT, "version": POLICY_VERSION, "arch": arch,
        "grid_size": env_config.grid_size, "n_agents": env_config.n_agents, "study_case": env_config.study_case,
        "env_config": env_config.to_dict(), "training": training or {}, "evaluation": evaluation or {},
    }
    if arch in SHARED_ARCHS:
        meta["shared_actor"] = True
        meta["train_configs"] = train_configs or {}
    ckpt.save_json_atomic(path / "policy.json", meta)
    return path


def read_policy_meta(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_dir():
        raise UserError(f"policy {path}: no such folder (or use 'frontier' / 'coordinated' / 'random')")
    meta = ckpt.load_json(path / "policy.json")
    where = path / "policy.json"
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise UserError(f"{where}: not an explore-viz policy file")
    for key in ("arch", "grid_size", "n_agents"):
        if key not in meta:
            raise UserError(f"{where}: lacks '{key}'")
    if meta["arch"] not in ARCHS:
        raise UserError(f"{where}: unknown architecture {meta['arch']!r} (known: {', '.join(ARCHS)})")
    for key in ("grid_size", "n_agents"):
        value = meta[key]
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise UserError(f"{where}: '{key}' must be a positive integer, got {json.dumps(value)}")
    if meta["grid_size"] > MAX_GRID_SIZE:
        raise UserError(f"{where}: 'grid_size' must be at most {MAX_GRID_SIZE}, got {meta['grid_size']}")
    case = meta.get("study_case")
    if case is not None and (isinstance(case, bool) or case not in STUDY_CASES):
        raise UserError(f"{where}: 'study_case' must be one of {', '.join(map(str, STUDY_CASES))}, "
                        f"got {json.dumps(case)}")
    env_config = meta.get("env_config")
    if env_config is not None:
        if not isinstance(env_config, dict):
            raise UserError(f"{where}: 'env_config' must be an object")
        try:
            config = EnvConfig.from_dict(env_config)
        except (TypeError, ValueError) as e:
            raise UserError(f"{where}: bad env_config ({e})") from None
        for key, field in (("grid_size", "grid_size"), ("n_agents", "n_agents"), ("study_case", "study_case")):
            if key in meta and meta[key] != getattr(config, field):
                raise UserError(f"{where}: '{key}' is {meta[key]} but env_config says {getattr(config, field)}")
    return meta


def training_distribution(meta: dict[str, Any]) -> ConfigDistribution:
    """The configurations a policy was trained on: its env_config, with ``train_configs``' fields
    varied for a shared-actor policy."""
    base = EnvConfig.from_dict(meta["env_config"]) if meta.get("env_config") else EnvConfig(
        grid_size=int(meta["grid_size"]), n_agents=int(meta["n_agents"]))
    try:
        return ConfigDistribution.from_dict(base, meta.get("train_configs"))
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"policy.json: bad train_configs ({e})") from None


def outside_training(path: str | Path, meta: dict[str, Any], config: EnvConfig) -> str | None:
    """One warning line when a shared-actor policy runs outside the configurations it was trained
    on (it still runs), else None."""
    fields = training_distribution(meta).outside(config)
    if not fields:
        return None
    return f"warning: policy {path} runs outside its training configurations: {'; '.join(fields)}"


def load_actors(path: str | Path, config: EnvConfig | None = None, arch: str | None = None) -> tuple[list[torch.nn.Module], dict[str, Any]]:
    """Actors of a policy folder, checked against the config (grid size, agent count) and arch.
    A shared-actor policy (``general``) runs at any grid size and team size: one actor."""
    path = Path(path)
    meta = read_policy_meta(path)
    if meta["arch"] in SHARED_ARCHS:
        if config is not None and config.grid_size < 8:
            raise UserError(f"policy {path} needs a grid of at least 8x8 cells, the environment is "
                            f"{config.grid_size}x{config.grid_size}")
        actor = build_actor(meta["arch"], int(meta["grid_size"]))
        ckpt.load_module_tensors(actor, ckpt.load_tensors(path / "agent_0.safetensors"), "",
                                 f"{path}/agent_0.safetensors")
        if arch is not None and arch != meta["arch"]:
            raise UserError(f"policy {path} has architecture {meta['arch']!r}, expected {arch!r}")
        return [actor], meta
    if config is not None:
        if int(meta["grid_size"]) != config.grid_size:
            raise UserError(f"policy {path} was trained on a {meta['grid_size']}x{meta['grid_size']} grid, "
                            f"the environment is {config.grid_size}x{config.grid_size}")
        if int(meta["n_agents"]) != config.n_agents:
            raise UserError(f"policy {path} controls {meta['n_agents']} agents, the environment has {config.n_agents}")
    if arch is not None and arch != meta["arch"]:
        raise UserError(f"policy {path} has architecture {meta['arch']!r}, expected {arch!r}")
    actors = []
    for k in range(int(meta["n_agents"])):
        actor = build_actor(meta["arch"], int(meta["grid_size"]))
        ckpt.load_module_tensors(actor, ckpt.load_tensors(path / f"agent_{k}.safetensors"), "",
                                 f"{path}/agent_{k}.safetensors")
        actors.append(actor)
    return actors, meta


def load_policy(spec: str | os.PathLike, config: EnvConfig | None = None, seed: int = 0,
                deterministic: bool = False) -> _BasePolicy:
    """A policy by baseline spec ("frontier", "coordinated", "random", "frontier:comm=2", ...; see
    :func:`baseline_spec`) or policy folder path."""
    config = config or EnvConfig()
    s = str(spec)
    baseline = baseline_spec(s)
    if baseline is not None:
        name, options = baseline
        if name == "random":
            return RandomPolicy(config.n_agents, seed=seed)
        cls = CoordinatedPolicy if name == "coordinated" else FrontierPolicy
        return cls(config.n_agents, seed=seed, name=s, **options)
    if user_policy_spec(s) is not None:
        return load_user_policy(s, config, seed=seed)  # type: ignore[return-value]
    actors, meta = load_actors(s, config)
    # A few observations per call: one thread is fastest, and far faster than two when other
    # processes share the cores (OpenMP workers spin).
    torch.set_num_threads(1)
    name = Path(s).name or s
    policy = NetworkPolicy(actors, meta["arch"], name=name, deterministic=deterministic, seed=seed, meta=meta,
                           n_agents=config.n_agents)
    policy.warning = outside_training(s, meta, config) if policy.shared else None
    return policy


def run_study_case(requested: int | None, policy: Any) -> int:
    """The study case to run ``policy`` under: the one asked for, else the one it was trained
    under (``policy.json``), else 4 (baselines, manual control)."""
    if requested is not None:
        return int(requested)
    return getattr(policy, "study_case", None) or 4


def available_policies(policies_dir: str | os.PathLike | None = "policies") -> list[str]:
    """Policy folders under ``policies_dir`` (those holding a policy.json) + the baselines."""
    found = []
    root = Path(policies_dir) if policies_dir is not None else None
    if root is not None and root.is_dir():
        found = sorted(str(p) for p in root.iterdir() if (p / "policy.json").is_file())
    return found + list(BUILTIN)
