"""`bench_record`: what recording costs, relative to stepping the env alone.

Setting: paper defaults (``EnvConfig()``: 50x50, 4 agents, case 4, 200-step episodes) and
masked-random actions from a seeded generator, so a recorded and an unrecorded episode with
the same seed step through the same states. "Stepping alone" = drawing the actions + env.step.

Figures:
- per-step overhead: phases of episodes not recorded, recorded into one file (writer process,
  the default for files) and with the writer in this process, each recorded phase ending when
  every step is written; the cost per step includes capturing, hand-offs, each episode's start
  and waiting for a writer that falls behind; not what a file costs once (its open, first
  episode and close: each recording is opened before the first round, with one untimed episode);
- the writer process's own CPU per step (it runs on another core);
- per-file cost: opening a recording (writer process start, blueprint), a reset and close;
- bytes per step of the recording;
- the same overhead when a policy chooses the actions, as ``explore-viz record`` runs do: the
  frontier baseline, and ``policies/case4`` when it is there (the CNN's inference is most of
  such a step).
Each figure is the median over rounds of one phase per mode, the modes' order rotating, each
recorded phase compared with its round's unrecorded one: this VM's speed drifts by tens of
percent within seconds, and neighbouring phases see the same machine.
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


class _Mode:
    """One way of running a phase: "alone" (not recorded), "steady" (the writer process, the
    default for files) or "inline" (the writer in this process). A recorded mode keeps one
    recording open for the whole benchmark, so a phase costs no process start; each phase ends
    with ``flush()``: a writer that falls behind is charged in full."""

    def __init__(self, name: str, path: Path) -> None:
        self.name = name
        self.rec = None if name == "alone" else Recorder(path, background=(name == "steady"))
        self.path = path

    def phase(self, env: ExplorationEnv, episodes: int, seed: int, policy: Any = None) -> tuple[int, float, float, float]:
        """``episodes`` episodes; returns (steps, wall s, CPU s of this process, CPU s of the
        writer process)."""
        rec = self.rec
        pid = rec.writer_pid if rec is not None else None
        c_writer = _process_cpu(pid) if pid else 0.0
        n = 0
        t0, c0 = time.perf_counter(), time.process_time()
        for e in range(episodes):
            n += _episode(env, seed + e, rec, policy=policy)[0]
        if rec is not None:
            rec.flush()  # every step written
        w, c = time.perf_counter() - t0, time.process_time() - c0
        return n, w, c, (_process_cpu(pid) - c_writer if pid else 0.0)

    def close(self) -> None:
        if self.rec is not None:
            self.rec.close()


MODES = ("alone", "steady", "inline")


def _rounds(env: ExplorationEnv, folder: Path, key: str, rounds: int, episodes: int, seed: int,
            policy: Any = None) -> tuple[dict[str, Any], Path, int]:
    """``rounds`` rounds of one phase per mode, the modes' order rotating from round to round;
    per round each recorded mode's cost relative to the round's "alone" phase. Adjacent
    phases see the same machine: on a shared VM whose speed drifts by tens of percent within
    seconds, a ratio of neighbours is what stays put, and the median over rounds drops the
    disturbed ones. Returns (figures, the writer-process recording's path, steps in it)."""
    modes = {m: _Mode(m, folder / f"{key}-{m}.rrd") for m in MODES}
    try:
        for m in modes.values():  # what a file costs once: writer process start, blueprint, JIT
            if m.rec is not None:
                m.phase(env, 1, seed + 5_000, policy)
        per_step: dict[str, list[float]] = {m: [] for m in MODES}
        cpu: dict[str, list[float]] = {m: [] for m in MODES}
        writer: list[float] = []
        ratio: dict[str, list[float]] = {m: [] for m in MODES[1:]}
        cpu_ratio: list[float] = []
        for r in range(rounds):
            order = MODES[r % 3:] + MODES[:r % 3]
            got = {m: modes[m].phase(env, episodes, seed + 1_000 * r, policy) for m in order}
            for m, (n, w, c, wc) in got.items():
                per_step[m].append(w / n)
                cpu[m].append(c / n)
                if m == "steady":
                    writer.append(wc / n)
            for m in ratio:
                ratio[m].append(per_step[m][-1] / per_step["alone"][-1] - 1.0)
            cpu_ratio.append(cpu["steady"][-1] / cpu["alone"][-1] - 1.0)
        steps_in_file = modes["steady"].rec.steps_logged
    finally:
        for m in modes.values():
            m.close()
    med = float(np.median(ratio["steady"]) * 100)
    return {
        "step_alone_us": float(np.median(per_step["alone"]) * 1e6),
        "step_recorded_us": float(np.median(per_step["steady"]) * 1e6),
        "step_recorded_inline_us": float(np.median(per_step["inline"]) * 1e6),
        "overhead_pct": med,
        "overhead_pct_quartiles": [float(q * 100) for q in np.percentile(ratio["steady"], [25, 75])],
        "inline_overhead_pct": float(np.median(ratio["inline"]) * 100),
        "cpu_step_alone_us": float(np.median(cpu["alone"]) * 1e6),
        "cpu_step_recorded_us": float(np.median(cpu["steady"]) * 1e6),
        "cpu_overhead_pct": float(np.median(cpu_ratio) * 100),
        "writer_cpu_us_per_step": float(np.median(writer) * 1e6),
    }, modes["steady"].path, steps_in_file


def bench_record(episodes: int = 40, rounds: int = 9, seed: int = 0, verbose: bool = True,
                 policy_episodes: int = 5) -> dict[str, Any]:
    """Recording overhead per step (writer in its own process, the default for files, and in
    this process), the writer's CPU, per-file cost, bytes per step.

    ``episodes`` (masked-random actions) is long enough that the write-out of the last block after
    the last step (~10 ms, charged in full) weighs what it does in a run of 8,000 steps, not 4x
    that; runs driven by a policy take ``policy_episodes`` (the CNN's steps are 20x longer).

    Each round runs one phase of ``episodes`` episodes per mode -- not recorded, recorded with
    the writer process, with the writer in this process -- in an order that rotates; a recorded
    phase ends with ``flush()`` (all its steps written). The figures are medians over
    ``rounds`` rounds of each round's recorded phase against its unrecorded one."""
    env = ExplorationEnv(EnvConfig())
    fixed: list[float] = []
    with tempfile.TemporaryDirectory(prefix="explore-viz-bench-") as d:
        folder = Path(d)
        _episode(env, seed + 10_000, Recorder(folder / "warm.rrd", background=False), close=True)  # JIT, caches
        out, path, steps_in_file = _rounds(env, folder, "random", rounds, episodes, seed)
        bytes_per_step = path.stat().st_size / steps_in_file
        for r in range(max(1, min(rounds, 3))):
            t0 = time.perf_counter()  # per-file cost: open (writer process, blueprint), one reset, close
            obs, infos = env.reset(seed=seed)
            with Recorder(folder / f"empty{r}.rrd") as empty:
                empty.log_reset(env, infos)
            fixed.append(time.perf_counter() - t0)
        # the same with other policies choosing the actions: runs as `explore-viz record` makes them
        from explore_viz.learn.policy import load_policy
        from explore_viz.paths import policies_dirs

        drivers = {"frontier": load_policy("frontier", env.config, seed=seed)}
        shipped = next((p / "case4" for p in policies_dirs() if (p / "case4" / "policy.json").is_file()), None)
        if shipped is not None:
            drivers["case4"] = load_policy(str(shipped), env.config, seed=seed)
        by_driver = {key: _rounds(env, folder, key, rounds, policy_episodes, seed, driver)[0]
                     for key, driver in drivers.items()}
    out.update({
        "setting": "EnvConfig() paper defaults (50x50, 4 agents, case 4, 200-step episodes), masked-random actions",
        "rounds": rounds,
        "overhead_us_per_step": out["step_recorded_us"] - out["step_alone_us"],
        "file_open_close_ms": min(fixed) * 1e3,
        "bytes_per_step": bytes_per_step,
        **{f"{k}_{what}": p[what] for k, p in by_driver.items()
           for what in ("step_alone_us", "overhead_pct", "overhead_pct_quartiles", "inline_overhead_pct")},
        "target_overhead_pct": TARGET_OVERHEAD_PCT["masked_random"],
        "target_overhead_pct_by_driver": dict(TARGET_OVERHEAD_PCT),
    })
    if verbose:
        print(f"bench record: paper defaults, masked-random actions; median of {rounds} rounds x {episodes} episodes "
              f"({policy_episodes} with policies), each recorded phase against its round's unrecorded one")
        q = out["overhead_pct_quartiles"]
        print(f"  step alone                    {out['step_alone_us']:7.1f} µs wall   {out['cpu_step_alone_us']:7.1f} µs CPU")
        print(f"  step + record (writer process){out['step_recorded_us']:7.1f} µs wall   {out['cpu_step_recorded_us']:7.1f} µs CPU"
              f" + writer {out['writer_cpu_us_per_step']:.1f} µs CPU")
        print(f"  overhead                      {out['overhead_pct']:7.1f} % wall (quartiles {q[0]:.1f}-{q[1]:.1f})  "
              f"{out['cpu_overhead_pct']:.1f} % CPU of this process   (target <= {TARGET_OVERHEAD_PCT['masked_random']:.0f} %)")
        print(f"  writer in this process        {out['step_recorded_inline_us']:7.1f} µs wall   "
              f"({out['inline_overhead_pct']:.1f} % overhead)")
        for k, label in (("frontier", "frontier actions"), ("case4", "policies/case4 actions")):
            if f"{k}_step_alone_us" in out:
                q = out[f"{k}_overhead_pct_quartiles"]
                print(f"  with {label:<24} {out[f'{k}_step_alone_us']:7.1f} µs/step alone: "
                      f"+{out[f'{k}_overhead_pct']:.1f} % (quartiles {q[0]:.1f}-{q[1]:.1f}; writer process; target <= "
                      f"{TARGET_OVERHEAD_PCT[k]:.0f} %), +{out[f'{k}_inline_overhead_pct']:.1f} % (in this process)")
        print(f"  per file: open+reset+close    {out['file_open_close_ms']:7.1f} ms (writer process start included)")
        print(f"  size                          {out['bytes_per_step']:7.0f} B/step")
    return out


if __name__ == "__main__":
    bench_record()
