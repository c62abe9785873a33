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

import csv
import dataclasses
import errno
import io
import math
import shlex
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Callable

import numpy as np
import torch
import tyro
from tqdm import tqdm

from explore_viz.env import EnvConfig
from explore_viz.env.config import parse_env_overrides
from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_bytes, atomic_write_text, check_writable_output
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn.encoding import resolve_device
from explore_viz.learn.configs import ConfigDistribution, parse_distribution, scaled_max_steps
from explore_viz.learn.happo import Happo, HappoConfig
from explore_viz.learn.imitation import ImitationConfig, behaviour_clone
from explore_viz.learn.networks import SHARED_ARCHS
from explore_viz.learn.policy import load_actors, save_policy_folder

CSV_FIELDS = ["update", "agent_steps", "episodes", "wall_s", "ep_return", "ep_coverage", "ep_success", "ep_length",
              "mean_reward", "policy_loss", "value_loss", "entropy", "clip_frac", "approx_kl", "collect_s", "train_s"]
HAPPO_FIELDS = tuple(f.name for f in dataclasses.fields(HappoConfig))
# Flags command_line() writes when they differ from their defaults (this order first: the shipped
# policies' commands), then the other HAPPO hyper-parameters.
_COMMAND_ORDER = ("num_envs", "minutes", "grid_size", "agents", "max_steps", "arch", "advantage", "actor_minibatches",
                  "entropy_coef", "actor_lr", "critic_lr", "init_from", "imitate_frontier", "imitate_coordinated",
                  "critic_warmup")
COMMAND_FLAGS = _COMMAND_ORDER + tuple(k for k in HAPPO_FIELDS if k not in _COMMAND_ORDER)  # --env: added last
# Arguments that must match to resume a run: everything that shapes the result (``chunk`` only
# batches no-grad passes).
RUN_IDENTITY = ("case", "seed", "grid_size", "agents", "max_steps", *(k for k in HAPPO_FIELDS if k != "chunk"),
                "init_from", "imitate_frontier", "imitate_coordinated", "critic_warmup", "env")


@dataclass
class TrainRunArgs:
    """The options of a training run other than the network and HAPPO's hyper-parameters (--help
    shows them first)."""

    case: Annotated[int, tyro.conf.arg(metavar="{1,2,3,4}")] = 4
    """Reward study case to train under."""
    out: Annotated[Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="(default: runs/caseK, K = --case)")] = None
    """Folder of the run; it is a policy folder (--policy DIR) from the start."""
    episodes: int = 10_000
    """Budget in episodes of --max-steps steps (the paper: 10000)."""
    minutes: Annotated[float | None, tyro.conf.arg(metavar="M", help_behavior_hint="(default: no limit)")] = None
    """Wall-clock budget of the HAPPO phase: stops (and saves) when spent."""
    seed: int = 0
    """Seed of the training arenas, the networks and the sampling."""
    resume: bool = False
    """Continue the run in --out from its last checkpoint."""
    overwrite: bool = False
    """Start a fresh run in an --out folder that holds a policy or another run."""
    grid_size: int = 50  # arena side in cells
    agents: int = 4  # number of agents
    max_steps: int = 200  # training episode length (the paper: 200)
    init_from: Annotated[Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="")] = None
    """Warm start: the actors of this policy folder."""
    imitate_frontier: int = 0  # warm start: behaviour-clone the frontier baseline on N samples first
    # warm start: behaviour-clone the coordinated baseline on N samples first (its action
    # distribution as soft labels); not with --imitate-frontier
    imitate_coordinated: int = 0
    critic_warmup: int = 0  # updates that train only the critic after a warm start
    checkpoint_every: int = 5  # updates between checkpoints
    snapshot_every: int = 0  # also keep the policy of every N-th update in OUT/snapshots/update_NNNN (0: none)
    eval_episodes: int = 20  # final evaluation on validation arenas (seed 1, max_steps 1000) stored in policy.json; 0 skips
    threads: int = 1  # torch threads; 1 is fastest when other processes share the CPU cores
    device: str = "cpu"  # where the networks train and act: cpu, cuda, or auto (CUDA when present)
    progress: bool = True  # show progress bars
    # EnvConfig fields to train under, key=value (repeatable), e.g. comm_loss=0.2; kept in policy.json.
    # With --arch general also a distribution: key=low:high (integers) or key=v1,v2,... per field,
    # e.g. --env n_agents=2:8 --env grid_size=32:80 --env comm_range=2.5,5,10; each update draws one.
    env: Annotated[list[str], tyro.conf.arg(metavar="KEY=VALUE", help_behavior_hint="(default: none)")] = field(
        default_factory=list)


