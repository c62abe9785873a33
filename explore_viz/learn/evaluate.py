"""Evaluation on held-out arenas: the paper's Table 5 columns, per-episode CSV, plots.

Test arenas: episode j of evaluation seed S runs in the arena (and starts) that
``BatchedExplorationEnv.reset_env(seed=EVAL_SEED_OFFSET + 100_000·S + j)`` generates (the same
seed gives ``ExplorationEnv.reset(seed=...)`` the same arena). Training only ever seeds envs with
values below 10**6 (happo.TRAIN_SEED_SPACE), so test arenas are disjoint from training ones.
With ``--arenas DIR|FILE`` episode j uses arena file j mod k (its starts if it has them, else
starts drawn from the same seed).

Episodes run in blocks of EVAL_BLOCK consecutive indices, each block in its own batched env with the
policy seeded from (seed, block index): an episode's result depends only on the seed and its index,
bit for bit, however the blocks are spread (``--workers`` processes, or ``--ray``: one Ray task per
block, embedded Ray or ``--address`` of a cluster). Stochastic policies sample (``--deterministic``
takes the argmax).
"""

from __future__ import annotations

import csv
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from tqdm import tqdm

from explore_viz.env import BatchedExplorationEnv, EnvConfig, load_arena, metrics
from explore_viz.env.grid import COMM
from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_text, check_writable_output
from explore_viz.learn.paper import markdown_table
from explore_viz.learn.pareto import format_pareto_table, pareto_baseline_specs, write_pareto
from explore_viz.learn.results import nan_to_none, save_results

EVAL_SEED_OFFSET = 10**6
VALIDATION_SEED = 1  # --seed of the validation arenas: pick snapshots and settings there; seed 0 draws the test arenas
EVAL_BLOCK = 10  # episodes per evaluation block (one batched env, one policy seed)


@dataclass
class EvaluateArgs:
    """explore-viz evaluate: compare policies on held-out test arenas."""

    policy: list[str] = field(default_factory=lambda: ["frontier"])
    """policy folder or baseline (frontier, coordinated, random, frontier:comm=N|never); repeatable"""
    episodes: int = 100
    seed: int = 0
    out: Path | None = None  # folder for results.json, episodes.csv, steps.png, coverage.png
    arenas: Path | None = None  # arena JSON file or folder of them instead of generated arenas
    max_steps: int = 1000
    workers: int = 1  # local processes the evaluation blocks are spread over; with --ray, embedded Ray's CPUs (results do not change)
    ray: bool = False  # one Ray task per evaluation block (embedded Ray, or the cluster at --address)
    address: str | None = None  # with --ray: auto | HOST:PORT | ray://HOST:PORT (default: start Ray here)
    deterministic: bool = False
    num_envs: int = 10  # accepted for old command lines; episodes run in blocks of EVAL_BLOCK, results do not change
    case: int | None = None  # study case of the env (default: the first policy folder's, else 4)
    grid_size: int | None = None  # only for baselines without a policy folder (default 50)
    agents: int | None = None  # only for baselines without a policy folder (default 4)
    pareto_baselines: bool = False
    """also evaluate frontier and coordinated at comm periods 1, 2, 5, 10, 20 and never (pareto.png)"""
    # EnvConfig fields, key=value or key=v1,v2,... (repeatable): one value sets the field, several
    # sweep it (each policy at each value; env_sweep.png / env_sweep.json in --out)
    env: list[str] = field(default_factory=list)


@dataclass
class Task:
    index: int
    seed: int
    arena: np.ndarray | None = None
    starts: list[tuple[int, int]] | None = None
    name: str | None = None
    source: str | None = None  # the arena file


def eval_seed(seed: int, j: int) -> int:
    return EVAL_SEED_OFFSET + 100_000 * seed + j


def make_tasks(episodes: int, seed: int, arenas: Path | None) -> list[Task]:
    if episodes <= 0:
        raise UserError(f"--episodes must be positive, got {episodes}")
    if arenas is None:
        return [Task(j, eval_seed(seed, j)) for j in range(episodes)]
    p = Path(arenas)
    if p.is_dir():
        files = sorted(p.glob("*.json"))
        if not files:
            raise UserError(f"--arenas {p}: no .json arena files in the folder")
    elif p.is_file():
        files = [p]
    else:
        raise UserError(f"--arenas {p}: no such file or folder")
    loaded = []
    for f in files:
        try:
            loaded.append((load_arena(f), str(f)))
        except ValueError as e:
            raise UserError(str(e)) from None
    tasks = []
    for j in range(episodes):
        a, source = loaded[j % len(loaded)]
        tasks.append(Task(j, eval_seed(seed, j), a.grid, a.starts, a.name, source))
    return tasks


