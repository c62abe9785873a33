"""`bench_record`: what recording costs, relative to stepping the env alone.

Setting: paper defaults (``EnvConfig()``: 50x50, 4 agents, case 4, 200-step episodes) and
masked-random actions from a seeded generator, so a recorded and an unrecorded episode with
the same seed step through the same states. "Stepping alone" = drawing the actions + env.step.

Figures:
- per-step overhead: a run of episodes not recorded, then recorded into one file (writer
  process, the default for files), then with the writer in this process, each recorded run
  ending when every step is written; the cost per step includes capturing, hand-offs, each
  episode's start and waiting for a writer that falls behind; not what a file costs once (its
  open, first episode and close: one untimed episode precedes each timed run);
- the writer process's own CPU per step (it runs on another core);
- per-file cost: opening a recording (writer process start, blueprint), a reset and close;
- bytes per step of the recording;
- the same overhead when a policy chooses the actions, as ``explore-viz record`` runs do: the
  frontier baseline, and ``policies/case4`` when it is there (the CNN's inference is most of
  such a step).
Per mode the best of ``repeats`` rounds (the least disturbed by other processes).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.env.grid import random_agent_actions
from explore_viz.record.recorder import Recorder

# per-step overhead targets (wall, writer process), by what chooses the actions
TARGET_OVERHEAD_PCT = {"masked_random": 35.0, "frontier": 15.0, "case4": 3.0}


def _episode(env: ExplorationEnv, seed: int, rec: Recorder | None, close: bool = False,
             policy: Any = None) -> tuple[int, float, float]:
    """One episode (masked-random actions, or ``policy.act``); returns (steps, wall seconds, CPU
    seconds of the whole process: rerun's writer threads included)."""
    rng = np.random.default_rng(seed)
    t0, c0 = time.perf_counter(), time.process_time()
    obs, infos = env.reset(seed=seed)
    if rec is not None:
        rec.log_reset(env, infos)
    steps = 0
    while env.agents:
        actions = random_agent_actions(obs, rng) if policy is None else policy.act(obs)
        obs, rewards, terms, truncs, infos = env.step(actions)
        if rec is not None:
            rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs,
                         observations=obs)
        steps += 1
    if rec is not None and close:
        rec.close()
    return steps, time.perf_counter() - t0, time.process_time() - c0