@dataclass
class TrainArgs(HappoConfig, TrainRunArgs):
    """Train HAPPO policies (one actor per agent, a centralized critic) for one study case.

    The network and the HAPPO hyper-parameters (--arch ... --chunk, listed last) are HappoConfig's
    fields (explore_viz/learn/happo.py), which holds their defaults; --arch defaults to the shipped
    policies' network (--arch general: one actor shared by every agent, MAPPO's update, any team,
    arena and range)."""

    arch: str = "assigned_small"  # network: assigned_small, geodesic_small, geodesic, compact, paper or general

    def __post_init__(self) -> None:
        # HappoConfig's checks run in happo_config_of, as one-line errors naming the flag
        if self.out is None:  # the default folder follows the case
            self.out = Path(f"runs/case{self.case}")


# EnvConfig's messages name its fields; the user typed these flags.
FLAG_OF_FIELD = {"study_case": "--case", "grid_size": "--grid-size", "n_agents": "--agents", "max_steps": "--max-steps"}


def distribution_of(args: TrainArgs) -> ConfigDistribution:
    """The configurations to train on: --grid-size/--agents/--case/--max-steps with --env's fixed
    values, and --env's ranges and lists as the varied fields (configs.parse_distribution)."""
    base = env_config_of(args, [])
    distribution = parse_distribution(args.env, base)
    if distribution.varied and args.arch not in SHARED_ARCHS:
        fields = ", ".join(f.name for f in distribution.fields)
        raise UserError(f"--env {fields}: several configurations in one run need a shared architecture "
                        f"(--arch {' | '.join(SHARED_ARCHS)}), not {args.arch!r}")
    return distribution


def env_config_of(args: TrainArgs, env: list[str] | None = None) -> EnvConfig:
    overrides = parse_env_overrides(args.env if env is None else env)
    try:
        base = EnvConfig(grid_size=args.grid_size, n_agents=args.agents, study_case=args.case, max_steps=args.max_steps)
    except ValueError as e:
        message = str(e)
        for name, flag in FLAG_OF_FIELD.items():
            if message.startswith(name + " "):
                message = flag + message[len(name):]
        raise UserError(message) from None
    try:
        return base.replace(**overrides)
    except (TypeError, ValueError) as e:
        raise UserError(f"--env: {e}") from None


def happo_config_of(args: TrainArgs) -> HappoConfig:
    try:
        return HappoConfig(**{k: getattr(args, k) for k in HAPPO_FIELDS})
    except ValueError as e:
        name = str(e).split(" ", 1)[0]
        message = f"--{name.replace('_', '-')} {str(e).split(' ', 1)[1]}" if name in HAPPO_FIELDS else str(e)
        raise UserError(message) from None


def device_of(args: TrainArgs) -> torch.device:
    try:
        return resolve_device(args.device)
    except ValueError as e:
        raise UserError(str(e)) from None


def _flag(name: str, value: Any) -> list[str]:
    flag = f"--{name.replace('_', '-')}"
    if isinstance(value, bool):  # tyro's spelling: --flag / --no-flag
        return [flag if value else f"--no-{name.replace('_', '-')}"]
    return [flag, str(value)]


