"""``explore-viz train``: HAPPO training with checkpoints, resume, curves and a policy folder.

Output folder ``OUT`` (it is itself a policy folder, usable as ``--policy OUT`` at any time):

    OUT/agent_<k>.safetensors, OUT/policy.json   the policy (written at the start, updated at every checkpoint)
    OUT/checkpoint/state.safetensors             one atomic file: weights, Adam state, torch RNG states and,
                                                 in its header, run arguments, numpy RNG state, value norm, counters
    OUT/train.csv, OUT/train.png                 training curve (one row per update)

A folder that already holds a policy or a run is refused unless ``--resume`` (continue it) or
``--overwrite`` (start over in it). A kill at any instant leaves the last complete checkpoint
resumable: the checkpoint file is written last and atomically, after the policy and the curve.

Budget: ``--episodes N`` is the paper's unit (N × max_steps env steps); each update collects
``num_envs`` episode slots, so it runs ceil(N / num_envs) updates. ``--minutes`` stops earlier on
wall-clock time. ``--resume`` continues from the last checkpoint and, for the same arguments,
reaches exactly the weights an uninterrupted run reaches (rollouts are episode-aligned and every
RNG state is saved). Ctrl-C finishes the current update, saves and exits 0; a second Ctrl-C aborts.
"""

from __future__ import annotations

import errno
import math
import shutil
import signal
import threading
import time
from pathlib import Path
from typing import Any, Callable

from tqdm import tqdm

from explore_viz.env import EnvConfig
from explore_viz.errors import UserError
from explore_viz.experiments.train_args import (TrainArgs, check_args, check_numbers, command_line, device_of,
                                                distribution_of, env_config_of, happo_config_of)
from explore_viz.experiments.train_folder import Run, check_out
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn.configs import scaled_max_steps
from explore_viz.learn.happo import Happo
from explore_viz.learn.imitation import ImitationConfig, behaviour_clone
from explore_viz.learn.policy import load_actors, save_policy_folder

# The command's options and its folder live beside it; this module was their home, and still names them.
__all__ = ["Run", "TrainArgs", "check_args", "command_line", "env_config_of", "happo_config_of", "run_train"]


def _final_eval(out: Path, config: EnvConfig, episodes: int, progress: bool = True) -> dict[str, Any]:
    """On validation arenas (never the test arenas of seed 0), so a run's own figure can pick it."""
    from explore_viz.experiments.evaluate import VALIDATION_SEED, evaluate_policy, make_tasks, quick_summary

    eval_cfg = config.replace(max_steps=scaled_max_steps(config),  # 1000 at the paper's configuration
                              arena_generator=EnvConfig().arena_generator)  # the usual arenas
    rs = evaluate_policy(str(out), eval_cfg, make_tasks(episodes, VALIDATION_SEED, None), seed=VALIDATION_SEED,
                         desc="final evaluation", show_progress=progress)
    return {"episodes": episodes, "max_steps": eval_cfg.max_steps, "seed": VALIDATION_SEED, "split": "validation",
            "arenas": "generated (evaluate.eval_seed)", "summary": quick_summary(rs)}


# Write errors of the --out disk itself: one line, not a traceback (any other OSError is a bug).
DISK_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG)


def run_train(args: TrainArgs, on_update: Callable[[dict[str, Any], Path | None], None] | None = None) -> int:
    """Train; ``on_update(stats, folder)`` (a sweep's trial) hears of every update, with the policy
    folder OUT after a checkpoint (else None)."""
    # A run that fails leaves no empty --out folders behind (only those it created).
    out = Path(args.out)
    created = [p for p in (out, *out.parents) if not p.exists()]
    try:
        return _run_train(args, on_update)
    except BaseException as e:
        full = isinstance(e, OSError) and e.errno in DISK_ERRNOS
        kept = ckpt.has_checkpoint(out / "checkpoint")
        if full and created and not kept:  # a disk full before the first checkpoint: all of it is ours
            shutil.rmtree(out, ignore_errors=True)
        for sub in ("checkpoint", "imitation", "snapshots"):  # made by this run, left empty by the failure
            try:
                (out / sub).rmdir()
            except OSError:
                pass
        for p in created:  # deepest first
            try:
                p.rmdir()
            except OSError:  # not empty (a checkpoint, a policy): keep it
                break
        if full:
            raise UserError(f"--out {out}: cannot write ({e.strerror}); " + (
                "the last complete checkpoint is kept: --resume continues from it" if kept
                else "nothing was kept")) from None
        raise


