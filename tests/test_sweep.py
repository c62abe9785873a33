"""explore-viz sweep: Ray Tune trials of the train loop, the table, --resume, bad input."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ray_helpers import ray_temp_dir, stale_cluster_file  # noqa: F401 (a fixture)

from explore_viz.cli import main
from explore_viz.learn.sweep import SweepArgs, parse_sets, plan

pytest.importorskip("ray")
ROOT = Path(__file__).resolve().parents[1]
TINY = ["--set", "grid_size=12", "--set", "agents=2", "--set", "num_envs=2", "--set", "max_steps=20",
        "--val-episodes", "2", "--val-max-steps", "30", "--num-cpus", "2"]


def sweep_cli(*args: str, timeout: float = 280) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "explore_viz.cli", "sweep", *args], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(p: subprocess.Popen, timeout: float = 280, code: int = 0) -> str:
    out, _ = p.communicate(timeout=timeout)
    assert p.returncode == code, out
    return out


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed once the socket is


def test_plan_types_and_names() -> None:
    sets = parse_sets(["actor_lr=2e-4,5e-5", "max_steps=400,600", "init_from=none,runs/a"])
    assert sets == {"actor_lr": [2e-4, 5e-5], "max_steps": [400, 600], "init_from": [None, Path("runs/a")]}
    trials = plan(SweepArgs(case=[1, 4], seed=[0], set=["actor_lr=2e-4,5e-5", "arch=compact"]))
    assert [t["name"] for t in trials] == ["case1_seed0_actor_lr=0.0002", "case1_seed0_actor_lr=5e-05",
                                          "case4_seed0_actor_lr=0.0002", "case4_seed0_actor_lr=5e-05"]
    assert trials[3]["train"]["case"] == 4 and trials[3]["train"]["actor_lr"] == 5e-5
    assert trials[3]["train"]["arch"] == "compact" and trials[3]["train"]["eval_episodes"] == 0


@pytest.mark.parametrize("argv, message", [
    (["--set", "colour=red,blue"], "--set colour: unknown key"),
    (["--set", "max_steps=400,lots"], "--set max_steps: 'lots' is not an integer"),
    (["--set", "arch=compact,bogus"], "arch"),
    (["--set", "out=a"], "--set out: not a sweep key"),
    (["--set", "arch=general", "--set", "base_share=1.5"], "--base-share must be in [0, 1], got 1.5"),
    (["--set", "base_share=0.5"], "--base-share needs a distribution"),
])
def test_bad_set_is_one_line_and_starts_nothing(tmp_path, capsys, argv, message) -> None:
    out = tmp_path / "sw"
    assert main(["sweep", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not out.exists()


def test_unreachable_address_and_taken_out(tmp_path, capsys) -> None:
    out = tmp_path / "sw"
    assert main(["sweep", "--out", str(out), "--address", f"127.0.0.1:{closed_port()}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--address 127.0.0.1:" in err[0] and "cannot reach" in err[0]
    assert not out.exists()
    out.mkdir()
    (out / "sweep.json").write_text(json.dumps({"spec": {"trials": []}}))
    assert main(["sweep", "--out", str(out)]) == 2
    assert "already holds a sweep" in capsys.readouterr().err
    (out / ".tune" / "sweep").mkdir(parents=True)
    assert main(["sweep", "--out", str(out), "--resume"]) == 2
    assert "holds another sweep" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [".tune", "sweep.json"]


@pytest.mark.slow
def test_tiny_sweep_table_folders_and_a_crashing_trial(tmp_path, ray_temp_dir) -> None:
    """Also: a stale cluster file (an earlier `ray start`'s) is not joined; the sweep starts its own Ray."""
    stale_cluster_file(ray_temp_dir)
    out = tmp_path / "sw"
    missing = tmp_path / "missing"
    text = finish(sweep_cli("--case", "4", "--seed", "0", "--out", str(out), "--set", "episodes=2",
                            "--set", f"init_from=none,{missing}", *TINY), code=1)  # a trial failed: exit 1
    data = json.loads((out / "sweep.json").read_text())
    rows = {r["trial"]: r for r in data["trials"]}
    assert list(rows) == ["case4_seed0_init_from=None", f"case4_seed0_init_from={str(missing).replace('/', '-')}"]
    good, bad = rows.values()
    assert good["status"] == "done" and good["updates"] == 1 and good["error"] is None  # 2 episodes / 2 envs
    assert 0.0 <= good["val_robustness"] <= 1.0 and 0.0 <= good["val_jaccard"] <= 1.0
    assert bad["status"] == "error" and "missing" in bad["error"]
    assert data["best"] == {"4": good["trial"]} and data["state"] == "done"
    folder = out / good["trial"]  # an ordinary policy folder, validated on seed 1
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["training"]["updates"] == 1 and meta["evaluation"]["seed"] == 1
    assert meta["evaluation"]["split"] == "validation" and meta["evaluation"]["episodes"] == 2
    assert (folder / "train.csv").read_text().count("\n") == 2 and (folder / "train.png").is_file()
    md = (out / "sweep.md").read_text()
    assert good["trial"] in md and "error:" in md and "case 4: " + good["trial"] in md
    assert "1 done" in text and "1 failed" in text  # the live progress lines


@pytest.mark.slow
@pytest.mark.timeout(900)  # a hang guard: two sweeps, each a Ray start, minutes on a loaded 2-core machine
def test_resume_after_interruption_reaches_the_uninterrupted_weights(tmp_path) -> None:
    from explore_viz.learn.train import TrainArgs, run_train

    out = tmp_path / "sw"
    args = ["--case", "4", "--seed", "0", "--out", str(out), "--set", "episodes=6", "--set", "checkpoint_every=1",
            *TINY]
    p = sweep_cli(*args)
    deadline = time.monotonic() + 240
    while p.poll() is None and time.monotonic() < deadline and not list(out.glob(".tune/sweep/*/checkpoint_*")):
        time.sleep(0.2)
    interrupted = p.poll() is None
    if interrupted:
        p.send_signal(signal.SIGINT)  # Tune stops the trials and saves the experiment
    first, _ = p.communicate(timeout=240)
    assert p.returncode == (130 if interrupted else 0), first  # Ctrl-C: 130, and --resume continues
    text = finish(sweep_cli(*args, "--resume"))
    data = json.loads((out / "sweep.json").read_text())
    (row,) = data["trials"]
    assert row["status"] == "done" and row["updates"] == 3, text
    # the trial ran train's own loop: its weights are those of `train` with the same options
    ref = tmp_path / "ref"
    run_train(TrainArgs(case=4, seed=0, out=ref, episodes=6, grid_size=12, agents=2, num_envs=2, max_steps=20,
                        eval_episodes=0, progress=False))
    from safetensors.numpy import load_file

    for k in range(2):  # tensors, not bytes: safetensors writes its metadata in hash-map order
        got, want = (load_file(str(d / f"agent_{k}.safetensors")) for d in (out / row["trial"], ref))
        assert got.keys() == want.keys() and all((got[n] == want[n]).all() for n in want)


def test_a_trial_tune_starts_over_clears_what_its_interrupted_attempt_left(tmp_path, monkeypatch) -> None:
    """A sweep stopped after a trial saved its first checkpoint but before Tune kept it restarts that
    trial from nothing: what the first attempt left in the trial's folder (a checkpoint, a policy)
    must not make it fail with "already holds a training run" (seen once in a fresh-clone run)."""
    from ray import tune

    from explore_viz.learn.sweep import run_trial
    from explore_viz.learn.train import TrainArgs, run_train

    (trial,) = plan(SweepArgs(case=[4], seed=[0], set=["episodes=4", "checkpoint_every=1", "grid_size=12",
                                                       "agents=2", "num_envs=2", "max_steps=20"]))
    root = tmp_path / "sw"
    folder = root / trial["name"]
    run_train(TrainArgs(**{**trial["train"], "out": folder, "episodes": 2, "progress": False}))  # the first attempt
    assert (folder / "checkpoint").is_dir() and (folder / "policy.json").is_file()
    reports: list[dict] = []
    monkeypatch.setattr(tune, "get_checkpoint", lambda: None)  # Tune kept no checkpoint of it
    monkeypatch.setattr(tune, "report", lambda metrics, checkpoint=None: reports.append(dict(metrics)))
    run_trial({"trial": trial, "sweep": {"root": str(root), "val_episodes": 0, "val_max_steps": 30}})
    meta = json.loads((folder / "policy.json").read_text())
    assert meta["training"]["updates"] == 2  # 4 episodes of 2 envs: the whole run, from the start
    assert reports[-1]["finished"] == 1.0