def command_line(args: TrainArgs) -> str:
    parts = ["explore-viz", "train", "--case", str(args.case), "--out", str(args.out), "--episodes", str(args.episodes),
             "--seed", str(args.seed)]
    defaults = TrainArgs()
    for name in COMMAND_FLAGS:
        v = getattr(args, name)
        if v != getattr(defaults, name) or name == "arch":  # the arch always: its default changed once
            parts += _flag(name, v)
    if args.env:
        parts += ["--env", *args.env]
    return shlex.join(parts)


def _identity(args: TrainArgs) -> dict[str, Any]:
    return {k: (str(getattr(args, k)) if isinstance(getattr(args, k), Path) else getattr(args, k)) for k in RUN_IDENTITY}


class Run:
    """The state of one training run on disk."""

    def __init__(self, args: TrainArgs) -> None:
        self.args = args
        self.out = Path(args.out)
        self.ckpt_dir = self.out / "checkpoint"
        self.csv_path = self.out / "train.csv"

    def save(self, trainer: Happo, wall_s: float, extra: dict[str, Any]) -> None:
        tensors, meta = trainer.state_tensors()
        meta.update({"identity": _identity(self.args), "wall_s": wall_s, "extra": extra})
        ckpt.save_checkpoint(self.ckpt_dir, tensors, meta)

    def load(self, trainer: Happo) -> dict[str, Any]:
        meta = ckpt.read_checkpoint_state(self.ckpt_dir)
        ident = _identity(self.args)
        saved = meta.get("identity", {})
        defaults = _identity(TrainArgs())
        # A key newer than the checkpoint matches when it holds its default.
        diff = [k for k in ident if saved.get(k, defaults[k]) != ident[k]]
        if diff:
            k = diff[0]
            raise UserError(f"--resume: {k} is {ident[k]!r} but the checkpoint in {self.ckpt_dir} used "
                            f"{saved.get(k, defaults[k])!r}")
        trainer.load_state_tensors(ckpt.load_tensors(self.ckpt_dir / ckpt.CHECKPOINT_FILE), meta)
        return meta

    def holds(self) -> list[str]:
        """What of a policy or a run ``out`` already holds (files this run would replace)."""
        if not self.out.is_dir():
            return []
        found = ["checkpoint"] if ckpt.has_checkpoint(self.ckpt_dir) else []  # not a half-written first one
        found += [n for n in ("policy.json", "train.csv", "train.png") if (self.out / n).exists()]
        return found + (["agent_<k>.safetensors"] if any(self.out.glob("agent_*.safetensors")) else [])

    def csv_rows(self) -> list[dict[str, str]]:
        if not self.csv_path.is_file():
            return []
        with open(self.csv_path, newline="") as fh:
            return list(csv.DictReader(fh))

    def write_csv(self, rows: list[dict[str, Any]]) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        fh = io.StringIO(newline="")
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
        atomic_write_text(self.csv_path, fh.getvalue())  # a full disk leaves the old file, no temp

    def plot(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x = np.array([float(r["agent_steps"]) for r in rows]) / 1e6
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
        for ax, key, label in zip(axes, ("ep_return", "ep_coverage", "ep_success"),
                                  ("episode return (mean over agents)", "team coverage at episode end",
                                   "share of episodes reaching the target")):
            y = np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])
            ax.plot(x, y, lw=0.8, alpha=0.5)
            if len(y) >= 5:
                k = max(1, len(y) // 20)
                smooth = np.convolve(np.nan_to_num(y, nan=np.nanmean(y)), np.ones(k) / k, mode="valid")
                ax.plot(x[k - 1:], smooth, lw=1.6)
            ax.set_xlabel("agent-steps (millions)")
            ax.set_title(label, fontsize=10)
        fig.suptitle(f"HAPPO, study case {self.args.case}, seed {self.args.seed}")
        fig.tight_layout()
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=100)
        plt.close(fig)
        atomic_write_bytes(self.out / "train.png", png.getvalue())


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


