"""``explore-viz train``'s options: TrainArgs (the run's own options, then every HAPPO
hyper-parameter, derived from HappoConfig, its single source), the checks of the options alone, the
EnvConfig / HappoConfig / device they make, and the command line that reproduces a run."""

from __future__ import annotations

import dataclasses
import math
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import torch
import tyro

from explore_viz.env import EnvConfig
from explore_viz.env.config import parse_env_overrides
from explore_viz.errors import UserError
from explore_viz.learn.configs import ConfigDistribution, parse_distribution
from explore_viz.learn.encoding import resolve_device
from explore_viz.learn.happo_config import HappoConfig
from explore_viz.learn.networks import SHARED_ARCHS

HAPPO_FIELDS = tuple(f.name for f in dataclasses.fields(HappoConfig))
# Flags command_line() writes when they differ from their defaults (this order first: the shipped
# policies' commands), then the other HAPPO hyper-parameters.
_COMMAND_ORDER = ("num_envs", "minutes", "grid_size", "agents", "max_steps", "arch", "advantage", "actor_minibatches",
                  "entropy_coef", "actor_lr", "critic_lr", "init_from", "imitate_frontier", "imitate_coordinated",
                  "critic_warmup", "base_share")
COMMAND_FLAGS = _COMMAND_ORDER + tuple(k for k in HAPPO_FIELDS if k not in _COMMAND_ORDER)  # --env: added last
# Arguments that must match to resume a run: everything that shapes the result (``chunk`` only
# batches no-grad passes).
RUN_IDENTITY = ("case", "seed", "grid_size", "agents", "max_steps", *(k for k in HAPPO_FIELDS if k != "chunk"),
                "init_from", "imitate_frontier", "imitate_coordinated", "critic_warmup", "env", "base_share")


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
    """Wall-clock budget of the HAPPO phase, all starts of the run together (--resume counts the
    time before): stops (and saves) when spent."""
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
    # share (0..1) of the updates that train at the base configuration (--agents, --grid-size and
    # --env's fixed values) instead of a draw from --env's distribution
    base_share: float = 0.0


@dataclass
class TrainArgs(HappoConfig, TrainRunArgs):
    """Train HAPPO policies (one actor per agent, a centralized critic) for one study case.

    The network and the HAPPO hyper-parameters (--arch ... --chunk, listed last) are HappoConfig's
    fields (explore_viz/learn/happo_config.py), which holds their defaults; --arch defaults to the shipped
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
    distribution = parse_distribution(args.env, base, args.base_share)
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


def run_identity(args: TrainArgs) -> dict[str, Any]:
    """The arguments a resumed run must share with its checkpoint (RUN_IDENTITY), as JSON values."""
    return {k: (str(getattr(args, k)) if isinstance(getattr(args, k), Path) else getattr(args, k)) for k in RUN_IDENTITY}


def check_args(args: TrainArgs) -> None:
    """Every check of the options alone (no files): ``train`` runs it before it creates anything,
    ``sweep`` for every trial of its plan before Ray starts. One-line UserErrors naming the flag.
    (--device is not among them: a sweep's trial may run on a node with the GPU its driver lacks.)"""
    check_numbers(args)
    distribution_of(args)  # the flags' EnvConfig, --env's fixed values and distribution, --base-share
    happo_config_of(args)


def check_numbers(args: TrainArgs) -> None:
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
