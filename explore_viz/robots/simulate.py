"""``explore-viz simulate``: the paper's Gazebo runs (§5.3) in the pymunk TurtleBot3 world.

One run: a setup (Table 4) with a policy until the best collaborative map reaches the coverage
target, a robot touches something (or, with ``--continue-after-collision``, on to the target or
``max_steps``); prints the Table 6 metrics (map coverage and the six pairwise Jaccard
coefficients), writes them as JSON (``--out FILE.json``), draws the Fig. 11 map of the regions
explored by one or more agents (PNG), and records the run with ``--record``.

Several setups and/or policies (or ``--episodes N``) make a table: every policy × setup,
in parallel, written to ``--out DIR`` (:mod:`explore_viz.robots.table`). What the command and the
table share (the options, the environment, the metrics, the picture) is in
:mod:`explore_viz.robots.simulation`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from explore_viz.fileio import atomic_write_text, check_writable_output
from explore_viz.env.config import EnvConfig
from explore_viz.errors import UserError
from explore_viz.robots.env import SimConfig, TurtleBotEnv
from explore_viz.robots.laser import LaserConfig
from explore_viz.robots.simulation import (SimulateArgs, SimulateResult, check_numbers, comparison_of,
                                           explored_regions_png, policies_of, setups_of, table6_metrics)
from explore_viz.robots.table import run_table
from explore_viz.robots.world import World, load_world

# SimulateArgs and SimulateResult lived here, and are still offered from here
__all__ = ["SimulateArgs", "SimulateResult", "run_simulate", "simulate"]


def simulate(args: SimulateArgs, progress: bool = True,
             recorder_factory: Callable[[Path], Any] | None = None, config: EnvConfig | None = None) -> SimulateResult:
    """Run one simulation and return its metrics (no files written but the recording).

    ``recorder_factory`` (e.g. ``explore_viz.record.Recorder``) is passed in by the layer above:
    robots never import the recorder themselves. ``config``: the environment a table resolved
    for this policy (default: :func:`comparison_of` this run)."""
    check_numbers(args)
    (setup,), (policy_spec,) = setups_of(args), policies_of(args)
    note = ""
    if config is None:
        comparison = comparison_of(args)
        config, note = comparison.environments[policy_spec], comparison.note(policy_spec)
    world: World = load_world(args.world, n_agents=config.n_agents, seed=args.seed)
    if setup not in world.setups:
        raise UserError(f"--setup must be one of {sorted(world.setups)} for world {world.name!r}, got {setup}")
    if world.grid_size != config.grid_size:  # the env takes the world's size (a fixed-size policy refuses it)
        config = config.replace(grid_size=world.grid_size)
    sim = SimConfig(laser=LaserConfig(noise_std=args.noise), end_on_contact=not args.continue_after_collision)
    env = TurtleBotEnv(world, config, setup=setup, seed=args.seed, sim=sim)
    from explore_viz.learn.policy import load_policy

    policy = load_policy(policy_spec, config, seed=args.seed, deterministic=args.deterministic)
    recorder = None
    if args.record is not None:
        if recorder_factory is None:
            raise UserError("--record needs a recorder: run it through the explore-viz command")
        recorder = recorder_factory(args.record)
    from tqdm import tqdm

    t0 = time.perf_counter()
    obs, infos = env.reset(seed=args.seed)
    policy.reset()
    if recorder is not None:
        recorder.log_reset(env, infos)
    curve: list[float] = []
    outcome = "max_steps"
    at_first_contact: dict[str, Any] | None = None
    bar = tqdm(total=args.max_steps, desc=f"setup {setup}", unit="step", disable=not progress)
    try:
        while env.agents:
            actions = policy.act(obs)
            obs, rewards, terms, truncs, infos = env.step(actions)
            curve.append(round(env.team_coverage, 4))
            if recorder is not None:
                recorder.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs,
                                  observations=obs)
            bar.update(1)
            bar.set_postfix(coverage=f"{env.team_coverage:.1%}", sim=f"{env.sim_time:.0f}s")
            if env.first_contact_step == env.step_count and at_first_contact is None:
                at_first_contact = {"step": env.step_count, **table6_metrics(env)}
            if env.collided_robot is not None and not args.continue_after_collision:
                outcome = "collision"
            elif any(terms.values()):
                outcome = "coverage_target"
    finally:
        bar.close()
        if recorder is not None:
            recorder.close()
    wall = time.perf_counter() - t0
    metrics: dict[str, Any] = {
        "world": world.name, "setup": setup, "policy": policy_spec, "seed": args.seed,
        "study_case": config.study_case, **({"outside_training": note} if note else {}),
        "outcome": outcome, "collided_robot": env.collided_robot,
        "first_contact_step": env.first_contact_step, "contacts": env.contact_count,
        "continued_after_collision": args.continue_after_collision,
        "steps": env.step_count, "sim_time_s": round(env.sim_time, 2), "wall_time_s": round(wall, 2),
        "real_time_factor": round(env.sim_time / wall, 1) if wall > 0 else None,
        **table6_metrics(env),
        "d_shared": env.d_shared,
        "at_first_contact": at_first_contact,
        "coverage_curve": curve,
        "starts_m": [list(p) for p in world.setups[setup]],
        "final_poses": {a: [round(v, 4) for v in p] for a, p in env.robot_poses.items()},
    }
    if env.localizes:
        metrics["localization"] = localization_metrics(env)
    return SimulateResult(metrics=metrics, env=env)


def localization_metrics(env: TurtleBotEnv) -> dict[str, Any]:
    """RMS pose error over the run (every scan, all robots pooled; and per robot) of the robots'
    estimates and of their dead reckoning alone."""
    per = env.pose_errors
    pooled = {key: round(float(np.sqrt(np.mean([e[key] ** 2 for e in per.values()]))), 4)
              for key in next(iter(per.values()))}
    return {"mode": env.sim_config.with_realism(env.world.realism).localization or "dead_reckoning",
            **{f"rms_{k}": v for k, v in pooled.items()},
            "per_robot": {a: {k: round(v, 4) for k, v in e.items()} for a, e in per.items()}}


def format_table6(m: dict[str, Any]) -> str:
    lines = [f"setup {m['setup']} | policy {m['policy']} | {m['outcome']}"
             + (f" ({m['collided_robot']})" if m["collided_robot"] and m["outcome"] == "collision" else "")
             + f" after {m['steps']} steps, {m['sim_time_s']:.0f} s simulated ({m['real_time_factor']}x real time)",
             *([f"  ! runs outside its training condition: {m['outside_training']}"]
               if m.get("outside_training") else []),
             f"  Map coverage  {100 * m['map_coverage']:.1f}%",
             f"  (correctness  {100 * m['map_correctness']:.1f}% of its known cells match the true grid)"]
    for key, v in m["jaccard"].items():
        i, j = key.split("_")[1:]
        lines.append(f"  J(i{i},i{j})     {v:.3f}")
    loc = m.get("localization")
    if loc:
        lines.append(f"  pose error ({loc['mode']}): RMS {100 * loc['rms_position_m']:.1f} cm, "
                     f"{loc['rms_heading_deg']:.2f} deg (dead reckoning alone {100 * loc['rms_odometry_position_m']:.1f} cm, "
                     f"{loc['rms_odometry_heading_deg']:.2f} deg)")
    first = m.get("at_first_contact")
    if m.get("continued_after_collision"):
        lines.append(f"  went on after collisions: {m['contacts']} robot contacts; " + (
            f"the first at step {first['step']}, coverage then {100 * first['map_coverage']:.1f}%"
            if first else "none"))
    return "\n".join(lines)


def check_output_path(out: Path, folder: bool) -> None:
    """Refuse an unusable ``--out`` before any run: a folder (created if missing) or a file path
    whose folder exists; either must be writable."""
    if folder and out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: a table needs a folder, and this is a file")
    if not folder and out.is_dir():
        raise UserError(f"--out {out} is a folder; give a .json file path (or run a table)")
    try:  # tried by writing, not by permission bits (they lie for root); names a file on the way
        check_writable_output(out, "--out", kind="folder" if folder else "file")
    except ValueError as e:
        raise UserError(str(e)) from None
    if folder:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"--out {out}: cannot create the folder ({e.strerror})") from None


def is_table(args: SimulateArgs) -> bool:
    """A table run: several setups or policies, several episodes, or ``--out`` naming a folder."""
    out = Path(args.out) if args.out is not None else None
    return (len(setups_of(args)) > 1 or len(policies_of(args)) > 1 or args.episodes != 1
            or (out is not None and (out.is_dir() or out.suffix.lower() != ".json")))


def run_simulate(args: SimulateArgs, recorder_factory: Callable[[Path], Any] | None = None) -> int:
    """CLI entry. One run: print Table 6, write the JSON (``--out FILE.json``) and the Fig. 11 PNG.
    A table (several setups / policies / episodes): :func:`explore_viz.robots.table.run_table`."""
    check_numbers(args)
    if is_table(args):
        if args.out is None:
            raise UserError("several setups, policies or episodes make a table: give --out DIR")
        if args.record is not None:
            raise UserError("--record records one run: give one --setup and one --policy")
        comparison_of(args)  # policies that disagree on the environment: refused before --out is made
        check_output_path(Path(args.out), folder=True)
        return run_table(args, simulate)
    if args.out is not None:
        check_output_path(Path(args.out), folder=False)
    result = simulate(args, recorder_factory=recorder_factory)
    m = result.metrics
    print(format_table6(m))
    png = args.png or (Path(args.out).with_suffix(".png") if args.out else Path(f"simulate_setup{m['setup']}.png"))
    explored_regions_png(result.env, Path(png), title=f"setup {m['setup']}, policy {m['policy']}: "
                         f"coverage {100 * m['map_coverage']:.1f}%")
    m["png"] = str(png)
    if args.out is not None:
        try:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(args.out, json.dumps(m, indent=2) + "\n")
        except OSError as e:
            raise UserError(f"--out {args.out}: cannot write ({e.strerror})") from None
        print(f"metrics -> {args.out}")
    print(f"explored regions -> {png}")
    return 0
