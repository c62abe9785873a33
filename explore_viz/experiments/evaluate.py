"""Evaluation on held-out arenas: the paper's Table 5 columns, per-episode CSV, plots (``explore-viz
evaluate``). Which arenas (test seeds, validation seeds, ``--arenas`` files) and how episodes run in
blocks over processes or Ray tasks is :mod:`explore_viz.experiments.episodes`'s docstring. Stochastic
policies sample (``--deterministic`` takes the argmax).
"""

from __future__ import annotations

import csv
import io
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Sequence

import numpy as np
import tyro

from explore_viz.env import EnvConfig, metrics
from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_text, check_writable_output, staged_folder
# The episode runner's names, re-exported: evaluate is where users look for them.
from explore_viz.experiments.episodes import (EVAL_BLOCK, EVAL_SEED_OFFSET, VALIDATION_SEED, Task, block_seed, check_tasks,
                                        eval_seed, evaluate_policy, make_tasks, mean_episode_return, run_block,
                                        run_episodes)
from explore_viz.experiments.env_resolution import Comparison, resolve
from explore_viz.experiments.env_sweep import split_env_items
from explore_viz.experiments.paper import markdown_table
from explore_viz.experiments.pareto import format_pareto_table, pareto_baseline_specs, write_pareto
from explore_viz.experiments.results import nan_to_none, save_results



@dataclass
class EvaluateArgs:
    """explore-viz evaluate: compare policies on held-out test arenas."""

    policy: Annotated[list[str], tyro.conf.arg(metavar="POLICY [POLICY ...]")] = field(default_factory=lambda: ["frontier"])
    """policy folders, baselines (frontier, coordinated, random, frontier:comm=N|never) or your own code FILE.py:NAME / package.module:NAME (it runs that code: give it only here, on the command line); repeatable"""
    episodes: int = 100  # test arenas (episode j of seed S: the arena of seed 10^6 + 100000 S + j)
    seed: int = 0  # 0: the test arenas; 1: the validation arenas
    out: Annotated[Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="")] = None
    """folder for results.json, episodes.csv, steps.png, coverage.png"""
    arenas: Annotated[list[Path] | None, tyro.conf.arg(metavar="DIR|FILE [...]", help_behavior_hint="")] = None
    """arena files (JSON, or ROS map .yaml beside its image) and/or folders of them instead of generated arenas; a map of another size than the env's sets grid_size unless --env grid_size=N is given"""
    max_steps: int = 1000  # episode length (the paper's evaluation: 1000)
    workers: int = 1  # local processes the evaluation blocks are spread over; with --ray, embedded Ray's CPUs (results do not change)
    ray: bool = False  # one Ray task per evaluation block (embedded Ray, or the cluster at --address)
    address: Annotated[str | None, tyro.conf.arg(metavar="ADDRESS", help_behavior_hint="(default: start Ray here)")] = None
    """with --ray: auto | HOST:PORT | ray://HOST:PORT"""
    deterministic: bool = False  # network policies: argmax instead of sampling
    num_envs: int = 10  # accepted for old command lines; episodes run in blocks of EVAL_BLOCK, results do not change
    case: Annotated[int | None, tyro.conf.arg(metavar="{1,2,3,4}", help_behavior_hint="(default: the first policy folder's, else 4)")] = None
    """study case of the env"""
    grid_size: Annotated[int | None, tyro.conf.arg(metavar="INT", help_behavior_hint="(default: 50)")] = None
    """only for baselines without a policy folder"""
    agents: Annotated[int | None, tyro.conf.arg(metavar="INT", help_behavior_hint="(default: 4)")] = None
    """only for baselines without a policy folder"""
    pareto_baselines: bool = False
    """also evaluate frontier and coordinated at comm periods 1, 2, 5, 10, 20 and never (pareto.png)"""
    # EnvConfig fields, key=value or key=v1,v2,... (repeatable): one value sets the field, several
    # sweep it (each policy at each value; env_sweep.png / env_sweep.json in --out)
    env: Annotated[list[str], tyro.conf.arg(metavar="KEY=V1[,V2 ...]", help_behavior_hint="(default: none)")] = field(
        default_factory=list)
    grid: bool = False
    """sweep the --env fields with several values as a cross product (env_grid.png/.json/.md in --out); each cell's max_steps is --max-steps scaled by its cells per agent (1000 at 4 agents on 50x50)"""