def check_tasks(tasks: Sequence[Task], config: EnvConfig) -> None:
    """Arena files that do not fit the environment fail here, before the first episode."""
    n = config.grid_size
    for t in tasks:
        if t.arena is not None and t.arena.shape != (n, n):
            raise UserError(f"--arenas {t.source}: the arena is {t.arena.shape[0]}x{t.arena.shape[1]}, "
                            f"the environment is {n}x{n}")
        if t.starts is not None and len(t.starts) != config.n_agents:
            raise UserError(f"--arenas {t.source}: {len(t.starts)} starts for {config.n_agents} agents")



def blocks_of(tasks: Sequence[Task]) -> dict[int, list[Task]]:
    """Tasks grouped by evaluation block (episode index // EVAL_BLOCK), in order."""
    out: dict[int, list[Task]] = {}
    for t in tasks:
        out.setdefault(t.index // EVAL_BLOCK, []).append(t)
    return out


def block_seed(seed: int, block: int) -> int:
    """The policy's seed in one evaluation block: a function of (seed, block) only."""
    return int(np.random.SeedSequence([seed, block]).generate_state(1)[0])


def run_block(policy: Any, config: EnvConfig, tasks: Sequence[Task], progress: Any = None) -> list[metrics.EpisodeResult]:
    """Run the tasks of one evaluation block to termination or max_steps with ``policy.act_batch``.

    The batched env always has EVAL_BLOCK slots and episode j sits in slot j mod EVAL_BLOCK (absent
    episodes keep an idle slot stepping): the shapes the policy sees and the random numbers it draws
    per slot do not depend on which other episodes of the block are run."""
    env = BatchedExplorationEnv(config, num_envs=EVAL_BLOCK, autoreset=False)
    results: dict[int, metrics.EpisodeResult] = {}
    slot_task: list[Task | None] = [None] * EVAL_BLOCK
    curves: list[list[float]] = [[] for _ in range(EVAL_BLOCK)]
    comm_count = np.zeros(EVAL_BLOCK, dtype=np.int64)  # comm actions of the slot's episode, all agents
    for t in tasks:
        slot_task[t.index % EVAL_BLOCK] = t
    policy.reset()
    for b, task in enumerate(slot_task):
        try:
            if task is None:
                env.reset_env(b, seed=0)  # idle slot: keeps the batch stepping, results ignored
            else:
                env.reset_env(b, arena=task.arena, starts=task.starts, seed=task.seed)
        except ValueError as e:
            raise UserError(f"arena {(task.source or task.name) if task else ''}: {e}") from None
    while any(t is not None for t in slot_task):
        actions = policy.act_batch(env.maps, env.action_masks)
        _, _, _, term, trunc, info = env.step(actions)
        comm_count += (np.asarray(actions) == COMM).sum(axis=1)
        for b in range(EVAL_BLOCK):
            if slot_task[b] is not None:
                curves[b].append(float(info["team_coverage"][b]))
        for b in np.flatnonzero(term | trunc):
            task = slot_task[b]
            if task is not None:
                n_steps = metrics.steps_to_target(curves[b], config.coverage_target)
                spec = env.maps[b, :, 0]
                jm = metrics.jaccard_matrix(spec)
                results[task.index] = metrics.EpisodeResult(
                    reached=n_steps is not None, n_steps=n_steps, steps_run=int(env.step_count[b]),
                    final_coverage=float(info["team_coverage"][b]), jaccard=metrics.mean_jaccard(spec),
                    d_shared=int(info["d_shared"][b]), jaccard_pairs=jm.round(4).tolist(),
                    coverage_curve=[round(c, 4) for c in curves[b]], seed=task.seed, arena=task.name,
                    comm_per_agent=float(comm_count[b]) / config.n_agents)
                if progress is not None:
                    progress(1)
                slot_task[b] = None
            env.reset_env(int(b), seed=0)
            policy.reset(np.array([b]))
    return [results[t.index] for t in tasks]


def run_episodes(spec: str, config: EnvConfig, tasks: Sequence[Task], seed: int = 0, deterministic: bool = False,
                 progress: Any = None) -> list[metrics.EpisodeResult]:
    """Run the tasks block by block in this process, each block with the policy seeded
    block_seed(seed, block); ordered results."""
    from explore_viz.learn.policy import load_policy

    results: dict[int, metrics.EpisodeResult] = {}
    for block, block_tasks in blocks_of(tasks).items():
        policy = load_policy(spec, config, seed=block_seed(seed, block), deterministic=deterministic)
        for t, r in zip(block_tasks, run_block(policy, config, block_tasks, progress)):
            results[t.index] = r
    return [results[t.index] for t in tasks]


def mean_episode_return(policy: Any, config: EnvConfig, episodes: int, seed: int = 0, num_envs: int = 8) -> float:
    """Mean over episodes of the per-agent-averaged return, on arenas seeded eval_seed(seed, j)
    (the same arenas for every policy); each env slot runs one episode of up to max_steps."""
    returns: list[float] = []
    for start in range(0, episodes, num_envs):
        B = min(num_envs, episodes - start)
        env = BatchedExplorationEnv(config, num_envs=B, autoreset=False)
        env.reset(seed=[eval_seed(seed, start + b) for b in range(B)])
        policy.reset()
        total = np.zeros(B)
        live = np.ones(B, dtype=bool)
        while live.any():
            actions = policy.act_batch(env.maps, env.action_masks)
            _, _, rewards, term, trunc, _ = env.step(actions)
            total += np.where(live, rewards.mean(axis=1), 0.0)
            ended = (term | trunc) & live
            live &= ~ended
            for b in np.flatnonzero(term | trunc):
                env.reset_env(int(b), seed=0)  # keep stepping; finished slots no longer count
        returns += total.tolist()
    return float(np.mean(returns))


def _worker(spec: str, config_dict: dict[str, Any], tasks: list[Task], seed: int,
            deterministic: bool) -> list[metrics.EpisodeResult]:
    import torch

    torch.set_num_threads(1)
    return run_episodes(spec, EnvConfig.from_dict(config_dict), tasks, seed, deterministic)


def _ray_block(files: dict[str, bytes] | str, config_dict: dict[str, Any], tasks: list[Task], seed: int,
               deterministic: bool) -> list[metrics.EpisodeResult]:
    """One evaluation block as a Ray task; a policy folder travels as its files' bytes (the node
    running the task need not see the driver's disk)."""
    import tempfile

    import torch

    torch.set_num_threads(1)
    config = EnvConfig.from_dict(config_dict)
    if isinstance(files, str):  # a built-in baseline
        return run_episodes(files, config, tasks, seed, deterministic)
    with tempfile.TemporaryDirectory(prefix="explore-viz-policy-") as d:
        for name, data in files.items():
            (Path(d) / name).write_bytes(data)
        return run_episodes(d, config, tasks, seed, deterministic)


def policy_files(spec: str) -> dict[str, bytes] | str:
    """What a remote evaluation needs of a policy: the baseline's name, or the folder's files."""
    from explore_viz.learn.policy import BUILTIN

    if spec in BUILTIN:
        return spec
    p = Path(spec)
    return {f.name: f.read_bytes() for f in sorted(p.iterdir())
            if f.is_file() and (f.name == "policy.json" or f.suffix == ".safetensors")}


def evaluate_policy(spec: str, config: EnvConfig, tasks: Sequence[Task], seed: int = 0, num_envs: int = 10,
                    workers: int = 1, deterministic: bool = False, desc: str | None = None,
                    show_progress: bool = True, use_ray: bool = False) -> list[metrics.EpisodeResult]:
    """Results of ``spec`` on the tasks. Episodes run in blocks of EVAL_BLOCK (see run_block), so
    each result depends only on the seed and the episode index: not on ``workers`` (processes the
    blocks are spread over), ``use_ray`` (one Ray task per block, on the running Ray instance) or
    ``num_envs`` (kept for callers; it no longer changes anything)."""
    from explore_viz.learn.policy import load_policy

    del num_envs
    tasks = list(tasks)
    bar = tqdm(total=len(tasks), desc=desc or spec, unit="ep", disable=not show_progress, leave=False)
    try:
        if workers <= 1 and not use_ray:
            return run_episodes(spec, config, tasks, seed, deterministic, progress=bar.update)
        load_policy(spec, config)  # fail fast, in this process, on a bad folder
        blocks = list(blocks_of(tasks).values())
        out: dict[int, metrics.EpisodeResult] = {}
        if use_ray:
            import ray

            remote = ray.remote(num_cpus=1)(_ray_block)
            files = ray.put(policy_files(spec))
            pending = {remote.remote(files, config.to_dict(), b, seed, deterministic): b for b in blocks}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                block = pending.pop(done[0])
                for t, r in zip(block, ray.get(done[0])):
                    out[t.index] = r
                bar.update(len(block))
            return [out[t.index] for t in tasks]
        chunks = [sum(blocks[w::workers], []) for w in range(workers) if blocks[w::workers]]
        with ProcessPoolExecutor(len(chunks), mp_context=get_context("spawn")) as pool:
            futs = [(c, pool.submit(_worker, spec, config.to_dict(), c, seed, deterministic)) for c in chunks]
            for c, f in futs:
                for t, r in zip(c, f.result()):
                    out[t.index] = r
                bar.update(len(c))
        return [out[t.index] for t in tasks]
    finally:
        bar.close()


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
    changes: dict[str, Any] = {"max_steps": args.max_steps}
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
