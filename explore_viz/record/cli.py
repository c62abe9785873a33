"""``explore-viz record``: run one episode headless and stream it to a rerun ``.rrd`` file."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tyro

from explore_viz.errors import UserError


@dataclass
class RecordArgs:
    """Run one episode headless and stream it to a rerun recording."""

    policy: Annotated[str, tyro.conf.arg(metavar="POLICY")]
    """Policy folder, baseline ("frontier", "coordinated", "random", "frontier:comm=2", ...) or your own code FILE.py:NAME / package.module:NAME (it runs that code: give it only here, on the command line)."""
    out: Annotated[Path, tyro.conf.arg(metavar="FILE.rrd")]
    """Recording to write (.rrd); streamed as the run goes, finalized at the end."""
    seed: int = 0
    """Seed of the arena, the start positions and the policy."""
    steps: Annotated[int | None, tyro.conf.arg(metavar="N", help_behavior_hint="(default: 200)")] = None
    """Episode length cap (EnvConfig.max_steps; the paper's evaluation uses 1000)."""
    case: Annotated[int | None, tyro.conf.arg(metavar="{1,2,3,4}", help_behavior_hint="(default: the policy's own, else 4)")] = None
    """Study case (reward / communication variant)."""
    arena: Annotated[Path | None, tyro.conf.arg(metavar="FILE", help_behavior_hint="")] = None
    """Arena JSON file, or a ROS map .yaml beside its image, to explore instead of a generated one (the env takes its size)."""
    progress: bool = True
    """Show a progress bar."""


def _masked_random(seed: int) -> Any:
    """Fallback when explore_viz.learn is unavailable: uniform over each agent's allowed actions."""
    from explore_viz.env.grid import random_agent_actions

    rng = np.random.default_rng(seed)

    class _Random:
        name = "random (fallback)"

        def reset(self, envs: Any = None) -> None:
            pass

        def act(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
            return random_agent_actions(observations, rng)

    return _Random()


def _load_policy(spec: str, config: Any, seed: int) -> Any:
    try:
        from explore_viz.learn.policy import load_policy
    except ImportError as e:  # learn/ needs torch; recording works without it
        if spec != "random":
            print(f"warning: policies unavailable ({e}); recording masked-random actions instead of {spec!r}",
                  file=sys.stderr)
        return _masked_random(seed)
    try:
        return load_policy(spec, config, seed=seed)
    except (ValueError, OSError) as e:
        raise UserError(f"cannot load policy {spec!r}: {e}") from None


def run_record(args: RecordArgs) -> int:
    """Record one episode; prints where the file went. Returns the exit code."""
    from tqdm import tqdm

    from explore_viz.env import EnvConfig, ExplorationEnv, load_arena
    from explore_viz.env.config import check_study_case
    from explore_viz.env.metrics import reaches_target
    from explore_viz.learn.policy import run_study_case
    from explore_viz.record import Recorder, check_writable

    if args.case is not None:
        check_study_case(args.case, "--case")
    if args.steps is not None and args.steps < 1:
        raise UserError(f"--steps must be a positive number of steps, got {args.steps}")
    out = check_writable(args.out)  # before anything runs
    config = EnvConfig(study_case=args.case or 4)
    if args.steps is not None:
        config = config.replace(max_steps=args.steps)
    options: dict[str, Any] = {}
    arena_name = "generated"
    if args.arena is not None:
        try:
            arena = load_arena(args.arena)
        except ValueError as e:
            raise UserError(str(e)) from None
        if arena.grid.shape != (config.grid_size, config.grid_size):  # the env takes the arena's size
            try:
                config = config.replace(grid_size=int(arena.grid.shape[0]))
            except ValueError as e:
                raise UserError(f"{args.arena}: {e}") from None
        options["arena"] = arena.grid
        if arena.starts:
            options["starts"] = arena.starts
        arena_name = arena.name
    policy = _load_policy(args.policy, config, args.seed)
    config = config.replace(study_case=run_study_case(args.case, policy))  # default: the rewards it was trained for
    env = ExplorationEnv(config)
    try:
        obs, infos = env.reset(seed=args.seed, options=options)
    except ValueError as e:
        raise UserError(f"cannot start the episode: {e}") from None
    name = f"{getattr(policy, 'name', args.policy)} · case {config.study_case} · seed {args.seed} · {arena_name}"
    steps = 0
    with Recorder(out, name=name) as rec:
        policy.reset()
        rec.log_reset(env, infos)
        with tqdm(total=config.max_steps, desc="record", unit="step", disable=not args.progress,
                  leave=False) as bar:
            while env.agents:
                actions = policy.act(obs)
                obs, rewards, terms, truncs, infos = env.step(actions)
                rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs,
                             observations=obs)
                steps += 1
                bar.update(1)
    reached = reaches_target(env.team_coverage, config.coverage_target)
    print(f"wrote {out} ({steps} steps, {'target reached' if reached else 'target not reached'}, "
          f"team coverage {env.team_coverage:.3f}, {out.stat().st_size / 1024:.0f} KiB)")
    return 0
