"""One environment for a comparison of policies (``evaluate``, ``simulate``'s table, ``sweep``'s
validation, the app's compare readout).

Every policy folder says what it was trained under (``policy.json``'s ``env_config``). A
comparison runs every policy in one environment, resolved field by field:

- the *condition* fields (:data:`CONDITION_FIELDS`: grid size, agents, ranges, comm knobs,
  coverage target, arena parameters, action mask) are taken where every folder agrees; where two
  folders disagree the comparison is refused in one line naming the field, the folders and their
  values, unless ``--env field=value`` settles it. A policy that then runs at a value outside its
  training condition is named (:attr:`Comparison.outside`), e.g. "trained with comm_loss 0.2,
  running at 0";
- the *reward* fields (:data:`REWARD_FIELDS`: the study case and the reward constants) change no
  dynamics and no metric: each policy keeps its own unless the command sets them (``--case``);
- the *protocol* fields (:data:`PROTOCOL_FIELDS`) are the command's own: evaluation ``max_steps``
  and the evaluation arenas (a policy's training generator, e.g. ``mix``, is not inherited).

A folder that was trained over a distribution of conditions (the general architecture's
``policy.json`` ``train_configs``) agrees with any value inside it: :func:`training_spans` is the
hook that reads it, one :class:`Span` per field.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

from explore_viz.env import EnvConfig
from explore_viz.errors import UserError

REWARD_FIELDS = ("study_case", "r_rep", "r_bou", "r_col", "r_ndi", "r_exp")
PROTOCOL_FIELDS = ("max_steps", "arena_generator")
CONDITION_FIELDS = tuple(f.name for f in dataclasses.fields(EnvConfig)
                         if f.name not in REWARD_FIELDS + PROTOCOL_FIELDS)


@dataclass(frozen=True)
class Span:
    """The values a field took in training beyond a single one (a general policy's distribution)."""

    text: str  # how a note names it: "2-8", "2.5, 5 or 10"
    contains: Callable[[Any], bool]

    @classmethod
    def of_values(cls, values: Sequence[Any]) -> "Span":
        listed = [value_text(v) for v in values]
        text = listed[0] if len(listed) == 1 else ", ".join(listed[:-1]) + " or " + listed[-1]
        return cls(text, lambda v: any(v == w for w in values))

    @classmethod
    def between(cls, low: float, high: float) -> "Span":
        return cls(f"{value_text(low)}-{value_text(high)}", lambda v: low <= v <= high)


def training_spans(meta: Mapping[str, Any]) -> dict[str, Span]:
    """The fields a policy folder says it runs anywhere in, each with its :class:`Span`.

    Hook for the general architecture (``policy.json`` ``"train_configs": {"n_agents": [2, 8],
    ...}``): return ``{field: Span.between(...) or Span.of_values(...)}`` for what its
    distribution covers. An ordinary folder was trained in one environment: no spans."""
    if not meta.get("train_configs"):
        return {}
    from explore_viz.learn.policy import training_distribution

    spans: dict[str, Span] = {}
    for f in training_distribution(dict(meta)).fields:
        text = Span.of_values(f.choices).text if f.choices else f"{f.low}-{f.high}"
        spans[f.name] = Span(text, f.contains)
    return spans


@dataclass(frozen=True)
class TrainedUnder:
    """What one policy folder was trained under: its own EnvConfig, and spans where it ran in many."""

    folder: str
    config: EnvConfig
    spans: Mapping[str, Span] = field(default_factory=dict)

    def accepts(self, name: str, value: Any) -> bool:
        span = self.spans.get(name)
        return span.contains(value) if span is not None else same(getattr(self.config, name), value)

    def trained_text(self, name: str) -> str:
        span = self.spans.get(name)
        return span.text if span is not None else value_text(getattr(self.config, name))


@dataclass(frozen=True)
class Outside:
    """A field where a policy runs outside its training condition."""

    field: str
    trained: str  # "0.2", or a span's text
    running: Any


@dataclass(frozen=True)
class Comparison:
    """The resolved environment of a comparison."""

    config: EnvConfig  # every policy's environment but for the reward fields (baselines run in it)
    environments: dict[str, EnvConfig]  # spec -> exactly what it runs in (its own study case and rewards)
    outside: dict[str, tuple[Outside, ...]]  # spec -> where it runs outside its training condition
    trained: dict[str, TrainedUnder]  # policy folders only

    def note(self, spec: str) -> str:
        """One line: "trained with comm_loss 0.2, running at 0" (empty when it runs as trained)."""
        return outside_note(self.outside.get(spec, ()))

    def header(self) -> list[str]:
        """Lines above a results table: the environment, each policy's study case, who runs
        outside its training condition."""
        lines = [f"environment (every policy): {describe(self.config)}"]
        cases = {spec: self.environments[spec].study_case for spec in self.trained}
        if set(cases.values()) <= {self.config.study_case}:
            lines.append(f"study case (rewards only): {self.config.study_case}, every policy")
        else:
            lines.append("study case (rewards only; each policy's own, baselines "
                         f"{self.config.study_case}): " + ", ".join(f"{s} {c}" for s, c in cases.items()))
        lines += [f"! {spec} runs outside its training condition: {self.note(spec)}"
                  for spec in self.environments if self.outside.get(spec)]
        return lines

    def record(self, spec: str) -> dict[str, Any]:
        """What results files keep of one policy: the environment it ran in and its study case."""
        outside = self.outside.get(spec, ())
        return {"study_case": self.environments[spec].study_case if spec in self.trained else None,
                "env_config": self.environments[spec].to_dict(),
                "outside_training": [dataclasses.asdict(o) for o in outside], "note": outside_note(outside)}


def same(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isclose(a, b, abs_tol=1e-12)
    return tuple(a) == tuple(b) if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)) else a == b