def _run_train(args: TrainArgs, on_update: Callable[[dict[str, Any], Path | None], None] | None) -> int:
    check_numbers(args)
    distribution = distribution_of(args)
    env_config = distribution.base
    cfg = happo_config_of(args)
    device = device_of(args)
    run = Run(args)
    out = run.out
    check_out(run, args)
    init_actors = None
    if args.init_from is not None and not args.resume:  # check it before creating anything
        init_actors, _ = load_actors(args.init_from, env_config, arch=cfg.arch)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if args.overwrite:  # the old run's state and curve must not mix with this one's
            shutil.rmtree(run.ckpt_dir, ignore_errors=True)
            for name in ("train.csv", "train.png"):
                (out / name).unlink(missing_ok=True)
    except OSError as e:
        raise UserError(f"--out {out}: cannot create ({e.strerror})") from None

    trainer = Happo(cfg, env_config, seed=args.seed, threads=args.threads, device=device, distribution=distribution)
    n_updates = math.ceil(args.episodes / cfg.num_envs)
    rows: list[dict[str, Any]] = []
    wall_before = 0.0
    extra: dict[str, Any] = {}
    if args.resume:
        meta = run.load(trainer)
        wall_before = float(meta.get("wall_s", 0.0))
        extra = meta.get("extra", {})
        rows = [r for r in run.csv_rows() if int(r["update"]) <= trainer.update_idx]
        if not (out / "policy.json").is_file():  # killed before its first policy was written
            _write_policy(run, trainer, env_config, args, wall_before, extra)
    else:
        if init_actors is not None:
            for a, src in zip(trainer.actors, init_actors):
                a.load_state_dict(src.state_dict())
            extra["init_from"] = str(args.init_from)
        expert = "coordinated" if args.imitate_coordinated > 0 else "frontier"
        samples = args.imitate_coordinated or args.imitate_frontier
        if samples > 0:
            bar = tqdm(total=samples, desc=f"imitating {expert}", unit="sample", disable=not args.progress)
            last = [0]

            def prog(s: dict[str, float]) -> None:
                bar.update(int(s["samples"]) - last[0])
                last[0] = int(s["samples"])
                bar.set_postfix(loss=f"{s['bc_loss']:.3f}", acc=f"{s['bc_accuracy']:.2f}")

            imitation = ImitationConfig(samples=samples, expert=expert, soft_labels=expert == "coordinated")
            bc = behaviour_clone(trainer.actors, env_config, imitation, seed=args.seed, progress=prog,
                                 distribution=distribution)
            bar.close()
            extra["imitation"] = bc
            # Keep the pure behaviour-cloning policy for comparison with the fine-tuned one.
            save_policy_folder(out / "imitation", trainer.actors, cfg.arch, env_config,
                               {"command": command_line(args), "seed": args.seed,
                                "algorithm": f"behaviour cloning of the {expert} baseline", "imitation": bc},
                               train_configs=distribution.to_dict())
        # The RNG streams of the HAPPO phase start from here in both fresh and resumed runs.
        run.save(trainer, 0.0, extra)
        _write_policy(run, trainer, env_config, args, 0.0, extra)  # --policy OUT works from the start

    stop = {"requested": False}

    def on_sigint(signum: int, frame: Any) -> None:
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        tqdm.write("Ctrl-C: finishing this update, saving, exiting (Ctrl-C again to abort)")

    in_main = threading.current_thread() is threading.main_thread()  # a Ray trial runs in a thread
    previous = signal.signal(signal.SIGINT, on_sigint) if in_main else None
    t_start = time.perf_counter()
    bar = tqdm(total=n_updates, initial=min(trainer.update_idx, n_updates), desc=f"HAPPO case {args.case}",
               unit="update", disable=not args.progress)
    reason = "budget"
    try:
        while trainer.update_idx < n_updates:
            if stop["requested"]:
                reason = "interrupted"
                break
            # the run's budget, every start together: a resumed run's recorded command (its --minutes)
            # is then the one uninterrupted run that gives these weights, as for --episodes
            if args.minutes is not None and wall_before + time.perf_counter() - t_start > 60 * args.minutes:
                reason = "minutes"
                break
            warm = trainer.update_idx < args.critic_warmup
            stats = trainer.iteration(train_actors=not warm)
            stats["wall_s"] = wall_before + time.perf_counter() - t_start
            rows.append(stats)
            bar.update(1)
            bar.set_postfix(ret=f"{stats['ep_return']:.2f}", cov=f"{stats['ep_coverage']:.2f}",
                            succ=f"{stats['ep_success']:.2f}")
            checkpointed = trainer.update_idx % args.checkpoint_every == 0 or trainer.update_idx == n_updates
            if checkpointed:
                _checkpoint(run, trainer, env_config, args, rows, wall_before + time.perf_counter() - t_start, extra)
            if args.snapshot_every > 0 and trainer.update_idx % args.snapshot_every == 0:
                # policy folders along the way, to pick one by validation (explore-viz evaluate --seed 1)
                _write_policy(run, trainer, env_config, args, wall_before + time.perf_counter() - t_start, extra,
                              folder=out / "snapshots" / f"update_{trainer.update_idx:04d}")
            if on_update is not None:
                on_update(stats, out if checkpointed else None)
    finally:
        bar.close()
        if in_main:
            signal.signal(signal.SIGINT, previous)
    wall = wall_before + time.perf_counter() - t_start
    _checkpoint(run, trainer, env_config, args, rows, wall, extra)
    if reason != "interrupted" and args.eval_episodes > 0:
        evaluation = _final_eval(out, env_config, args.eval_episodes, args.progress)
        _write_policy(run, trainer, env_config, args, wall, extra, evaluation)
        s = evaluation["summary"]
        print(f"validation ({args.eval_episodes} arenas of --seed 1, 1000 steps): robustness {s['robustness']:.2f}, "
              f"n_steps {s['n_steps_mean']}, coverage {s['final_coverage_mean']:.3f}")
    print(f"{reason}: {trainer.update_idx}/{n_updates} updates, {trainer.agent_steps} agent-steps, "
          f"{wall / 60:.1f} min; policy in {out}")
    return 0