def _process_cpu(pid: int) -> float:
    """CPU seconds (user + system) a live process has used so far (Linux /proc; 0 elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _phase(env: ExplorationEnv, path: Path, mode: str, episodes: int, seed: int,
           policy: Any = None) -> tuple[int, float, float, float, int]:
    """One phase: ``episodes`` episodes not recorded (``mode`` "alone"), or recorded into
    ``path`` with the writer process ("steady") or in this process ("inline"), ending when every
    step is written. Returns (steps, wall s, CPU s of this process, CPU s of the writer process,
    steps in the file: the untimed first episode's too)."""
    rec = None if mode == "alone" else Recorder(path, background=(mode == "steady"))
    writer_pid = None
    # one untimed episode first (every mode alike): what a file costs once -- the writer
    # process's start, the rerun sink and blueprint at the first reset, first touches of the
    # buffers -- is the per-file figure, not a per-step one
    warm_steps = _episode(env, seed + 5_000, rec, policy=policy)[0]
    if rec is not None:
        rec.flush()
        if rec.background:
            writer_pid = rec.writer_pid
    c_writer = _process_cpu(writer_pid) if writer_pid else 0.0
    n = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for e in range(episodes):
        n += _episode(env, seed + e, rec, policy=policy)[0]
    if rec is not None:
        rec.flush()  # every step written
    w, c = time.perf_counter() - t0, time.process_time() - c0
    writer = _process_cpu(writer_pid) - c_writer if writer_pid else 0.0
    if rec is not None:
        rec.close()
    return n, w, c, writer, n + warm_steps


def bench_record(episodes: int = 40, repeats: int = 3, seed: int = 0, verbose: bool = True,
                 policy_episodes: int = 5) -> dict[str, Any]:
    """Recording overhead per step (writer in its own process, the default for files, and in
    this process), the writer's CPU, per-file cost, bytes per step.

    ``episodes`` (masked-random actions) is long enough that the write-out of the last block after
    the last step (~10 ms, charged in full) weighs what it does in a run of 8,000 steps, not 4x
    that; runs driven by a policy take ``policy_episodes`` (the CNN's steps are 50x longer).

    Each round runs ``episodes`` episodes alone, then recorded into one file with the writer
    process, then with the writer in this process; a recorded phase ends with ``flush()`` (all
    its steps written), so a writer that falls behind is charged in full. Phases run one after
    another, not interleaved: a writer process must not catch up during another mode's steps.
    Per mode the best of ``repeats`` rounds is kept (the least disturbed by other processes)."""
    env = ExplorationEnv(EnvConfig())
    modes = ("alone", "steady", "inline")
    wall: dict[str, list[float]] = {m: [] for m in modes}
    cpu: dict[str, list[float]] = {m: [] for m in modes}
    writer_cpu: list[float] = []
    fixed: list[float] = []
    with tempfile.TemporaryDirectory(prefix="explore-viz-bench-") as d:
        _episode(env, seed + 10_000, Recorder(Path(d) / "warm.rrd", background=False), close=True)  # JIT, caches
        bytes_per_step = 0.0
        for r in range(repeats):
            for m in modes:
                path = Path(d) / f"{m}{r}.rrd"
                n, w, c, wc, in_file = _phase(env, path, m, episodes, seed)
                wall[m].append(w / n)
                cpu[m].append(c / n)
                if m == "steady":
                    writer_cpu.append(wc / n)
                    if r == 0:
                        bytes_per_step = path.stat().st_size / in_file
            t0 = time.perf_counter()  # per-file cost: open (writer process, blueprint), one reset, close
            obs, infos = env.reset(seed=seed)
            with Recorder(Path(d) / f"empty{r}.rrd") as empty:
                empty.log_reset(env, infos)
            fixed.append(time.perf_counter() - t0)
        # the same with other policies choosing the actions: runs as `explore-viz record` makes them
        from explore_viz.learn.policy import load_policy
        from explore_viz.paths import policies_dirs

        drivers = {"frontier": load_policy("frontier", env.config, seed=seed)}
        shipped = next((d / "case4" for d in policies_dirs() if (d / "case4" / "policy.json").is_file()), None)
        if shipped is not None:
            drivers["case4"] = load_policy(str(shipped), env.config, seed=seed)
        policy_wall: dict[str, dict[str, list[float]]] = {k: {m: [] for m in modes} for k in drivers}
        for r in range(repeats):
            for key, driver in drivers.items():
                for m in modes:
                    n, w, _, _, _ = _phase(env, Path(d) / f"{key}{m}{r}.rrd", m, policy_episodes, seed, driver)
                    policy_wall[key][m].append(w / n)
    w = {m: min(v) for m, v in wall.items()}
    c = {m: min(v) for m, v in cpu.items()}
    pw = {k: {m: min(v) for m, v in per.items()} for k, per in policy_wall.items()}
    out = {
        "setting": "EnvConfig() paper defaults (50x50, 4 agents, case 4, 200-step episodes), masked-random actions",
        "step_alone_us": w["alone"] * 1e6,
        "step_recorded_us": w["steady"] * 1e6,
        "overhead_us_per_step": (w["steady"] - w["alone"]) * 1e6,
        "overhead_pct": 100.0 * (w["steady"] - w["alone"]) / w["alone"],
        "step_recorded_inline_us": w["inline"] * 1e6,
        "inline_overhead_pct": 100.0 * (w["inline"] - w["alone"]) / w["alone"],
        "cpu_step_alone_us": c["alone"] * 1e6,
        "cpu_step_recorded_us": c["steady"] * 1e6,
        "cpu_overhead_pct": 100.0 * (c["steady"] - c["alone"]) / c["alone"],
        "writer_cpu_us_per_step": min(writer_cpu) * 1e6,
        "file_open_close_ms": min(fixed) * 1e3,
        "bytes_per_step": bytes_per_step,
        **{f"{k}_{what}": v for k, p in pw.items() for what, v in (
            ("step_alone_us", p["alone"] * 1e6),
            ("overhead_pct", 100.0 * (p["steady"] - p["alone"]) / p["alone"]),
            ("inline_overhead_pct", 100.0 * (p["inline"] - p["alone"]) / p["alone"]))},
        "target_overhead_pct": TARGET_OVERHEAD_PCT["masked_random"],
        "target_overhead_pct_by_driver": dict(TARGET_OVERHEAD_PCT),
    }
    if verbose:
        print(f"bench record: paper defaults, masked-random actions; best of {repeats} rounds x {episodes} episodes "
              f"({policy_episodes} with policies)")
        print(f"  step alone                    {out['step_alone_us']:7.1f} µs wall   {out['cpu_step_alone_us']:7.1f} µs CPU")
        print(f"  step + record (writer process){out['step_recorded_us']:7.1f} µs wall   {out['cpu_step_recorded_us']:7.1f} µs CPU"
              f" + writer {out['writer_cpu_us_per_step']:.1f} µs CPU")
        print(f"  overhead                      {out['overhead_pct']:7.1f} % wall     {out['cpu_overhead_pct']:7.1f} % CPU"
              f" of this process   (target <= {TARGET_OVERHEAD_PCT['masked_random']:.0f} %)")
        print(f"  writer in this process        {out['step_recorded_inline_us']:7.1f} µs wall   "
              f"({out['inline_overhead_pct']:.1f} % overhead)")
        for k, label in (("frontier", "frontier actions"), ("case4", "policies/case4 actions")):
            if f"{k}_step_alone_us" in out:
                print(f"  with {label:<24} {out[f'{k}_step_alone_us']:7.1f} µs/step alone: "
                      f"+{out[f'{k}_overhead_pct']:.1f} % (writer process; target <= {TARGET_OVERHEAD_PCT[k]:.0f} %), "
                      f"+{out[f'{k}_inline_overhead_pct']:.1f} % (in this process)")
        print(f"  per file: open+reset+close    {out['file_open_close_ms']:7.1f} ms (writer process start included)")
        print(f"  size                          {out['bytes_per_step']:7.0f} B/step")
    return out


if __name__ == "__main__":
    bench_record()
