"""``explore-viz sweep``: many ``train`` runs as Ray Tune trials, each ending with a validation evaluation.

One trial per combination of ``--case``, ``--seed`` and every ``--set KEY=V1,V2`` (KEY a field of
TrainArgs). A trial runs ``train.run_train`` itself (the same loop as ``explore-viz train``): it
reports every update's stats to Tune and, at each training checkpoint, the policy folder through
Tune's checkpoint API, so Tune can restart it on another node from its last checkpoint. It ends with
``evaluate`` on VALIDATION_SEED arenas (never seed 0, the test arenas).

Sweep folder ``OUT``::

    OUT/<trial>/            an ordinary policy folder per trial (train.csv, train.png, checkpoint/)
    OUT/sweep.json          the plan, then one row per trial and the best trial per case
    OUT/sweep.md            the same as a table
    OUT/.tune/              Tune's experiment state (``--resume`` continues from it)

Embedded by default (Ray starts inside the command); ``--address`` joins a cluster (see
ray_cluster). On a cluster ``OUT`` should be on a file system every node sees.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import shutil
import sys
import time
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import tyro

from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_text
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn.evaluate import VALIDATION_SEED
from explore_viz.learn.networks import check_arch
from explore_viz.learn.train import TrainArgs, env_config_of, happo_config_of, run_train

EXPERIMENT = "sweep"  # Tune experiment name under OUT/.tune
# Fields the sweep sets itself (its own flags, or fixed for a trial).
NOT_SETTABLE = ("case", "seed", "out", "resume", "progress", "minutes", "eval_episodes")


@dataclass
class SweepArgs:
    """explore-viz sweep: one Ray Tune trial of `train` per combination of cases, seeds and --set values."""

    case: Annotated[list[int], tyro.conf.arg(metavar="K [K ...]")] = field(default_factory=lambda: [4])
    """study cases to train"""
    seed: Annotated[list[int], tyro.conf.arg(metavar="S [S ...]")] = field(default_factory=lambda: [0])
    """training seeds"""
    out: Annotated[Path, tyro.conf.arg(metavar="DIR")] = Path("runs/sweep")
    """folder of the sweep: one policy folder per trial, sweep.md, sweep.json"""
    set: Annotated[list[str], tyro.conf.UseAppendAction, tyro.conf.arg(metavar="KEY=V1,V2", help_behavior_hint="")] = field(
        default_factory=list)
    """a train option and its values to sweep; repeatable"""
    address: Annotated[str | None, tyro.conf.arg(metavar="ADDRESS", help_behavior_hint="(default: start Ray inside this command)")] = None
    """auto | HOST:PORT | ray://HOST:PORT"""
    cpus_per_trial: float = 1.0  # CPUs Ray reserves for a trial (its torch threads unless --set threads=...)
    gpus_per_trial: float = 0.0  # GPUs Ray reserves for a trial
    minutes: Annotated[float | None, tyro.conf.arg(metavar="M", help_behavior_hint="(default: no limit)")] = None
    """wall-clock budget of each trial's training"""
    resume: bool = False  # continue the interrupted sweep in --out
    val_episodes: int = 20  # validation evaluation at the end of each trial (seed 1 arenas)
    val_max_steps: int = 1000  # episode length of the validation
    num_cpus: Annotated[int | None, tyro.conf.arg(metavar="N", help_behavior_hint="(default: all)")] = None
    """embedded Ray only: CPUs it may use"""


# ---------------------------------------------------------------------------------------------
# the plan


def _field_types() -> dict[str, Any]:
    return typing.get_type_hints(TrainArgs)


