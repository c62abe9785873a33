"""Running episodes for evaluation: test and validation arenas, evaluation blocks, and how the
blocks are spread over processes or Ray tasks.

Test arenas: episode j of evaluation seed S runs in the arena (and starts) that
``BatchedExplorationEnv.reset_env(seed=EVAL_SEED_OFFSET + 100_000·S + j)`` generates (the same
seed gives ``ExplorationEnv.reset(seed=...)`` the same arena). Training only ever seeds envs with
values below 10**6 (happo.TRAIN_SEED_SPACE), so test arenas are disjoint from training ones.
With ``--arenas DIR|FILE`` episode j uses arena file j mod k (its starts if it has them, else
starts drawn from the same seed).

Episodes run in blocks of EVAL_BLOCK consecutive indices, each block in its own batched env with the
policy seeded from (seed, block index): an episode's result depends only on the seed and its index,
bit for bit, however the blocks are spread (``--workers`` processes, or ``--ray``: one Ray task per
block, embedded Ray or ``--address`` of a cluster).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from tqdm import tqdm

from explore_viz.env import BatchedExplorationEnv, EnvConfig, load_arena, metrics
from explore_viz.env.grid import COMM
from explore_viz.errors import UserError

EVAL_SEED_OFFSET = 10**6
VALIDATION_SEED = 1  # --seed of the validation arenas: pick snapshots and settings there; seed 0 draws the test arenas
EVAL_BLOCK = 10  # episodes per evaluation block (one batched env, one policy seed)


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


ARENA_SUFFIXES = (".json", ".yaml", ".yml")  # arena JSON, ROS map_server map YAML


def arena_files(arenas: Path | str | Sequence[Path | str]) -> list[Path]:
    """``--arenas``: files and/or folders (a folder: its .json and .yaml files, sorted)."""
    items = [arenas] if isinstance(arenas, (str, Path)) else list(arenas)
    files: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in ARENA_SUFFIXES)
            if not found:
                raise UserError(f"--arenas {p}: no .json or .yaml arena files in the folder")
            files += found
        elif p.exists():  # a file; a FIFO or a device is refused by load_arena in words of its own
            files.append(p)
        else:
            raise UserError(f"--arenas {p}: no such file or folder")
    return files


def make_tasks(episodes: int, seed: int, arenas: Path | str | Sequence[Path | str] | None,
               cell_size: float = 0.5) -> list[Task]:
    if episodes <= 0:
        raise UserError(f"--episodes must be positive, got {episodes}")
    if arenas is None or (not isinstance(arenas, (str, Path)) and not arenas):
        return [Task(j, eval_seed(seed, j)) for j in range(episodes)]
    files = arena_files(arenas)
    loaded = []
    for f in files:
        try:
            loaded.append((load_arena(f, cell_size=cell_size), str(f)))
        except ValueError as e:
            raise UserError(f"--arenas {e}") from None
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
        if task is not None and hasattr(policy, "begin_episode"):  # a user policy: reset(seed) of the episode
            policy.begin_episode(b, task.seed)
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
    from explore_viz.learn.policy import is_baseline, is_user_policy

    if is_baseline(spec) or is_user_policy(spec):  # user code must be on the node's disk too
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


__all__ = ["Task", "eval_seed", "make_tasks", "check_tasks", "blocks_of", "block_seed", "run_block", "run_episodes", "mean_episode_return", "policy_files", "evaluate_policy", "EVAL_SEED_OFFSET", "VALIDATION_SEED", "EVAL_BLOCK"]