# ---------------------------------------------------------------------------------------------
# reporting


def format_table(rows: dict[str, dict[str, float]]) -> str:
    head = (f"{'policy':<24} {'n_steps mean':>12} {'std':>8} {'J mean':>7} {'std':>6} "
            f"{'D_shared mean':>13} {'std':>8} {'robustness':>10} {'coverage':>8}")
    lines = [head, "-" * len(head)]

    def f(v: float, w: int, d: int) -> str:
        return f"{'—':>{w}}" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:>{w}.{d}f}"

    for name, s in rows.items():
        lines.append(f"{name[-24:]:<24} {f(s['n_steps_mean'], 12, 2)} {f(s['n_steps_std'], 8, 2)} "
                     f"{f(s['jaccard_mean'], 7, 2)} {f(s['jaccard_std'], 6, 2)} {f(s['d_shared_mean'], 13, 2)} "
                     f"{f(s['d_shared_std'], 8, 2)} {f(s['robustness'], 10, 2)} {f(s['final_coverage_mean'], 8, 3)}")
    return "\n".join(lines)


def write_outputs(out: Path, config: EnvConfig, args_dict: dict[str, Any],
                  results: dict[str, list[metrics.EpisodeResult]], summaries: dict[str, dict[str, float]],
                  environments: dict[str, dict[str, Any]] | None = None, header: Sequence[str] = ()) -> None:
    """results.json, curves.npz, episodes.csv, results.md, plots; ``environments``: each result's
    environment record (:meth:`Comparison.record`), ``header``: the lines above results.md's table."""
    try:
        _write_files(out, config, args_dict, results, summaries, environments, header)
    except OSError as e:
        raise UserError(f"--out {out}: cannot write ({e.strerror or e})") from None


def _write_files(out: Path, config: EnvConfig, args_dict: dict[str, Any],
                 results: dict[str, list[metrics.EpisodeResult]], summaries: dict[str, dict[str, float]],
                 environments: dict[str, dict[str, Any]] | None = None, header: Sequence[str] = ()) -> None:
    save_results(out, config, args_dict, results, summaries, environments=environments)
    fh = io.StringIO(newline="")
    w = csv.writer(fh)
    w.writerow(["policy", "episode", "seed", "arena", "reached", "n_steps", "steps_run", "final_coverage",
                "jaccard", "d_shared"])
    for name, rs in results.items():
        for j, r in enumerate(rs):
            w.writerow([name, j, r.seed, r.arena or "", int(r.reached), "" if r.n_steps is None else r.n_steps,
                        r.steps_run, f"{r.final_coverage:.4f}", f"{r.jaccard:.4f}", r.d_shared])
    atomic_write_text(out / "episodes.csv", fh.getvalue())
    lead = "".join(f"{line}  \n" for line in header) + ("\n" if header else "")
    atomic_write_text(out / "results.md", lead + markdown_table(summaries))  # with the paper's Table 5 rows
    plot_results(out, config, results)


def write_all_outputs(out: Path, config: EnvConfig, args_dict: dict[str, Any],
                      results: dict[str, list[metrics.EpisodeResult]], summaries: dict[str, dict[str, float]],
                      curve: dict[str, dict[str, float]], environments: dict[str, dict[str, Any]] | None = None,
                      header: Sequence[str] = ()) -> None:
    """Every file of ``--out`` or none of them (a full disk): staged, then moved in."""
    try:
        with staged_folder(out) as stage:
            _write_files(stage, config, args_dict, results, summaries, environments, header)
            write_pareto(stage, summaries, curve)
    except OSError as e:
        raise UserError(f"--out {out}: cannot write ({e.strerror or e}); nothing was written") from None