def parse_value(key: str, text: str, typ: Any) -> Any:
    """One --set value as the TrainArgs field's type; a UserError naming the key otherwise."""
    args = typing.get_args(typ)
    if typing.get_origin(typ) in (typing.Union, types.UnionType) and type(None) in args:
        if text.lower() == "none":
            return None
        typ = next(a for a in args if a is not type(None))
    try:
        if typ is bool:
            if text.lower() in ("true", "1", "yes"):
                return True
            if text.lower() in ("false", "0", "no"):
                return False
            raise ValueError
        if typ is int:
            return int(text)
        if typ is float:
            return float(text)
        if typ is str:
            return text
        if typ is Path:
            return Path(text)
    except ValueError:
        what = {bool: "true or false", int: "an integer", float: "a number"}.get(typ, str(typ))
        raise UserError(f"--set {key}: {text!r} is not {what}") from None
    raise UserError(f"--set {key}: a {typ} option cannot be swept")


def parse_sets(items: list[str]) -> dict[str, list[Any]]:
    types_ = _field_types()
    out: dict[str, list[Any]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key or not values:
            raise UserError(f"--set {item!r}: expected KEY=V1,V2,...")
        if key in NOT_SETTABLE:
            raise UserError(f"--set {key}: not a sweep key (use the sweep's own --{key.replace('_', '-')} option)")
        if key not in types_:
            raise UserError(f"--set {key}: unknown key (a train option: {', '.join(k for k in types_ if k not in NOT_SETTABLE)})")
        if key in out:
            raise UserError(f"--set {key}: given twice")
        out[key] = [parse_value(key, v.strip(), types_[key]) for v in values.split(",")]
    return out


def _plain(v: Any) -> Any:
    return str(v) if isinstance(v, Path) else v


def trial_name(case: int, seed: int, overrides: dict[str, Any]) -> str:
    parts = [f"case{case}", f"seed{seed}"] + [f"{k}={_plain(v)}" for k, v in overrides.items()]
    return re.sub(r"[^A-Za-z0-9_.=+-]", "-", "_".join(parts))


def plan(args: SweepArgs) -> list[dict[str, Any]]:
    """Every trial (name, case, seed, overrides, train options), checked before anything starts."""
    if not args.case or not args.seed:
        raise UserError("give at least one --case and one --seed")
    if args.cpus_per_trial <= 0 or args.gpus_per_trial < 0:
        raise UserError("--cpus-per-trial must be positive and --gpus-per-trial >= 0")
    if args.val_episodes < 0 or args.val_max_steps < 1:
        raise UserError("--val-episodes must be >= 0 and --val-max-steps positive")
    sets = parse_sets(args.set)
    trials = []
    for case, seed, *values in itertools.product(args.case, args.seed, *sets.values()):
        overrides = dict(zip(sets, values))
        varying = {k: v for k, v in overrides.items() if len(sets[k]) > 1}  # names show what differs
        train = {"threads": max(1, int(args.cpus_per_trial)), **overrides, "case": case, "seed": seed,
                 "minutes": args.minutes, "eval_episodes": 0, "progress": False}
        try:
            targs = TrainArgs(**train)
        except TypeError as e:
            raise UserError(f"--set: {e}") from None
        env_config_of(targs), happo_config_of(targs)  # a bad value (an unknown case, advantage) fails here
        try:
            check_arch(targs.arch)
        except ValueError as e:
            raise UserError(f"--set arch: {e}") from None
        if targs.episodes <= 0:
            raise UserError(f"--set episodes: must be positive, got {targs.episodes}")
        trials.append({"name": trial_name(case, seed, varying), "case": case, "seed": seed,
                       "overrides": {k: _plain(v) for k, v in overrides.items()},
                       "train": {k: _plain(v) for k, v in train.items()}})
    names = [t["name"] for t in trials]
    if len(set(names)) != len(names):
        raise UserError("two trials have the same name: a --case, --seed or --set value is repeated")
    return trials


# ---------------------------------------------------------------------------------------------
# one trial (runs in a Ray worker)


def _numbers(d: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in d.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def run_trial(config: dict[str, Any]) -> None:
    """Tune function trainable: train (resuming from Tune's checkpoint), then validate."""
    from ray import tune

    from explore_viz.learn.evaluate import evaluate_policy, make_tasks, quick_summary

    trial, sweep = config["trial"], config["sweep"]
    out = Path(sweep["root"]) / trial["name"]
    train = dict(trial["train"])
    if train.get("init_from") is not None:
        train["init_from"] = Path(train["init_from"])
    resume = False
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:  # a restarted trial, maybe on another node: its folder as last reported
        with checkpoint.as_directory() as d:
            shutil.copytree(d, out, dirs_exist_ok=True)
        resume = True
    elif out.exists():  # Tune starts it over (it was stopped before its first checkpoint reached Tune):
        shutil.rmtree(out)  # what that attempt left in its own folder (a checkpoint, a policy) goes
    args = TrainArgs(**{**train, "out": out, "resume": resume})
    last: dict[str, float] = {}

    def on_update(stats: dict[str, Any], folder: Path | None) -> None:
        last.update(_numbers(stats))
        if folder is None:
            tune.report(dict(last))
        else:
            tune.report(dict(last), checkpoint=tune.Checkpoint.from_directory(str(folder)))

    run_train(args, on_update=on_update)
    if not last:  # resumed after its last update: report the state it ended in
        rows = list(csv_rows(out))
        last.update(_numbers({k: float(v) for k, v in rows[-1].items() if v not in ("", None)}) if rows else {})
    if sweep["val_episodes"] > 0:
        cfg = env_config_of(args).replace(max_steps=sweep["val_max_steps"])
        rs = evaluate_policy(str(out), cfg, make_tasks(sweep["val_episodes"], VALIDATION_SEED, None),
                             seed=VALIDATION_SEED, show_progress=False)
        s = quick_summary(rs)
        meta = ckpt.load_json(out / "policy.json")
        meta["evaluation"] = {"split": "validation", "episodes": sweep["val_episodes"],
                              "max_steps": sweep["val_max_steps"], "seed": VALIDATION_SEED, "summary": s}
        ckpt.save_json_atomic(out / "policy.json", meta)
        last.update({"val_n_steps": s["n_steps_mean"] if s["n_steps_mean"] is not None else math.nan,
                     "val_jaccard": s["jaccard_mean"], "val_robustness": s["robustness"],
                     "val_coverage": s["final_coverage_mean"]})
    last["finished"] = 1.0
    tune.report(dict(last), checkpoint=tune.Checkpoint.from_directory(str(out)))


def csv_rows(folder: Path) -> list[dict[str, str]]:
    import csv

    path = folder / "train.csv"
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ---------------------------------------------------------------------------------------------
# the sweep (driver)


def _progress_callback(n_trials: int) -> Any:
    from ray import tune

    class SweepProgress(tune.Callback):
        """One terminal line per trial event (at most every 5 s for results): running, done, failed, best."""

        def __init__(self) -> None:
            self.last_print = 0.0
            self.best: tuple[float, str] | None = None
            self.ended: dict[str, str] = {}  # trial id -> done | failed (Tune updates its status later)

        def _line(self, trials: list[Any], force: bool = False) -> None:
            if not force and time.monotonic() - self.last_print < 5:
                return
            self.last_print = time.monotonic()
            state = [self.ended.get(t.trial_id) or {"TERMINATED": "done", "ERROR": "failed", "RUNNING": "running"}
                     .get(t.status, "pending") for t in trials]
            best = f" | best so far: {self.best[1]}" if self.best else ""
            print(f"sweep: {state.count('running')} running, {state.count('done')} done, {state.count('failed')} "
                  f"failed, {n_trials - len(trials) + state.count('pending')} pending of {n_trials}{best}",
                  file=sys.stderr, flush=True)

        def on_trial_result(self, iteration: int, trials: list[Any], trial: Any, result: dict, **info: Any) -> None:
            if "val_robustness" in result:
                score = result["val_robustness"] * 1e4 - _or_inf(result.get("val_n_steps"))
                text = (f"{trial.config['trial']['name']} validation robustness {result['val_robustness']:.2f}, "
                        f"n_steps {result.get('val_n_steps', math.nan):.1f}")
                if self.best is None or score > self.best[0]:
                    self.best = (score, text)
            self._line(trials)

        def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            if trial.error_file is None:  # a failing trial gets on_trial_error next
                self.ended[trial.trial_id] = "done"
                self._line(trials, force=True)

        def on_trial_error(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            self.ended[trial.trial_id] = "failed"
            print(f"sweep: trial {trial.config['trial']['name']} failed", file=sys.stderr, flush=True)
            self._line(trials, force=True)

    return SweepProgress()


def _or_inf(v: Any) -> float:
    return math.inf if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def spec_of(args: SweepArgs, trials: list[dict[str, Any]]) -> dict[str, Any]:
    return {"trials": [{k: t[k] for k in ("name", "case", "seed", "overrides")} for t in trials],
            "minutes": args.minutes, "val_episodes": args.val_episodes, "val_max_steps": args.val_max_steps}


def check_out(root: Path, spec: dict[str, Any], resume: bool) -> None:
    saved = root / "sweep.json"
    if root.exists() and not root.is_dir():
        raise UserError(f"--out {root} is a file")
    if resume:
        if not saved.is_file() or not (root / ".tune" / EXPERIMENT).is_dir():
            raise UserError(f"--resume: no sweep in {root}")
        if ckpt.load_json(saved).get("spec") != spec:
            raise UserError(f"--out {root} holds another sweep (other trials or options); choose another --out")
    elif saved.is_file():
        raise UserError(f"--out {root} already holds a sweep: pass --resume to continue it or choose another --out")
    elif root.is_dir() and any(root.iterdir()):
        raise UserError(f"--out {root} is not empty; choose another --out")


def _row(trial: dict[str, Any], result: Any, root: Path) -> dict[str, Any]:
    m = dict(result.metrics or {}) if result is not None else {}
    error = None
    if result is not None and result.error is not None:
        lines = [ln for ln in str(result.error).strip().splitlines() if ln.strip()]
        error = lines[-1][:300] if lines else type(result.error).__name__
    folder = root / trial["name"]
    if result is not None and result.checkpoint is not None and not (folder / "policy.json").is_file():
        with result.checkpoint.as_directory() as d:  # the trial ran on a node that does not share OUT
            shutil.copytree(d, folder, dirs_exist_ok=True)
    status = "error" if error else ("done" if m.get("finished") else "unfinished")
    num = lambda k: None if k not in m or _or_inf(m[k]) == math.inf else round(float(m[k]), 4)  # noqa: E731
    return {"trial": trial["name"], "case": trial["case"], "seed": trial["seed"], "config": trial["overrides"],
            "status": status, "updates": int(m.get("update", 0)), "wall_s": round(float(m.get("time_total_s", 0.0)), 1),
            "val_n_steps": num("val_n_steps"), "val_jaccard": num("val_jaccard"),
            "val_robustness": num("val_robustness"), "folder": str(folder), "error": error}


def best_per_case(rows: list[dict[str, Any]]) -> dict[str, str]:
    """Highest validation robustness, then fewest steps, among finished trials of each case."""
    best: dict[str, str] = {}
    for case in sorted({r["case"] for r in rows}):
        done = [r for r in rows if r["case"] == case and r["val_robustness"] is not None]
        if done:
            b = max(done, key=lambda r: (r["val_robustness"], -_or_inf(r["val_n_steps"])))
            best[str(case)] = b["trial"]
    return best


def format_markdown(rows: list[dict[str, Any]], best: dict[str, str]) -> str:
    f = lambda v, d: "—" if v is None else f"{v:.{d}f}"  # noqa: E731
    lines = ["| trial | case | seed | config | status | updates | wall-clock (s) | val n_steps | val 𝒥 | "
             "val robustness |", "|---|---:|---:|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        cfg = ", ".join(f"{k}={v}" for k, v in r["config"].items()) or "—"
        status = r["status"] if not r["error"] else f"error: {r['error'].replace('|', '/')}"
        lines.append(f"| {r['trial']} | {r['case']} | {r['seed']} | {cfg} | {status} | {r['updates']} | "
                     f"{r['wall_s']:.1f} | {f(r['val_n_steps'], 1)} | {f(r['val_jaccard'], 3)} | "
                     f"{f(r['val_robustness'], 2)} |")
    lines += ["", "Best trial per case (validation robustness, then n_steps): "
              + ("; ".join(f"case {c}: {n}" for c, n in best.items()) or "none finished")]
    return "\n".join(lines) + "\n"


def write_tables(root: Path, spec: dict[str, Any], rows: list[dict[str, Any]], state: str) -> dict[str, str]:
    best = best_per_case(rows)
    ckpt.save_json_atomic(root / "sweep.json", {"spec": spec, "state": state, "trials": rows, "best": best})
    atomic_write_text(root / "sweep.md", format_markdown(rows, best))
    return best


def run_sweep(args: SweepArgs) -> int:
    trials = plan(args)
    root = Path(args.out).resolve()
    spec = spec_of(args, trials)
    check_out(root, spec, args.resume)
    from explore_viz.learn import ray_cluster

    if args.address is not None:
        ray_cluster.check_address(args.address)
    ray_cluster.connect(args.address, num_cpus=args.num_cpus)
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # Tune's own tables off (verbose=0): our progress lines
    from ray import tune

    root.mkdir(parents=True, exist_ok=True)
    if not args.resume:
        write_tables(root, spec, [], "running")
    sweep = {"root": str(root), "val_episodes": args.val_episodes, "val_max_steps": args.val_max_steps}
    trainable = tune.with_resources(run_trial, {"cpu": args.cpus_per_trial, "gpu": args.gpus_per_trial})
    storage = root / ".tune"
    t0 = time.perf_counter()
    if args.resume:
        tuner = tune.Tuner.restore(str(storage / EXPERIMENT), trainable=trainable, resume_errored=True)
    else:
        name_of = lambda t: t.config["trial"]["name"]  # noqa: E731
        tuner = tune.Tuner(
            trainable, param_space={"trial": tune.grid_search(trials), "sweep": sweep},
            tune_config=tune.TuneConfig(trial_name_creator=name_of, trial_dirname_creator=name_of),
            run_config=tune.RunConfig(name=EXPERIMENT, storage_path=str(storage), verbose=0,
                                      checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
                                      callbacks=[_progress_callback(len(trials))]))
    print(f"sweep: {len(trials)} trials, {args.cpus_per_trial:g} CPU / {args.gpus_per_trial:g} GPU each, "
          f"Ray {'embedded' if args.address is None else 'at ' + args.address}; folder {root}", file=sys.stderr)
    grid = tuner.fit()
    by_name = {r.config["trial"]["name"]: r for r in grid if r.config}
    rows = [_row(t, by_name.get(t["name"]), root) for t in trials]
    unfinished = [r for r in rows if r["status"] == "unfinished"]
    best = write_tables(root, spec, rows, "interrupted" if unfinished else "done")
    print(format_markdown(rows, best), end="")
    print(f"{len(rows) - len(unfinished)}/{len(rows)} trials ended in {time.perf_counter() - t0:.0f} s; "
          f"wrote {root / 'sweep.md'}, sweep.json" + ("; run again with --resume to finish" if unfinished else ""))
    return 0


__all__ = ["SweepArgs", "run_sweep", "run_trial", "plan", "parse_sets", "VALIDATION_SEED"]