def _write_policy(run: Run, trainer: Happo, env_config: EnvConfig, args: TrainArgs, wall: float,
                  extra: dict[str, Any], evaluation: dict[str, Any] | None = None,
                  folder: Path | None = None) -> None:
    training = {"command": command_line(args), "seed": args.seed, "updates": trainer.update_idx,
                "agent_steps": trainer.agent_steps, "episodes": trainer.episodes, "wall_clock_s": round(wall, 1),
                "algorithm": "MAPPO (HAPPO's update with one shared actor)" if trainer.shared else "HAPPO",
                "happo": trainer.cfg.to_dict(), **extra}
    save_policy_folder(folder or run.out, trainer.actors, trainer.cfg.arch, env_config, training, evaluation or {},
                       train_configs=trainer.rollout_envs.distribution.to_dict())


def _checkpoint(run: Run, trainer: Happo, env_config: EnvConfig, args: TrainArgs, rows: list[dict[str, Any]],
                wall: float, extra: dict[str, Any]) -> None:
    # The checkpoint last: a kill before it leaves the previous one, whose resume redoes this
    # update exactly and rewrites the rest.
    _write_policy(run, trainer, env_config, args, wall, extra)
    run.write_csv(rows)
    run.plot(rows)
    run.save(trainer, wall, extra)
