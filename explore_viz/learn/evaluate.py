"""Evaluation on held-out arenas: the paper's Table 5 columns, per-episode CSV, plots (``explore-viz
evaluate``). Which arenas (test seeds, validation seeds, ``--arenas`` files) and how episodes run in
blocks over processes or Ray tasks is :mod:`explore_viz.learn.episodes`'s docstring. Stochastic
policies sample (``--deterministic`` takes the argmax).
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Any, Sequence

import numpy as np
import tyro

from explore_viz.env import EnvConfig, metrics
from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_text, check_writable_output
# The episode runner's names, re-exported: evaluate is where users look for them.
from explore_viz.learn.episodes import (EVAL_BLOCK, EVAL_SEED_OFFSET, VALIDATION_SEED, Task, block_seed, check_tasks,
                                        eval_seed, evaluate_policy, make_tasks, mean_episode_return, run_block,
                                        run_episodes)
from explore_viz.learn.paper import markdown_table
from explore_viz.learn.pareto import format_pareto_table, pareto_baseline_specs, write_pareto
from explore_viz.learn.results import nan_to_none, save_results



@dataclass
class EvaluateArgs:
    """explore-viz evaluate: compare policies on held-out test arenas."""

    policy: Annotated[list[str], tyro.conf.arg(metavar="POLICY [POLICY ...]")] = field(default_factory=lambda: ["frontier"])
    """policy folders or baselines (frontier, coordinated, random, frontier:comm=N|never); repeatable"""
    episodes: int = 100  # test arenas (episode j of seed S: the arena of seed 10^6 + 100000 S + j)
    seed: int = 0  # 0: the test arenas; 1: the validation arenas
    out: Annotated[Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="")] = None
    """folder for results.json, episodes.csv, steps.png, coverage.png"""
    arenas: Annotated[Path | None, tyro.conf.arg(metavar="DIR|FILE", help_behavior_hint="")] = None
    """arena JSON file or folder of them instead of generated arenas"""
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
                  results: dict[str, list[metrics.EpisodeResult]], summaries: dict[str, dict[str, float]]) -> None:
    try:
        save_results(out, config, args_dict, results, summaries)
        tmp = out / ".episodes.csv.tmp"
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["policy", "episode", "seed", "arena", "reached", "n_steps", "steps_run", "final_coverage",
                        "jaccard", "d_shared"])
            for name, rs in results.items():
                for j, r in enumerate(rs):
                    w.writerow([name, j, r.seed, r.arena or "", int(r.reached), "" if r.n_steps is None else r.n_steps,
                                r.steps_run, f"{r.final_coverage:.4f}", f"{r.jaccard:.4f}", r.d_shared])
        os.replace(tmp, out / "episodes.csv")
        atomic_write_text(out / "results.md", markdown_table(summaries))  # with the paper's Table 5 rows
        plot_results(out, config, results)
    except OSError as e:
        raise UserError(f"--out {out}: cannot write ({e.strerror or e})") from None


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


def resolve_config(args: EvaluateArgs) -> EnvConfig:
    from explore_viz.learn.policy import is_baseline, read_policy_meta

    folders = [p for p in args.policy if not is_baseline(p)]
    if folders:
        meta = read_policy_meta(folders[0])
        try:
            base = EnvConfig.from_dict(meta.get("env_config", {})) if meta.get("env_config") else EnvConfig(
                grid_size=int(meta["grid_size"]), n_agents=int(meta["n_agents"]))
        except (TypeError, ValueError) as e:
            raise UserError(f"policy {folders[0]}: bad env_config in policy.json ({e})") from None
        if args.grid_size is not None and args.grid_size != base.grid_size:
            raise UserError(f"--grid-size {args.grid_size} does not match policy {folders[0]} ({base.grid_size})")
        if args.agents is not None and args.agents != base.n_agents:
            raise UserError(f"--agents {args.agents} does not match policy {folders[0]} ({base.n_agents})")
    else:
        base = EnvConfig(grid_size=args.grid_size or 50, n_agents=args.agents or 4)
    # Evaluation arenas stay the test (or validation) arenas whatever a policy trained on: its
    # training generator (e.g. "mix") is not inherited; --env arena_generator=... still sets one.
    changes: dict[str, Any] = {"max_steps": args.max_steps, "arena_generator": EnvConfig().arena_generator}
    if args.case is not None:
        changes["study_case"] = args.case
    try:
        return base.replace(**changes)
    except ValueError as e:
        raise UserError(str(e)) from None


def run_evaluate(args: EvaluateArgs) -> int:
    if not args.policy:
        raise UserError("give at least one --policy")
    if args.workers < 1 or args.num_envs < 1:
        raise UserError("--workers and --num-envs must be positive")
    if args.address is not None and not args.ray:
        raise UserError("--address needs --ray")
    config = resolve_config(args)
    swept: dict[str, list[Any]] = {}
    if args.env:
        from explore_viz.learn.env_sweep import split_env_items, with_env

        fixed, swept = split_env_items(args.env)
        config = with_env(config, fixed)
    tasks = make_tasks(args.episodes, args.seed, args.arenas)
    check_tasks(tasks, config)
    if args.out is not None:  # before the first episode: a bad --out must not cost the run
        check_writable_output(args.out, "--out")
    if args.ray:
        from explore_viz.learn import ray_cluster

        ray_cluster.connect(args.address, num_cpus=args.workers if args.workers > 1 else None)
    if swept:
        return run_env_sweep(args, config, tasks, swept)
    results: dict[str, list[metrics.EpisodeResult]] = {}
    summaries: dict[str, dict[str, float]] = {}
    t0 = time.perf_counter()
    for spec in args.policy:
        key = spec if spec not in results else f"{spec}#{len(results)}"
        rs = evaluate_policy(spec, config, tasks, seed=args.seed, workers=args.workers,
                             deterministic=args.deterministic, use_ray=args.ray)
        results[key] = rs
        summaries[key] = metrics.summarize(rs)
    print(f"{len(tasks)} test arenas ({'files ' + str(args.arenas) if args.arenas else 'seeds from ' + str(eval_seed(args.seed, 0))}), "
          f"max_steps {config.max_steps}, {time.perf_counter() - t0:.1f} s")
    print(format_table(summaries))
    curve = evaluate_pareto_baselines(config, tasks, args) if args.pareto_baselines else {}
    print(format_pareto_table({**curve, **summaries}))
    if args.out is not None:
        args_dict = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
        write_outputs(Path(args.out), config, args_dict, results, summaries)
        write_pareto(Path(args.out), summaries, curve)
        print(f"wrote {Path(args.out) / 'results.json'}, curves.npz, results.md, episodes.csv, steps.png, coverage.png, "
              "pareto.png, pareto.csv")
    return 0


def run_env_sweep(args: EvaluateArgs, config: EnvConfig, tasks: Sequence[Task], swept: dict[str, list[Any]]) -> int:
    """Every policy at every value of the swept EnvConfig fields, on the same test arenas."""
    from explore_viz.learn import env_sweep

    def evaluate(spec: str, cfg: EnvConfig, ts: Sequence[Task]) -> list[metrics.EpisodeResult]:
        changed = ", ".join(f"{k}={getattr(cfg, k)}" for k in swept)
        return evaluate_policy(spec, cfg, ts, seed=args.seed, num_envs=args.num_envs, workers=args.workers,
                               deterministic=args.deterministic, desc=f"{Path(spec).name} {changed}")

    sweep = env_sweep.sweep_env(args.policy, config, swept, tasks, evaluate)
    print(f"{len(tasks)} test arenas, seed {args.seed}, max_steps {config.max_steps}")
    print(env_sweep.format_sweep(sweep))
    if args.out is not None:
        env_sweep.write_sweep(Path(args.out), sweep, {"episodes": len(tasks), "seed": args.seed,
                                                      "max_steps": config.max_steps, "policies": list(args.policy),
                                                      "env_config": config.to_dict()})
        print(f"wrote {Path(args.out) / 'env_sweep.png'}, env_sweep.json")
    return 0


def quick_summary(results: Sequence[metrics.EpisodeResult]) -> dict[str, Any]:
    return nan_to_none(metrics.summarize(results))


__all__ = ["EvaluateArgs", "run_evaluate", "run_episodes", "run_block", "evaluate_policy", "make_tasks", "eval_seed",
           "EVAL_SEED_OFFSET", "VALIDATION_SEED", "EVAL_BLOCK", "block_seed", "format_table", "quick_summary", "mean_episode_return",
           "check_tasks", "write_outputs", "plot_results", "evaluate_pareto_baselines"]