def plot_results(out: Path, config: EnvConfig, results: dict[str, list[metrics.EpisodeResult]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(names), 4))
    data = [[r.n_steps for r in results[n] if r.reached] or [np.nan] for n in names]
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), [f"{Path(n).name}\n(robust {np.mean([r.reached for r in results[n]]):.2f})"
                                             for n in names])
    ax.set_ylabel(f"steps to {config.coverage_target:.0%} coverage")
    ax.set_title("Steps to explore (successful episodes)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "steps.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    T = config.max_steps
    for n in names:
        curves = np.array([(r.coverage_curve + [r.coverage_curve[-1]] * (T - len(r.coverage_curve)))[:T]
                           for r in results[n] if r.coverage_curve])
        if len(curves):
            x = np.arange(1, T + 1)
            ax.plot(x, curves.mean(0), label=Path(n).name)
            ax.fill_between(x, np.percentile(curves, 25, 0), np.percentile(curves, 75, 0), alpha=0.2)
    ax.axhline(config.coverage_target, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("team coverage (best collaborative map)")
    ax.set_ylim(0, 1)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "coverage.png", dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# communication vs steps (Pareto plot)

def evaluate_pareto_baselines(config: EnvConfig, tasks: Sequence[Task],
                              args: EvaluateArgs) -> dict[str, dict[str, float]]:
    """Summaries of every spec of :func:`pareto_baseline_specs` on ``tasks``."""
    return {spec: metrics.summarize(evaluate_policy(spec, config, tasks, seed=args.seed, num_envs=args.num_envs,
                                                    workers=args.workers))
            for specs in pareto_baseline_specs().values() for spec in specs}


def resolve_comparison(args: EvaluateArgs, arena_size: int | None = None) -> Comparison:
    """The one environment every policy runs in (:mod:`explore_viz.experiments.env_resolution`): the
    folders' agreed condition, ``--env`` (a single value settles a disagreement; a swept field is
    set value by value), evaluation ``max_steps`` and arenas, ``--case`` for every policy if given."""
    fixed, swept = split_env_items(args.env) if args.env else ({}, {})
    if arena_size is not None:  # --arenas files of one size, no size asked for: the env takes theirs
        fixed = {**fixed, "grid_size": arena_size}
    command: dict[str, Any] = {"max_steps": args.max_steps}
    if args.case is not None:
        command["study_case"] = args.case
    # `is None`, not `or`: --agents 0 must be refused, not turned into the default
    baseline = {"grid_size": 50 if args.grid_size is None else args.grid_size,
                "n_agents": 4 if args.agents is None else args.agents}
    from explore_viz.experiments.env_resolution import trained_under
    from explore_viz.learn.policy import is_baseline, is_user_policy

    trained = {s: trained_under(s) for s in dict.fromkeys(args.policy) if not is_baseline(s) and not is_user_policy(s)}
    for name, value in (("grid_size", args.grid_size), ("n_agents", args.agents)):
        # a general policy (trained over a span of the field) runs at the flag's value, noted when outside
        if value is not None and name not in fixed and trained and all(name in t.spans for t in trained.values()):
            fixed = {**fixed, name: value}
    try:
        comparison = resolve(args.policy, settled=fixed, swept=swept, command=command, baseline=baseline,
                             trained=trained)
    except UserError as e:
        raise UserError(_flag_message(str(e))) from None
    if comparison.trained:
        first = next(iter(comparison.trained))
        for flag, value, name in (("--grid-size", args.grid_size, "grid_size"), ("--agents", args.agents, "n_agents")):
            if value is not None and value != getattr(comparison.config, name):
                raise UserError(f"{flag} {value} does not match policy {first} ({getattr(comparison.config, name)})")
    return comparison


def resolve_config(args: EvaluateArgs) -> EnvConfig:
    """The comparison's environment (:func:`resolve_comparison`), ``--env`` included."""
    return resolve_comparison(args).config


# EnvConfig's messages name its fields; the user typed these flags.
_FLAG_OF_FIELD = {"grid_size": "--grid-size", "n_agents": "--agents", "max_steps": "--max-steps",
                  "study_case": "--case"}


def _flag_message(message: str) -> str:
    for name, flag in _FLAG_OF_FIELD.items():
        if message.startswith(name + " ") or message.startswith(name + "="):
            return flag + message[len(name):]
    return message


def config_for_arenas(config: EnvConfig, tasks: Sequence[Task], fixed_size: bool) -> EnvConfig:
    """The env takes the arena files' size when they share one and no grid size was given (a
    fixed-size policy then refuses the env in one line when it is loaded)."""
    sizes = sorted({int(t.arena.shape[0]) for t in tasks if t.arena is not None})
    if fixed_size or len(sizes) != 1 or sizes[0] == config.grid_size:
        return config
    try:
        return config.replace(grid_size=sizes[0])
    except ValueError as e:
        raise UserError(f"--arenas: {e}") from None


def run_evaluate(args: EvaluateArgs) -> int:
    if not args.policy:
        raise UserError("give at least one --policy")
    if args.workers < 1 or args.num_envs < 1:
        raise UserError("--workers and --num-envs must be positive")
    if args.address is not None and not args.ray:
        raise UserError("--address needs --ray")
    comparison = resolve_comparison(args)
    config = comparison.config
    swept = split_env_items(args.env)[1] if args.env else {}
    tasks = make_tasks(args.episodes, args.seed, args.arenas, cell_size=config.cell_size)
    fixed_size = args.grid_size is not None or any(str(e).split("=")[0].strip().replace("-", "_") == "grid_size"
                                                   for e in args.env)
    sized = config_for_arenas(config, tasks, fixed_size)
    if sized.grid_size != config.grid_size:
        comparison = resolve_comparison(args, arena_size=sized.grid_size)
        config = comparison.config
    check_tasks(tasks, config)
    if args.out is not None:  # before the first episode: a bad --out must not cost the run
        check_writable_output(args.out, "--out")
    from explore_viz.learn.policy import load_policy

    for spec in args.policy:  # every policy loads (and fits the env) before the first episode
        load_policy(spec, config)
    if args.ray:
        from explore_viz.experiments import ray_cluster

        ray_cluster.connect(args.address, num_cpus=args.workers if args.workers > 1 else None)
    if args.grid:
        if not swept:
            raise UserError("--grid needs at least one --env field with several values (e.g. --env n_agents=2,4,8)")
        if args.arenas is not None:
            raise UserError("--grid runs on generated arenas of each cell's size; drop --arenas")
        return run_env_grid(args, config, tasks, swept)
    _warn_outside_training(args.policy, config)
    if swept:
        return run_env_sweep(args, config, tasks, swept, comparison)
    results: dict[str, list[metrics.EpisodeResult]] = {}
    summaries: dict[str, dict[str, float]] = {}
    spec_of: dict[str, str] = {}
    t0 = time.perf_counter()
    for spec in args.policy:
        key = spec if spec not in results else f"{spec}#{len(results)}"
        spec_of[key] = spec
        rs = evaluate_policy(spec, comparison.environments[spec], tasks, seed=args.seed, workers=args.workers,
                             deterministic=args.deterministic, use_ray=args.ray)
        results[key] = rs
        summaries[key] = metrics.summarize(rs)
    print(f"{len(tasks)} test arenas ({'files ' + ', '.join(map(str, args.arenas)) if args.arenas else 'seeds from ' + str(eval_seed(args.seed, 0))}), "
          f"max_steps {config.max_steps}, {time.perf_counter() - t0:.1f} s")
    print("\n".join(comparison.header()))
    print(format_table(summaries))
    curve = evaluate_pareto_baselines(config, tasks, args) if args.pareto_baselines else {}
    print(format_pareto_table({**curve, **summaries}))
    if args.out is not None:
        args_dict = {k: (str(v) if isinstance(v, Path) else [str(x) for x in v] if k == "arenas" and v else v)
                     for k, v in asdict(args).items()}
        write_all_outputs(Path(args.out), config, args_dict, results, summaries, curve,
                          {key: comparison.record(spec) for key, spec in spec_of.items()}, comparison.header())
        print(f"wrote {Path(args.out) / 'results.json'}, curves.npz, results.md, episodes.csv, steps.png, coverage.png, "
              "pareto.png, pareto.csv")
    return 0


def run_env_sweep(args: EvaluateArgs, config: EnvConfig, tasks: Sequence[Task], swept: dict[str, list[Any]],
                  comparison: Comparison | None = None) -> int:
    """Every policy at every value of the swept EnvConfig fields, on the same test arenas (each
    with its own rewards, ``comparison``)."""
    from explore_viz.experiments import env_sweep

    def evaluate(spec: str, cfg: EnvConfig, ts: Sequence[Task]) -> list[metrics.EpisodeResult]:
        changed = ", ".join(f"{k}={getattr(cfg, k)}" for k in swept)
        if comparison is not None:  # its own study case and rewards, the swept value
            cfg = comparison.environments[spec].replace(**{k: getattr(cfg, k) for k in swept})
        return evaluate_policy(spec, cfg, ts, seed=args.seed, num_envs=args.num_envs, workers=args.workers,
                               deterministic=args.deterministic, desc=f"{Path(spec).name} {changed}")

    sweep = env_sweep.sweep_env(args.policy, config, swept, tasks, evaluate)
    print(f"{len(tasks)} test arenas, seed {args.seed}, max_steps {config.max_steps}")
    if comparison is not None:
        print("\n".join(comparison.header()))
    print(env_sweep.format_sweep(sweep))
    if args.out is not None:
        try:
            with staged_folder(args.out) as stage:
                env_sweep.write_sweep(stage, sweep, {"episodes": len(tasks), "seed": args.seed,
                                                     "max_steps": config.max_steps, "policies": list(args.policy),
                                                     "env_config": config.to_dict(),
                                                     **({"environments": {s: comparison.record(s)
                                                                          for s in args.policy}}
                                                        if comparison is not None else {})})
        except OSError as e:
            raise UserError(f"--out {args.out}: cannot write ({e.strerror or e}); nothing was written") from None
        print(f"wrote {Path(args.out) / 'env_sweep.png'}, env_sweep.json")
    return 0


def _warn_outside_training(policies: Sequence[str], config: EnvConfig) -> None:
    """One line on stderr per shared-actor policy that runs outside its training configurations."""
    import sys

    from explore_viz.learn.networks import SHARED_ARCHS
    from explore_viz.learn.policy import is_baseline, is_user_policy, outside_training, read_policy_meta

    for spec in policies:
        if is_baseline(spec) or is_user_policy(spec):
            continue
        meta = read_policy_meta(spec)
        if meta["arch"] in SHARED_ARCHS:
            line = outside_training(spec, meta, config)
            if line:
                print(line, file=sys.stderr)


def run_env_grid(args: EvaluateArgs, config: EnvConfig, tasks: Sequence[Task], swept: dict[str, list[Any]]) -> int:
    """Every policy at every cell of the cross product of the swept fields (env_grid.py)."""
    from explore_viz.experiments import env_grid

    def evaluate(spec: str, cfg: EnvConfig, ts: Sequence[Task]) -> list[metrics.EpisodeResult]:
        changed = ", ".join(f"{k}={getattr(cfg, k)}" for k in swept)
        return evaluate_policy(spec, cfg, ts, seed=args.seed, num_envs=args.num_envs, workers=args.workers,
                               deterministic=args.deterministic, use_ray=args.ray,
                               desc=f"{Path(spec).name} {changed}")

    grid = env_grid.run_grid(args.policy, config, swept, tasks, evaluate, paper_steps=args.max_steps)
    print(f"{len(tasks)} test arenas per cell, seed {args.seed}; max_steps scaled per cell "
          f"({args.max_steps} at 625 cells per agent)")
    print(env_grid.format_grid(grid))
    if args.out is not None:
        env_grid.write_grid(Path(args.out), grid, {"episodes": len(tasks), "seed": args.seed,
                                                   "paper_max_steps": args.max_steps, "env_config": config.to_dict()})
        print(f"wrote {Path(args.out) / 'env_grid.png'}, env_grid.json, env_grid.md")
    return 0


def quick_summary(results: Sequence[metrics.EpisodeResult]) -> dict[str, Any]:
    return nan_to_none(metrics.summarize(results))


__all__ = ["EvaluateArgs", "run_evaluate", "run_episodes", "run_block", "evaluate_policy", "make_tasks", "eval_seed",
           "EVAL_SEED_OFFSET", "VALIDATION_SEED", "EVAL_BLOCK", "block_seed", "format_table", "quick_summary", "mean_episode_return",
           "check_tasks", "write_outputs", "write_all_outputs", "plot_results", "evaluate_pareto_baselines"]
