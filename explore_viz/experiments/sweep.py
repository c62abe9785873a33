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
import time
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, TextIO

import tyro

from explore_viz.errors import UserError
from explore_viz.fileio import check_writable_output
from explore_viz.learn import checkpoint as ckpt
from explore_viz.experiments.env_resolution import resolve
from explore_viz.experiments.evaluate import VALIDATION_SEED
from explore_viz.learn.networks import check_arch
from explore_viz.experiments.sweep_progress import or_inf, progress_callback, say, write_tables
from explore_viz.experiments.sweep_progress import terminal as terminal_streams
from explore_viz.experiments.train import TrainArgs, check_args, env_config_of, run_train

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
    # retries of a trial whose node or worker was lost, each from its last checkpoint (Tune's
    # FailureConfig); a trial's own error (a bad --set value, a missing --init-from) is not retried
    max_failures: int = 2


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
    if args.max_failures < 0:
        raise UserError(f"--max-failures must be >= 0, got {args.max_failures}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise UserError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    for seed in args.seed:  # numpy's own message names no flag
        if seed < 0:
            raise UserError(f"--seed must be a non-negative integer, got {seed}")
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
        try:
            check_arch(targs.arch)
        except ValueError as e:
            raise UserError(f"--set arch: {e}") from None
        check_args(targs)  # every check of `train` (--seed -5, actor_lr=-1, threads=0, ...) before Ray starts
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

    from explore_viz.experiments.evaluate import evaluate_policy, make_tasks, quick_summary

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
    last: dict[str, Any] = {}

    def on_update(stats: dict[str, Any], folder: Path | None) -> None:
        last.update(_numbers(stats))
        if folder is None:
            tune.report(dict(last))
        else:
            tune.report(dict(last), checkpoint=tune.Checkpoint.from_directory(str(folder)))

    try:
        run_train(args, on_update=on_update)
    except UserError as e:  # the trial's own bad input: ends it as failed, no retry (that is for lost nodes)
        tune.report({**last, "user_error": str(e).splitlines()[0] if str(e).strip() else "UserError"})
        return
    if not last:  # resumed after its last update: report the state it ended in
        rows = list(csv_rows(out))
        last.update(_numbers({k: float(v) for k, v in rows[-1].items() if v not in ("", None)}) if rows else {})
    if sweep["val_episodes"] > 0:
        cfg = resolve([str(out)], command={"max_steps": sweep["val_max_steps"]}).environments[str(out)]  # as evaluate
        rs = evaluate_policy(str(out), cfg, make_tasks(sweep["val_episodes"], VALIDATION_SEED, None),
                             seed=VALIDATION_SEED, show_progress=False)
        s = quick_summary(rs)
        meta = ckpt.load_json(out / "policy.json")
        meta["evaluation"] = {"split": "validation", "episodes": sweep["val_episodes"], "env_config": cfg.to_dict(),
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


def spec_of(args: SweepArgs, trials: list[dict[str, Any]]) -> dict[str, Any]:
    return {"trials": [{k: t[k] for k in ("name", "case", "seed", "overrides")} for t in trials],
            "minutes": args.minutes, "val_episodes": args.val_episodes, "val_max_steps": args.val_max_steps}


def check_out(root: Path, spec: dict[str, Any], resume: bool) -> None:
    saved = root / "sweep.json"
    if root.exists() and not root.is_dir():
        raise UserError(f"--out {root} is a file")
    try:
        check_writable_output(root, "--out")  # --out FILE/res: "FILE is a file, not a folder"
    except ValueError as e:
        raise UserError(str(e)) from None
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
    error = m.get("user_error")
    if result is not None and result.error is not None:
        lines = [ln for ln in str(result.error).strip().splitlines() if ln.strip()]
        error = lines[-1][:300] if lines else type(result.error).__name__
    folder = root / trial["name"]
    if result is not None and result.checkpoint is not None and not (folder / "policy.json").is_file():
        with result.checkpoint.as_directory() as d:  # the trial ran on a node that does not share OUT
            shutil.copytree(d, folder, dirs_exist_ok=True)
    status = "error" if error else ("done" if m.get("finished") else "unfinished")
    num = lambda k: None if k not in m or or_inf(m[k]) == math.inf else round(float(m[k]), 4)  # noqa: E731
    return {"trial": trial["name"], "case": trial["case"], "seed": trial["seed"], "config": trial["overrides"],
            "status": status, "updates": int(m.get("update", 0)), "wall_s": round(float(m.get("time_total_s", 0.0)), 1),
            "val_n_steps": num("val_n_steps"), "val_jaccard": num("val_jaccard"),
            "val_robustness": num("val_robustness"), "folder": str(folder), "error": error}


def run_sweep(args: SweepArgs) -> int:
    """Exit status 0 when every trial is done, 1 when one failed for good (after its retries),
    130 when interrupted (Ctrl-C: ``--resume`` continues). Ray's own output goes to OUT/ray.log."""
    trials = plan(args)
    root = Path(args.out).resolve()
    spec = spec_of(args, trials)
    check_out(root, spec, args.resume)
    from explore_viz.experiments import ray_cluster

    if args.address is not None:
        ray_cluster.check_address(args.address)
    created = not root.exists()
    root.mkdir(parents=True, exist_ok=True)
    try:
        with ray_cluster.logs_to(root / RAY_LOG) as terminal:
            rows, seconds = _fit(args, trials, spec, root, terminal)
    except UserError:
        if created:  # Ray could not start or join: no sweep folder left behind
            shutil.rmtree(root, ignore_errors=True)
        raise
    unfinished = [r for r in rows if r["status"] == "unfinished"]
    failed = [r for r in rows if r["status"] == "error"]
    print(write_tables(root, spec, rows, "interrupted" if unfinished else "done"), end="")
    print(f"{len(rows) - len(unfinished) - len(failed)}/{len(rows)} trials done"
          + (f", {len(failed)} failed" if failed else "") + f" in {seconds:.0f} s; wrote {root / 'sweep.md'}, "
          f"sweep.json; Ray's log in {root / RAY_LOG}" + ("; run again with --resume to finish" if unfinished else ""))
    if unfinished:
        return 130  # stopped (Ctrl-C): Tune saved the experiment
    return 1 if failed else 0


RAY_LOG = "ray.log"


def _fit(args: SweepArgs, trials: list[dict[str, Any]], spec: dict[str, Any], root: Path,
         terminal: TextIO) -> tuple[list[dict[str, Any]], float]:
    from explore_viz.experiments import ray_cluster

    terminal_streams.append(terminal)
    try:
        return _fit_here(args, trials, spec, root, ray_cluster)
    finally:
        terminal_streams.remove(terminal)


def _fit_here(args: SweepArgs, trials: list[dict[str, Any]], spec: dict[str, Any], root: Path,
              ray_cluster: Any) -> tuple[list[dict[str, Any]], float]:
    ray_cluster.connect(args.address, num_cpus=args.num_cpus)
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # Tune's own tables off (verbose=0): our progress lines
    from ray import tune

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
                                      failure_config=tune.FailureConfig(max_failures=args.max_failures),
                                      callbacks=[progress_callback(len(trials), args.max_failures)]))
    say(f"sweep: {len(trials)} trials, {args.cpus_per_trial:g} CPU / {args.gpus_per_trial:g} GPU each, "
         f"Ray {'embedded' if args.address is None else 'at ' + args.address}; folder {root}")
    grid = tuner.fit()
    by_name = {r.config["trial"]["name"]: r for r in grid if r.config}
    rows = [_row(t, by_name.get(t["name"]), root) for t in trials]
    ray_cluster.disconnect()  # its shutdown lines go to the log too
    return rows, time.perf_counter() - t0


__all__ = ["SweepArgs", "run_sweep", "run_trial", "plan", "parse_sets", "VALIDATION_SEED"]
