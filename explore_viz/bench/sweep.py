"""``explore-viz bench sweep``: the same short trials serially vs as a Ray Tune sweep on this machine,
and what a cluster would give for a full study (a projection from the per-trial figures)."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from explore_viz.experiments import ray_cluster
from explore_viz.experiments.sweep import SweepArgs, run_sweep
from explore_viz.experiments.train import TrainArgs, run_train

TRIAL = {"arch": "compact", "grid_size": 20, "agents": 2, "num_envs": 2, "max_steps": 50, "episodes": 6}  # 3 updates each
SEEDS = (0, 1, 2, 3)
RAY_CPUS = 2
STUDY_RUNS = 12  # the study of docs/sweeps.md: 4 cases x 3 seeds
STUDY_RUN_MIN = 30.0  # minutes of one of its training runs on this machine (docs/sweeps.md: 18-42 min each)
CLUSTER_NODES, CLUSTER_CORES = 4, 16


def bench_sweep() -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="explore-viz-bench-sweep-") as tmp:
        serial = []
        for s in SEEDS:
            t = time.perf_counter()
            run_train(TrainArgs(case=4, seed=s, out=Path(tmp) / f"serial{s}", eval_episodes=0, progress=False, **TRIAL))
            serial.append(time.perf_counter() - t)
        t = time.perf_counter()
        ray_cluster.connect(None, num_cpus=RAY_CPUS)
        startup = time.perf_counter() - t
        t = time.perf_counter()
        run_sweep(SweepArgs(case=[4], seed=list(SEEDS), out=Path(tmp) / "sweep", val_episodes=0,
                            set=[f"{k}={v}" for k, v in TRIAL.items()]))
        on_ray = time.perf_counter() - t
        rows = json.loads((Path(tmp) / "sweep" / "sweep.json").read_text())["trials"]
        ray_cluster.disconnect()
    per_trial_ray = sum(r["wall_s"] for r in rows) / len(rows)
    per_trial = sum(serial) / len(serial)
    overhead = max(0.0, on_ray - sum(serial) / RAY_CPUS)  # what Ray adds beyond running 2 at a time
    slots = CLUSTER_NODES * CLUSTER_CORES
    waves = -(-STUDY_RUNS // slots)
    study_serial_h = STUDY_RUNS * STUDY_RUN_MIN / 60
    study_cluster_h = (waves * STUDY_RUN_MIN * 60 + startup + overhead) / 3600
    print(f"{len(SEEDS)} trials of {TRIAL['episodes'] // TRIAL['num_envs']} updates ({TRIAL})")
    print(f"serial (one process, train's loop): {sum(serial):.1f} s ({per_trial:.1f} s per trial)")
    print(f"Ray Tune, {RAY_CPUS} trials at a time: {on_ray:.1f} s + {startup:.1f} s to start Ray "
          f"({per_trial_ray:.1f} s per trial as Tune counts it) -> speed-up {sum(serial) / on_ray:.2f}x, "
          f"{sum(serial) / (on_ray + startup):.2f}x with the start-up")
    print(f"Ray's cost per trial (a fresh worker process: imports, numba compilation, Tune's reports and "
          f"checkpoint copies): about {per_trial_ray - per_trial:.1f} s, against a trial of {per_trial:.1f} s here")
    print(f"projection: the {STUDY_RUNS}-run study ({STUDY_RUN_MIN:.0f} min a run) takes {study_serial_h:.1f} h "
          f"serially here; on {CLUSTER_NODES} nodes x {CLUSTER_CORES} cores (1 CPU a trial, {slots} slots, "
          f"{waves} wave) about {study_cluster_h * 60:.0f} min ({study_serial_h / study_cluster_h:.1f}x)")
    return {"serial_s": sum(serial), "ray_s": on_ray, "ray_startup_s": startup, "per_trial_s": per_trial,
            "per_trial_ray_s": per_trial_ray, "study_cluster_min": study_cluster_h * 60}