def value_text(v: Any) -> str:
    """A value as ``--env`` spells it: 0.2, 0, 0.1:0.3, true."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (tuple, list)):
        return ":".join(value_text(x) for x in v)
    return str(v)


def outside_note(outside: Sequence[Outside]) -> str:
    if not outside:
        return ""
    names = ", ".join(f"{o.field} {o.trained}" for o in outside)
    return f"trained with {names}, running at " + ", ".join(value_text(o.running) for o in outside)


def describe(config: EnvConfig) -> str:
    """The condition in a line: grid, agents, ranges, target, and every other field off its default."""
    default = EnvConfig()
    shown = ("grid_size", "n_agents", "detection_range", "comm_range", "coverage_target")
    rest = [f"{k} {value_text(getattr(config, k))}" for k in CONDITION_FIELDS + ("arena_generator",)
            if k not in shown and not same(getattr(config, k), getattr(default, k))]
    return ", ".join([f"{config.grid_size}x{config.grid_size} grid", f"{config.n_agents} agents",
                      f"r_d {value_text(config.detection_range)} m", f"r_c {value_text(config.comm_range)} m",
                      f"coverage target {value_text(config.coverage_target)}", f"max_steps {config.max_steps}",
                      *rest])


def with_env(config: EnvConfig, changes: Mapping[str, Any]) -> EnvConfig:
    """``config`` with ``changes`` (``--env`` items); an out-of-range value is a one-line
    UserError naming it."""
    try:
        return config.replace(**changes)
    except (TypeError, ValueError) as e:
        raise UserError(f"--env {', '.join(f'{k}={v}' for k, v in changes.items())}: {e}") from None


def trained_under(folder: str) -> TrainedUnder:
    """A policy folder's training condition (``policy.json``; a folder without ``env_config``
    has the defaults with its grid size, agents and study case)."""
    from explore_viz.learn.policy import read_policy_meta

    meta = read_policy_meta(folder)
    return trained_under_meta(folder, meta)


def trained_under_meta(folder: str, meta: Mapping[str, Any]) -> TrainedUnder:
    try:
        if meta.get("env_config"):
            config = EnvConfig.from_dict(dict(meta["env_config"]))
        else:
            config = EnvConfig(grid_size=int(meta["grid_size"]), n_agents=int(meta["n_agents"]),
                               study_case=int(meta.get("study_case") or EnvConfig().study_case))
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"policy {folder}: bad env_config in policy.json ({e})") from None
    return TrainedUnder(folder, config, training_spans(meta))


def resolve(specs: Sequence[str], settled: Mapping[str, Any] | None = None, swept: Iterable[str] = (),
            command: Mapping[str, Any] | None = None, baseline: Mapping[str, Any] | None = None,
            trained: Mapping[str, TrainedUnder] | None = None) -> Comparison:
    """One environment for ``specs`` (policy folders and baselines).

    ``settled``: ``--env`` fields set once (they settle a disagreement); ``swept``: fields a sweep
    sets value by value (never refused, never marked); ``command``: fields the command sets for
    every policy (``max_steps``, ``study_case`` from ``--case``, ``arena_generator`` defaults to the
    evaluation arenas); ``baseline``: condition values when no folder gives one (``--grid-size``,
    ``--agents``); ``trained``: training conditions already read (default: each folder's policy.json)."""
    from explore_viz.learn.policy import is_baseline, is_user_policy

    settled, swept, command, baseline = dict(settled or {}), set(swept), dict(command or {}), dict(baseline or {})
    folders = list(dict.fromkeys(s for s in specs if not is_baseline(s) and not is_user_policy(s)))
    under = {s: (trained or {}).get(s) or trained_under(s) for s in folders}
    default = EnvConfig()
    values: dict[str, Any] = {}
    for name in CONDITION_FIELDS:
        pinned = {s: getattr(t.config, name) for s, t in under.items() if name not in t.spans}
        fallback = next(iter(pinned.values()), None)
        if fallback is None:
            spanned = [getattr(t.config, name) for t in under.values()]  # every folder spans it: the first's own
            fallback = baseline.get(name, spanned[0] if spanned else getattr(default, name))
        if name in settled or name in swept:
            values[name] = fallback  # the command sets it below (or a sweep, value by value)
            continue
        distinct: list[Any] = []
        for v in pinned.values():
            distinct += [] if any(same(v, w) for w in distinct) else [v]
        refusing = [s for s, t in under.items() if not t.accepts(name, fallback)]
        if len(distinct) > 1 or refusing:
            listed = ", ".join(f"{s} {t.trained_text(name)}" for s, t in under.items())
            raise UserError(f"the policies disagree on {name} ({listed}): settle it with --env {name}=VALUE")
        values[name] = fallback
    cases = {t.config.study_case for t in under.values()}
    shared_case = command.get("study_case", cases.pop() if len(cases) == 1 else default.study_case)
    protocol = {"arena_generator": default.arena_generator, **{k: v for k, v in command.items() if k != "study_case"}}
    try:
        base = EnvConfig(**values, **protocol, study_case=shared_case)
    except (TypeError, ValueError) as e:
        raise UserError(str(e)) from None
    config = with_env(base, settled)
    forced_rewards = {k: getattr(config, k) for k in REWARD_FIELDS if k in settled or k in command}
    environments: dict[str, EnvConfig] = {}
    outside: dict[str, tuple[Outside, ...]] = {}
    for spec in specs:
        t = under.get(spec)
        if t is None:
            environments[spec] = config
            continue
        rewards = {k: getattr(t.config, k) for k in REWARD_FIELDS}
        environments[spec] = config.replace(**{**rewards, **forced_rewards})
        outside[spec] = tuple(Outside(k, t.trained_text(k), getattr(config, k)) for k in CONDITION_FIELDS
                              if k not in swept and not t.accepts(k, getattr(config, k)))
    return Comparison(config, environments, {s: o for s, o in outside.items() if o}, under)


def disagreements(pairs: Iterable[tuple[Any, str]]) -> dict[str, str]:
    """``(group, folder)`` pairs -> ``{group: how its folders disagree on their environment}``,
    for the groups that do (e.g. a sweep's trials per case); folders without a policy.json are left out."""
    groups: dict[str, list[str]] = {}
    for group, folder in pairs:
        if (Path(folder) / "policy.json").is_file():  # a trial that failed before its first policy
            groups.setdefault(str(group), []).append(folder)
    out: dict[str, str] = {}
    for group, folders in sorted(groups.items()):
        try:
            resolve(folders)
        except UserError as e:
            out[group] = str(e).split(": settle it")[0]
    return out


def running_note(meta: Mapping[str, Any] | None, running: EnvConfig) -> str:
    """The app's one-line note for a loaded policy (its ``meta``) running in ``running``: empty
    when it runs in its training condition (or has no policy.json: a baseline)."""
    if not meta or "grid_size" not in meta:
        return ""
    t = trained_under_meta(str(meta.get("folder", "policy")), meta)
    return outside_note([Outside(k, t.trained_text(k), getattr(running, k)) for k in CONDITION_FIELDS
                         if not t.accepts(k, getattr(running, k))])


__all__ = ["CONDITION_FIELDS", "REWARD_FIELDS", "PROTOCOL_FIELDS", "Span", "training_spans", "TrainedUnder",
           "Outside", "Comparison", "resolve", "disagreements", "trained_under", "trained_under_meta", "with_env",
           "describe", "value_text", "outside_note", "running_note"]
