"""A policy from the user's own Python: ``--policy FILE.py:NAME`` or ``--policy package.module:NAME``.

``NAME(config: EnvConfig)`` returns an object with ``reset(seed: int) -> None`` (called at the
start of each episode) and ``act(observations) -> dict[str, int]`` (PettingZoo parallel
observations: ``{"agent_0": {"observation": uint8[3, n, n], "action_mask": int8[10]}, ...}``);
an optional ``act_batch(obs uint8[B, N, 3, n, n], masks int8[B, N, 10]) -> int[B, N]`` is used
for batched envs when present (one object then serves every env of the batch).

Without ``act_batch``, a batched env (evaluation blocks) gets one object per env slot, each made
by ``NAME(config)`` and reset with the episode's seed: an evaluated episode is exactly the
policy stepped by hand in ``ExplorationEnv`` on the same arena, starts and seed.

This runs the user's code, so a spec is taken only from the command line (never from a file or
a field the app is sent). Every failure is one ``UserError`` line naming the spec (its file),
and, for a bad action, the agent and the value.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import re
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

from explore_viz.env import EnvConfig
from explore_viz.env.grid import N_ACTIONS
from explore_viz.errors import UserError

_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
_modules: dict[tuple[str, int], Any] = {}  # (resolved file, mtime_ns) -> module: one import per file version


def user_policy_spec(spec: object) -> tuple[str, str] | None:
    """``(FILE.py or module path, NAME)`` when ``spec`` names user code, else None. Check
    baselines first: ``frontier:comm=2`` is a baseline (its part after ':' is no identifier)."""
    target, sep, name = str(spec).rpartition(":")
    if not sep or not name.isidentifier():
        return None
    if target.endswith(".py") or _DOTTED.fullmatch(target):
        return target, name
    return None


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _import_file(spec: str, file: str) -> Any:
    p = Path(file).expanduser()
    if not p.is_file():
        raise UserError(f"policy {spec}: {p} does not exist" if not p.exists() else f"policy {spec}: {p} is not a file")
    resolved = p.resolve()
    key = (str(resolved), resolved.stat().st_mtime_ns)
    if key in _modules:
        return _modules[key]
    name = "explore_viz_user_policy_" + hashlib.sha1(str(resolved).encode()).hexdigest()[:12]
    module_spec = importlib.util.spec_from_file_location(name, resolved)
    if module_spec is None or module_spec.loader is None:
        raise UserError(f"policy {spec}: {p} cannot be imported as Python")
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[name] = module  # dataclasses and pickling look their module up there
    try:
        module_spec.loader.exec_module(module)
    except Exception as e:  # the user's code: any error becomes one line
        sys.modules.pop(name, None)
        raise UserError(f"policy {spec}: importing {p} raised {_one_line(e)}") from None
    _modules[key] = module
    return module


def _import_module(spec: str, dotted: str) -> Any:
    try:
        return importlib.import_module(dotted)
    except ModuleNotFoundError as e:
        if e.name and (dotted == e.name or dotted.startswith(e.name + ".")):
            raise UserError(f"policy {spec}: no module named {dotted!r} (or give FILE.py:NAME)") from None
        raise UserError(f"policy {spec}: importing {dotted} raised {_one_line(e)}") from None
    except Exception as e:
        raise UserError(f"policy {spec}: importing {dotted} raised {_one_line(e)}") from None


def load_factory(spec: str) -> Callable[[EnvConfig], Any]:
    """The callable ``NAME`` of a user spec (UserError naming the file when missing)."""
    parsed = user_policy_spec(spec)
    if parsed is None:
        raise UserError(f"policy {spec}: expected FILE.py:NAME or package.module:NAME")
    target, name = parsed
    module = _import_file(spec, target) if target.endswith(".py") else _import_module(spec, target)
    factory = getattr(module, name, None)
    if factory is None:
        raise UserError(f"policy {spec}: {target} has no {name!r}")
    if not callable(factory):
        raise UserError(f"policy {spec}: {target}'s {name!r} is not callable (a class or function taking the EnvConfig)")
    return factory


class UserPolicy:
    """A user's policy object behind the interface every caller uses (``act``, ``act_batch``,
    ``reset(envs)``), checking what the user's code returns."""

    study_case: int | None = None

    def __init__(self, spec: str, factory: Callable[[EnvConfig], Any], config: EnvConfig, seed: int = 0) -> None:
        self.name, self.spec = spec, spec
        self.n_agents = config.n_agents
        self.agents = config.agent_names
        self.config, self.seed = config, int(seed)
        self._factory = factory
        first = self._make()
        self.batched = callable(getattr(first, "act_batch", None))
        self._slots: list[Any] = [first]  # one object per env slot unless it has act_batch

    def _make(self) -> Any:
        try:
            obj = self._factory(self.config)
        except Exception as e:
            raise UserError(f"policy {self.spec}: {self.spec.rpartition(':')[2]}(config) raised {_one_line(e)}") from None
        for method in ("reset", "act"):
            if not callable(getattr(obj, method, None)):
                raise UserError(f"policy {self.spec}: the object {self.spec.rpartition(':')[2]}(config) returns "
                                f"has no {method}() method")
        return obj

    def _slot(self, b: int) -> Any:
        if self.batched:
            return self._slots[0]
        while len(self._slots) <= b:  # a new slot's object starts an episode like the others
            obj = self._make()
            self._reset(obj, self.seed)
            self._slots.append(obj)
        return self._slots[b]

    def _reset(self, obj: Any, seed: int) -> None:
        try:
            obj.reset(int(seed))
        except Exception as e:
            raise UserError(f"policy {self.spec}: reset({seed}) raised {_one_line(e)}") from None

    def reset(self, envs: np.ndarray | None = None) -> None:
        """New episodes in ``envs`` (default: all): each object is reset with the policy's seed."""
        if self.batched or envs is None:
            for obj in self._slots:
                self._reset(obj, self.seed)
            return
        for b in np.asarray(envs).ravel().tolist():
            if b < len(self._slots):
                self._reset(self._slots[b], self.seed)

    def begin_episode(self, slot: int, seed: int) -> None:
        """Slot ``slot`` of a batched env starts an episode seeded ``seed``: reset(seed) its object."""
        if not self.batched:
            self._reset(self._slot(slot), seed)

    def _checked(self, actions: Any) -> dict[str, int]:
        if not isinstance(actions, dict):
            raise UserError(f"policy {self.spec}: act returned {type(actions).__name__}, expected a dict agent -> action")
        out = {}
        for a in self.agents:
            if a not in actions:
                raise UserError(f"policy {self.spec}: act returned no action for {a}")
            out[a] = self._action(a, actions[a])
        return out

    def _action(self, agent: str, value: Any) -> int:
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
        if not ok or not 0 <= int(value) < N_ACTIONS:
            raise UserError(f"policy {self.spec}: action {value!r} for {agent} is not an integer 0-{N_ACTIONS - 1}")
        return int(value)

    def act(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
        try:
            actions = self._slots[0].act(observations)
        except Exception as e:
            raise UserError(f"policy {self.spec}: act raised {_one_line(e)}") from None
        return self._checked(actions)

    def act_batch(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        B, N = obs.shape[:2]
        if self.batched:
            try:
                out = np.asarray(self._slots[0].act_batch(obs.copy(), masks.copy()))
            except Exception as e:
                raise UserError(f"policy {self.spec}: act_batch raised {_one_line(e)}") from None
            if out.shape != (B, N) or out.dtype.kind not in "iu":
                raise UserError(f"policy {self.spec}: act_batch returned {out.dtype} {list(out.shape)}, "
                                f"expected integers [{B}, {N}]")
            bad = np.argwhere((out < 0) | (out >= N_ACTIONS))
            if len(bad):
                b, k = bad[0].tolist()
                raise UserError(f"policy {self.spec}: action {int(out[b, k])} for agent_{k} (env {b}) "
                                f"is not an integer 0-{N_ACTIONS - 1}")
            return out.astype(np.int64)
        result = np.zeros((B, N), dtype=np.int64)
        for b in range(B):
            observations = {a: {"observation": obs[b, k].copy(), "action_mask": masks[b, k].copy()}
                            for k, a in enumerate(self.agents)}
            try:
                actions = self._slot(b).act(observations)
            except Exception as e:
                raise UserError(f"policy {self.spec}: act raised {_one_line(e)}") from None
            checked = self._checked(actions)
            result[b] = [checked[a] for a in self.agents]
        return result


def load_user_policy(spec: str, config: EnvConfig, seed: int = 0) -> UserPolicy:
    """``UserPolicy`` of a ``FILE.py:NAME`` / ``package.module:NAME`` spec for ``config``."""
    return UserPolicy(str(spec), load_factory(str(spec)), config, seed=seed)
