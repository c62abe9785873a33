"""`bench_record`: what recording costs, relative to stepping the env alone.

Setting: paper defaults (``EnvConfig()``: 50x50, 4 agents, case 4, 200-step episodes) and
masked-random actions from a seeded generator, so a recorded and an unrecorded episode with
the same seed step through the same states. "Stepping alone" = drawing the actions + env.step.

Figures:
- per-step overhead: episodes alternate recorded / not recorded, the recorded ones all going
  into one file (as in the app or a long run), so the cost per step includes capturing, the
  flushes and each episode's start (constants, ground truth), but not opening/closing files;
- per-file cost: opening a recording (default blueprint), its first reset and close (footer);
- one-episode file: ``explore-viz record`` style, one 200-step episode per file, all costs in;
- bytes per step of the recording.
Medians over ``repeats``; the machine may be busy, so interleaving keeps the ratio fair.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.record.recorder import Recorder


def _masked_random(obs: dict[str, dict[str, np.ndarray]], rng: np.random.Generator) -> dict[str, int]:
    out = {}
    for a, o in obs.items():
        allowed = np.flatnonzero(o["action_mask"])
        out[a] = int(allowed[rng.integers(len(allowed))])
    return out


def _episode(env: ExplorationEnv, seed: int, rec: Recorder | None, close: bool = False) -> tuple[int, float, float]:
    """One episode; returns (steps, wall seconds, CPU seconds of the whole process: rerun's
    writer threads included)."""
    rng = np.random.default_rng(seed)
    t0, c0 = time.perf_counter(), time.process_time()
    obs, infos = env.reset(seed=seed)
    if rec is not None:
        rec.log_reset(env, infos)
    steps = 0
    while env.agents:
        actions = _masked_random(obs, rng)
        obs, rewards, terms, truncs, infos = env.step(actions)
        if rec is not None:
            rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs,
                         observations=obs)
        steps += 1
    if rec is not None and close:
        rec.close()
    return steps, time.perf_counter() - t0, time.process_time() - c0


def bench_record(episodes: int = 4, repeats: int = 5, seed: int = 0, verbose: bool = True) -> dict[str, Any]:
    """Recording overhead per step (steady and one-episode files), per-file cost, bytes per step.

    Per mode the best of ``repeats`` rounds is kept (the least disturbed by other processes);
    overheads are given on wall-clock time and on process CPU time (which counts rerun's
    background writer threads too)."""
    env = ExplorationEnv(EnvConfig())
    modes = ("alone", "steady", "single")
    wall: dict[str, list[float]] = {m: [] for m in modes}
    cpu: dict[str, list[float]] = {m: [] for m in modes}
    fixed: list[float] = []
    with tempfile.TemporaryDirectory(prefix="explore-viz-bench-") as d:
        _episode(env, seed + 10_000, Recorder(Path(d) / "warm.rrd"), close=True)  # JIT, caches
        bytes_per_step = 0.0
        for r in range(repeats):
            rec = Recorder(Path(d) / f"steady{r}.rrd")
            tot = {m: [0, 0.0, 0.0] for m in modes}
            for e in range(episodes):
                for m in modes:
                    target = None if m == "alone" else rec if m == "steady" else Recorder(Path(d) / f"s{r}_{e}.rrd")
                    n, w, c = _episode(env, seed + e, target, close=(m == "single"))
                    tot[m][0] += n
                    tot[m][1] += w
                    tot[m][2] += c
            rec.close()
            if r == 0:
                bytes_per_step = (Path(d) / "steady0.rrd").stat().st_size / tot["steady"][0]
            for m in modes:
                wall[m].append(tot[m][1] / tot[m][0])
                cpu[m].append(tot[m][2] / tot[m][0])
            t0 = time.perf_counter()  # per-file cost: open (blueprint), one reset, close (footer)
            obs, infos = env.reset(seed=seed)
            with Recorder(Path(d) / f"empty{r}.rrd") as empty:
                empty.log_reset(env, infos)
            fixed.append(time.perf_counter() - t0)
    w = {m: min(v) for m, v in wall.items()}
    c = {m: min(v) for m, v in cpu.items()}
    out = {
        "setting": "EnvConfig() paper defaults (50x50, 4 agents, case 4, 200-step episodes), masked-random actions",
        "step_alone_us": w["alone"] * 1e6,
        "step_recorded_us": w["steady"] * 1e6,
        "overhead_us_per_step": (w["steady"] - w["alone"]) * 1e6,
        "overhead_pct": 100.0 * (w["steady"] - w["alone"]) / w["alone"],
        "cpu_step_alone_us": c["alone"] * 1e6,
        "cpu_step_recorded_us": c["steady"] * 1e6,
        "cpu_overhead_pct": 100.0 * (c["steady"] - c["alone"]) / c["alone"],
        "file_open_close_ms": min(fixed) * 1e3,
        "one_episode_file_overhead_pct": 100.0 * (w["single"] - w["alone"]) / w["alone"],
        "bytes_per_step": bytes_per_step,
        "target_overhead_pct": 25.0,
    }
    if verbose:
        print(f"bench record: paper defaults, masked-random actions; best of {repeats} rounds x {episodes} episodes")
        print(f"  step alone                  {out['step_alone_us']:7.1f} µs wall   {out['cpu_step_alone_us']:7.1f} µs CPU")
        print(f"  step + record (steady)      {out['step_recorded_us']:7.1f} µs wall   {out['cpu_step_recorded_us']:7.1f} µs CPU")
        print(f"  overhead                    {out['overhead_pct']:7.1f} % wall     {out['cpu_overhead_pct']:7.1f} % CPU"
              f"   (target <= 25 %)")
        print(f"  per file: open+reset+close  {out['file_open_close_ms']:7.1f} ms")
        print(f"  one 200-step episode/file   {out['one_episode_file_overhead_pct']:7.1f} % wall (file costs included)")
        print(f"  size                        {out['bytes_per_step']:7.0f} B/step")
    return out


if __name__ == "__main__":
    bench_record()