def check_args(args: TrainArgs) -> None:
    """Every check of the options alone (no files): ``train`` runs it before it creates anything,
    ``sweep`` for every trial of its plan before Ray starts. One-line UserErrors naming the flag.
    (--device is not among them: a sweep's trial may run on a node with the GPU its driver lacks.)"""
    _check_numbers(args)
    env_config_of(args)
    happo_config_of(args)


def _check_numbers(args: TrainArgs) -> None:
    """Values the run would otherwise take silently (or fail on later, naming no flag)."""
    if isinstance(args.seed, int) and args.seed < 0:  # numpy's own message names no flag
        raise UserError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.episodes <= 0:
        raise UserError(f"--episodes must be positive, got {args.episodes}")
    if args.checkpoint_every < 1 or args.snapshot_every < 0:
        raise UserError(f"--checkpoint-every must be >= 1 and --snapshot-every >= 0, got "
                        f"{args.checkpoint_every} and {args.snapshot_every}")
    if args.threads < 1:
        raise UserError(f"--threads must be >= 1, got {args.threads}")
    for name in ("imitate_frontier", "imitate_coordinated", "critic_warmup", "eval_episodes"):
        if getattr(args, name) < 0:
            raise UserError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    for name in ("actor_lr", "critic_lr"):
        if not (math.isfinite(getattr(args, name)) and getattr(args, name) > 0):
            raise UserError(f"--{name.replace('_', '-')} must be a positive number, got {getattr(args, name)}")
    if not (math.isfinite(args.entropy_coef) and args.entropy_coef >= 0):
        raise UserError(f"--entropy-coef must be >= 0, got {args.entropy_coef}")
    for name in ("gamma", "gae_lambda"):  # discounts: NaN would make NaN probabilities, 2 diverges
        if not 0 <= getattr(args, name) <= 1:
            raise UserError(f"--{name.replace('_', '-')} must be in [0, 1], got {getattr(args, name)}")
    if not 0 < args.clip < 1:
        raise UserError(f"--clip must be in (0, 1) (PPO's ratio clip), got {args.clip}")
    for name in ("adam_eps", "value_loss_coef", "max_grad_norm", "huber_delta"):
        if not (math.isfinite(getattr(args, name)) and getattr(args, name) > 0):
            raise UserError(f"--{name.replace('_', '-')} must be a positive number, got {getattr(args, name)}")
    if args.imitate_frontier > 0 and args.imitate_coordinated > 0:
        raise UserError("--imitate-frontier and --imitate-coordinated are two warm starts: give one")
    if args.minutes is not None and not (args.minutes > 0):
        raise UserError(f"--minutes must be positive, got {args.minutes}")


def _check_out(run: Run, args: TrainArgs) -> None:
    """Refuse an --out that cannot be written, or whose policy or run this one would destroy."""
    try:
        check_writable_output(run.out, "--out")
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.resume and args.overwrite:
        raise UserError("--resume continues the run in --out, --overwrite starts over: pass one of them")
    has_ckpt = ckpt.has_checkpoint(run.ckpt_dir)
    if args.resume:
        if not has_ckpt:
            raise UserError(f"--resume: no checkpoint in {run.ckpt_dir}")
        return
    held = run.holds()
    if held and not args.overwrite:
        if has_ckpt:
            raise UserError(f"{run.out} already holds a training run: pass --resume to continue it, "
                            "--overwrite to start over, or choose another --out")
        raise UserError(f"{run.out} already holds a policy ({', '.join(held)}): pass --overwrite to replace it "
                        "or choose another --out")


def _run_train(args: TrainArgs, on_update: Callable[[dict[str, Any], Path | None], None] | None) -> int:
    _check_numbers(args)
    distribution = distribution_of(args)
    env_config = distribution.base
    cfg = happo_config_of(args)
    device = device_of(args)
    run = Run(args)
    out = run.out
    _check_out(run, args)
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
            if args.minutes is not None and (time.perf_counter() - t_start) > 60 * args.minutes:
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


__all__ = ["TrainArgs", "run_train", "command_line", "check_args"]
