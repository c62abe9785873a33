"""Training, resume, baselines and evaluation end to end (small arenas, ~30 s in all)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from explore_viz.env import BatchedExplorationEnv, EnvConfig
from explore_viz.errors import UserError
from explore_viz.learn.checkpoint import load_tensors, read_checkpoint_state
from explore_viz.learn.evaluate import EvaluateArgs, mean_episode_return, run_evaluate
from explore_viz.learn.happo import Happo, HappoConfig
from explore_viz.learn.policy import FrontierPolicy, NetworkPolicy, RandomPolicy, load_policy
from explore_viz.learn.train import TrainArgs, run_train

BENCH = Path(__file__).resolve().parents[2] / "shared" / "arenas" / "explore-bench"


@pytest.mark.slow
def test_short_happo_training_beats_random() -> None:
    # 12x12, 2 agents, 50-step episodes: 25 updates of 8 envs (20k agent-steps, ~12 s on 2 cores).
    # Measured: trained 4.6 vs random -1.7 (frontier 7.9) mean return on 16 held-out arenas.
    ec = EnvConfig(grid_size=12, n_agents=2, max_steps=50, study_case=4)
    h = Happo(HappoConfig(num_envs=8, actor_minibatches=4), ec, seed=0, threads=1)
    for _ in range(25):
        h.iteration()
    trained = mean_episode_return(NetworkPolicy(h.actors, "compact", seed=0), ec, 16)
    random = mean_episode_return(RandomPolicy(2, seed=0), ec, 16)
    assert trained > random + 3.0, (trained, random)


def _small_args(out: Path, episodes: int, resume: bool = False) -> TrainArgs:
    return TrainArgs(case=4, out=out, episodes=episodes, seed=7, resume=resume, arch="compact", num_envs=2, grid_size=12, agents=2,
                     max_steps=20, checkpoint_every=1, eval_episodes=0, threads=1, progress=False)


def test_resume_equals_uninterrupted_run(tmp_path) -> None:
    assert run_train(_small_args(tmp_path / "full", 8)) == 0  # 4 updates
    assert run_train(_small_args(tmp_path / "part", 4)) == 0  # 2 updates ...
    assert run_train(_small_args(tmp_path / "part", 8, resume=True)) == 0  # ... then 2 more
    a = load_tensors(tmp_path / "full" / "checkpoint" / "state.safetensors")
    b = load_tensors(tmp_path / "part" / "checkpoint" / "state.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    rows_a = list(csv.DictReader(open(tmp_path / "full" / "train.csv")))
    rows_b = list(csv.DictReader(open(tmp_path / "part" / "train.csv")))
    assert [r["ep_return"] for r in rows_a] == [r["ep_return"] for r in rows_b] and len(rows_a) == 4
    meta = json.loads((tmp_path / "part" / "policy.json").read_text())
    assert meta["arch"] == "compact" and meta["study_case"] == 4 and meta["training"]["updates"] == 4
    # its training.command is that of the uninterrupted run (the resume's --episodes 8): the one
    # command that gives these weights (docs/learning.md)
    full = json.loads((tmp_path / "full" / "policy.json").read_text())["training"]["command"]
    assert meta["training"]["command"] == full.replace(str(tmp_path / "full"), str(tmp_path / "part"))
    assert (tmp_path / "part" / "train.png").is_file()
    pol = load_policy(tmp_path / "part", EnvConfig(grid_size=12, n_agents=2))
    assert pol.n_agents == 2
    with pytest.raises(UserError, match="already holds a training run"):
        run_train(_small_args(tmp_path / "part", 8))
    bad = _small_args(tmp_path / "part", 8, resume=True)
    bad.seed = 8
    with pytest.raises(UserError, match="seed"):
        run_train(bad)


def test_snapshots_are_policy_folders_of_those_updates(tmp_path) -> None:
    args = _small_args(tmp_path / "snap", 8)  # 4 updates
    args.snapshot_every = 2
    assert run_train(args) == 0
    snaps = sorted(p.name for p in (tmp_path / "snap" / "snapshots").iterdir())
    assert snaps == ["update_0002", "update_0004"]
    meta = json.loads((tmp_path / "snap" / "snapshots" / "update_0002" / "policy.json").read_text())
    assert meta["training"]["updates"] == 2
    final = load_tensors(tmp_path / "snap" / "agent_0.safetensors")
    last = load_tensors(tmp_path / "snap" / "snapshots" / "update_0004" / "agent_0.safetensors")
    mid = load_tensors(tmp_path / "snap" / "snapshots" / "update_0002" / "agent_0.safetensors")
    assert all(torch.equal(final[k], last[k]) for k in final)  # the last snapshot is the final policy
    assert any(not torch.equal(final[k], mid[k]) for k in final)  # an earlier one is not
    assert load_policy(tmp_path / "snap" / "snapshots" / "update_0002", EnvConfig(grid_size=12, n_agents=2)).n_agents == 2
    # The budget only bounds the loop: a run stopped at 2 updates is that snapshot (how the
    # shipped cases 1-3 state their commands).
    assert run_train(_small_args(tmp_path / "short", 4)) == 0
    short = load_tensors(tmp_path / "short" / "agent_0.safetensors")
    assert short.keys() == mid.keys() and all(torch.equal(short[k], mid[k]) for k in mid)
    bad = _small_args(tmp_path / "other", 8)
    bad.snapshot_every = -1
    with pytest.raises(UserError, match="--snapshot-every >= 0"):
        run_train(bad)
    assert not (tmp_path / "other").exists()  # refused before anything is created


def test_frontier_corridor_exact_steps() -> None:
    # A 1-cell corridor y = 10, x = 0..19 in a 20x20 arena; one agent at its left end.
    # Detection padding 2: at x the agent knows x-2..x+2, so after k steps right it knows
    # x = 0..k+2, i.e. k+3 of the 20 free cells. 90 % = 18 cells needs k = 15, and the nearest
    # frontier (the last known cell, 2 ahead) always lies straight ahead: exactly 15 steps.
    grid = np.ones((20, 20), dtype=np.uint8)
    grid[10, :] = 0
    cfg = EnvConfig(grid_size=20, n_agents=1, max_steps=100)
    env = BatchedExplorationEnv(cfg, num_envs=1, autoreset=False)
    env.reset(arenas=[grid], starts=[[(10, 0)]])
    pol = FrontierPolicy(1, seed=0)
    for step in range(1, 101):
        _, _, _, term, _, info = env.step(pol.act_batch(env.maps, env.action_masks))
        if term[0]:
            break
    assert step == 15


@pytest.mark.skipif(not BENCH.is_dir(), reason="explore-bench arenas not available")
def test_frontier_explores_explore_bench_maps() -> None:
    # Lower bound (physics of the model): team coverage is at most the union of the agents' own
    # detections, which starts at <= 25 cells per agent and grows by <= e_max = 9 cells per agent
    # and step, so n_steps >= (0.9·F - 25·N) / (9·N). Upper bound: every map must be explored
    # within 400 steps (24 runs measured: 15..260 steps; the paper's HAPPO needs 454 ± 185 on
    # random arenas).
    from explore_viz.learn.evaluate import evaluate_policy, make_tasks

    cfg = EnvConfig(max_steps=400)
    tasks = make_tasks(12, 0, BENCH)
    results = evaluate_policy("frontier", cfg, tasks, show_progress=False)
    for task, r in zip(tasks, results):
        free = int((task.arena == 0).sum())
        assert r.reached, task.name
        assert r.n_steps >= (0.9 * free - 25 * 4) / (9 * 4), task.name


def test_evaluate_writes_table_files(tmp_path, capsys) -> None:
    args = EvaluateArgs(policy=["frontier", "random"], episodes=4, max_steps=120, out=tmp_path / "ev",
                        grid_size=12, agents=2, num_envs=2)
    assert run_evaluate(args) == 0
    printed = capsys.readouterr().out
    assert "n_steps mean" in printed and "robustness" in printed and "frontier" in printed
    data = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert set(data["summary"]) == {"frontier", "random"}
    assert data["summary"]["frontier"]["robustness"] == 1.0  # 12x12 with 2 agents: easy
    rows = list(csv.DictReader(open(tmp_path / "ev" / "episodes.csv")))
    assert len(rows) == 8
    assert (tmp_path / "ev" / "steps.png").is_file() and (tmp_path / "ev" / "coverage.png").is_file()
    md = (tmp_path / "ev" / "results.md").read_text().splitlines()
    assert md[0].startswith("environment (every policy): 12x12 grid, 2 agents")  # the comparison's header
    table = md[md.index("") + 1:]
    assert table[2].startswith("| frontier |") and table[2].endswith("| 1.00 |")
    assert any(line.startswith("| paper case 4 | 454.33 |") for line in md)
    # Same seed -> the same arenas and the same numbers.
    assert run_evaluate(EvaluateArgs(policy=["frontier"], episodes=4, max_steps=120, grid_size=12, agents=2,
                                     num_envs=2, out=tmp_path / "ev2")) == 0
    again = json.loads((tmp_path / "ev2" / "results.json").read_text())
    assert again["summary"]["frontier"] == data["summary"]["frontier"]
    with pytest.raises(UserError, match="no such file"):
        run_evaluate(EvaluateArgs(policy=["frontier"], arenas=tmp_path / "missing.json"))


def test_ctrl_c_saves_and_exits_cleanly(tmp_path) -> None:
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    code = ("import sys; from pathlib import Path; from explore_viz.learn.train import TrainArgs, run_train; "
            f"sys.exit(run_train(TrainArgs(out=Path({str(out)!r}), episodes=100000, arch='compact', num_envs=2, grid_size=12, agents=2, "
            "max_steps=20, checkpoint_every=1000, eval_episodes=0, progress=False)))")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 60
        while not (out / "checkpoint" / "state.safetensors").is_file() and time.time() < deadline:
            time.sleep(0.2)
        time.sleep(1.0)  # a few updates
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    assert "interrupted" in output
    state = read_checkpoint_state(out / "checkpoint")
    assert state["update_idx"] >= 1  # saved at the interruption, not only at the start
    rows = list(csv.DictReader(open(out / "train.csv")))
    assert len(rows) == state["update_idx"]


def test_imitation_warm_start_and_init_from(tmp_path) -> None:
    args = _small_args(tmp_path / "bc", 2)
    args.imitate_frontier = 600
    args.critic_warmup = 1
    assert run_train(args) == 0
    meta = json.loads((tmp_path / "bc" / "imitation" / "policy.json").read_text())
    assert meta["training"]["imitation"]["samples"] >= 600
    warm = _small_args(tmp_path / "warm", 2)
    warm.init_from = tmp_path / "bc" / "imitation"
    assert run_train(warm) == 0
    bad = _small_args(tmp_path / "bad", 2)
    bad.init_from = tmp_path / "bc" / "imitation"
    bad.agents = 3
    with pytest.raises(UserError, match="controls 2 agents"):
        run_train(bad)


def test_coordinated_imitation_on_soft_labels(tmp_path) -> None:
    args = _small_args(tmp_path / "bc", 2)
    args.arch, args.imitate_coordinated, args.env = "assigned_small", 600, ["arena_generator=rooms"]
    assert run_train(args) == 0
    meta = json.loads((tmp_path / "bc" / "imitation" / "policy.json").read_text())
    assert meta["arch"] == "assigned_small" and meta["training"]["algorithm"].endswith("coordinated baseline")
    imitation = meta["training"]["imitation"]
    assert imitation["samples"] >= 600 and 0.0 <= imitation["bc_accuracy"] <= 1.0
    command = json.loads((tmp_path / "bc" / "policy.json").read_text())["training"]["command"]
    assert "--imitate-coordinated 600" in command and command.endswith("--env arena_generator=rooms")
    assert command.count("--env") == 1
    both = _small_args(tmp_path / "both", 2)
    both.imitate_frontier = both.imitate_coordinated = 10
    with pytest.raises(UserError, match="give one"):
        run_train(both)
    assert not (tmp_path / "both").exists()


class _Killed(BaseException):
    """Stands for a kill: nothing of the run's own error handling catches it."""


@pytest.fixture
def quick_plots(monkeypatch):
    """train.png as a placeholder, still committed like the real one (matplotlib takes ~1 s a plot)."""
    from explore_viz.fileio import atomic_write_bytes
    from explore_viz.learn import train

    monkeypatch.setattr(train.Run, "plot", lambda self, rows: atomic_write_bytes(self.out / "train.png", b"png"))


def _final_state(out: Path) -> tuple[dict[str, torch.Tensor], list[dict[str, str]]]:
    return load_tensors(out / "checkpoint" / "state.safetensors"), list(csv.DictReader(open(out / "train.csv")))


def test_a_kill_between_any_two_file_writes_leaves_a_resumable_run(tmp_path, monkeypatch, quick_plots) -> None:
    # Every file of a run is committed by one os.replace (temp file -> name). Killing the run
    # just before its k-th commit, for every k of a checkpoint, must leave a run that resumes
    # to exactly the weights and curve of an uninterrupted one.
    import os
    import shutil

    assert run_train(_small_args(tmp_path / "full", 4)) == 0  # 2 updates
    want_tensors, want_rows = _final_state(tmp_path / "full")
    assert run_train(_small_args(tmp_path / "base", 2)) == 0  # 1 update ...
    real_replace = os.replace
    commits: list[str] = []

    def counting(src, dst, *a, **kw):
        commits.append(str(dst))
        return real_replace(src, dst, *a, **kw)

    shutil.copytree(tmp_path / "base", tmp_path / "probe")
    monkeypatch.setattr(os, "replace", counting)
    assert run_train(_small_args(tmp_path / "probe", 4, resume=True)) == 0  # ... then 1 more
    monkeypatch.setattr(os, "replace", real_replace)
    # One checkpoint's commits: those before the first name written twice (the rest repeat them).
    first_checkpoint = commits[:next(i for i, c in enumerate(commits) if c in commits[:i])]
    assert any(c.endswith("state.safetensors") for c in first_checkpoint) and len(first_checkpoint) >= 5
    for k in range(len(first_checkpoint)):
        run = tmp_path / f"killed_before_commit_{k}"
        shutil.copytree(tmp_path / "base", run)
        calls = [0]

        def dying(src, dst, *a, **kw):
            if calls[0] == k:
                raise _Killed
            calls[0] += 1
            return real_replace(src, dst, *a, **kw)

        monkeypatch.setattr(os, "replace", dying)
        with pytest.raises(_Killed):
            run_train(_small_args(run, 4, resume=True))
        monkeypatch.setattr(os, "replace", real_replace)
        assert run_train(_small_args(run, 4, resume=True)) == 0, commits[k]
        got_tensors, got_rows = _final_state(run)
        assert all(torch.equal(got_tensors[key], want_tensors[key]) for key in want_tensors), commits[k]
        assert [r["ep_return"] for r in got_rows] == [r["ep_return"] for r in want_rows], commits[k]


def test_a_process_killed_right_after_the_weights_are_written_resumes(tmp_path, quick_plots) -> None:
    # The case with a real kill (os._exit): the old two-file checkpoint died between its
    # weights and its state and could neither resume nor start over.
    import subprocess
    import sys

    assert run_train(_small_args(tmp_path / "full", 4)) == 0
    want_tensors, _ = _final_state(tmp_path / "full")
    run = tmp_path / "run"
    assert run_train(_small_args(run, 2)) == 0
    code = f"""
import os, sys
from pathlib import Path
import matplotlib.figure
matplotlib.figure.Figure.savefig = lambda self, path, **kw: (path.write(b"png") if hasattr(path, "write") else open(path, "wb").write(b"png"))  # fast
real = os.replace
def replace(src, dst, *a, **kw):
    real(src, dst, *a, **kw)
    if str(dst).endswith("state.safetensors"):
        os._exit(9)
os.replace = replace
from explore_viz.learn.train import TrainArgs, run_train
run_train(TrainArgs(case=4, out=Path({str(run)!r}), episodes=4, seed=7, resume=True, arch='compact', num_envs=2, grid_size=12,
                    agents=2, max_steps=20, checkpoint_every=1, eval_episodes=0, threads=1, progress=False))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 9, proc.stderr
    assert run_train(_small_args(run, 4, resume=True)) == 0
    got_tensors, _ = _final_state(run)
    assert all(torch.equal(got_tensors[key], want_tensors[key]) for key in want_tensors)


def test_legacy_two_file_checkpoint_still_resumes(tmp_path, quick_plots) -> None:
    from safetensors.torch import load_file, save_file

    from explore_viz.learn.checkpoint import CHECKPOINT_FILE, read_checkpoint_state

    assert run_train(_small_args(tmp_path / "full", 4)) == 0
    want_tensors, _ = _final_state(tmp_path / "full")
    run = tmp_path / "old"
    assert run_train(_small_args(run, 2)) == 0
    # Rewrite the checkpoint in the earlier layout: state.json beside a header without the state.
    folder = run / "checkpoint"
    state = read_checkpoint_state(folder)
    (folder / "state.json").write_text(json.dumps(state))
    save_file(load_file(str(folder / CHECKPOINT_FILE)), str(folder / CHECKPOINT_FILE),
              metadata={"update": str(state["update_idx"])})
    assert run_train(_small_args(run, 4, resume=True)) == 0
    got_tensors, _ = _final_state(run)
    assert all(torch.equal(got_tensors[key], want_tensors[key]) for key in want_tensors)
    assert not (folder / "state.json").exists()  # replaced by the one-file checkpoint


def _synthetic_results(policies: int, episodes: int, steps: int) -> dict:
    from explore_viz.env import metrics

    rng = np.random.default_rng(0)
    results = {}
    for p in range(policies):
        rs = []
        for j in range(episodes):
            # a realistic curve: up to 9 of ~2000 free cells a step, fewer as the arena fills up
            gains = rng.integers(0, 10, steps) * (rng.random(steps) < np.linspace(1.0, 0.2, steps))
            curve = np.round(np.minimum(np.cumsum(gains) / 2000, 1.0), 4).tolist()
            n = metrics.steps_to_target(curve, 0.9)
            rs.append(metrics.EpisodeResult(reached=n is not None, n_steps=n, steps_run=steps,
                                            final_coverage=curve[-1], jaccard=float(rng.random()),
                                            d_shared=int(rng.integers(0, 9000)),
                                            jaccard_pairs=rng.random((4, 4)).round(4).tolist(), coverage_curve=curve,
                                            seed=10**6 + j))
        results[f"policies/case{p}"] = rs
    return results


def test_results_files_stay_small_and_exact(tmp_path) -> None:
    # 6 policies x 100 episodes x 1000 steps (the evaluation of docs/results.md, no episode ending early):
    # results.json and curves.npz each stay under 500 kB, and everything reads back exactly.
    from explore_viz.env import metrics
    from explore_viz.learn.evaluate import plot_results, quick_summary
    from explore_viz.learn.results import read_results, save_results

    results = _synthetic_results(6, 100, 1000)
    summaries = {name: quick_summary(rs) for name, rs in results.items()}
    config = EnvConfig(max_steps=1000)
    save_results(tmp_path, config, {"episodes": 100}, results, summaries)
    for name in ("results.json", "curves.npz"):
        assert (tmp_path / name).stat().st_size <= 500_000, name
    config2, args2, results2, summaries2 = read_results(tmp_path)
    assert config2 == config and args2 == {"episodes": 100} and summaries2 == summaries
    assert results2 == results  # every curve, every figure
    assert {n: quick_summary(rs) for n, rs in results2.items()} == summaries
    assert summaries["policies/case0"]["episodes"] == 100 and metrics.summarize(results2["policies/case0"])
    plot_results(tmp_path, config2, results2)
    assert (tmp_path / "coverage.png").stat().st_size > 0 and (tmp_path / "steps.png").stat().st_size > 0


@pytest.mark.parametrize("folder", ["results", "results/explore-bench"])
def test_committed_results_are_small_and_match_their_summaries(folder) -> None:
    from explore_viz.learn.evaluate import quick_summary
    from explore_viz.learn.results import read_results

    out = Path(__file__).resolve().parents[1] / "policies" / folder
    for name in ("results.json", "curves.npz"):
        assert (out / name).stat().st_size <= 500_000, name
    config, args, results, summaries = read_results(out)
    assert list(results) == args["policy"] and config.max_steps == 1000
    for name, rs in results.items():
        assert len(rs) == args["episodes"]
        # the figures the results table (docs/results.md) shows (files written before the comm counter lack its mean)
        summary = quick_summary(rs)
        assert {k: summary[k] for k in summaries[name]} == summaries[name], name
        assert all(len(r.coverage_curve) == r.steps_run for r in rs)
        assert all(r.coverage_curve[-1] == pytest.approx(r.final_coverage, abs=5e-5) for r in rs)


# --- one source for the hyper-parameters: HappoConfig -> TrainArgs -> flags ----------------------


def test_every_happo_hyper_parameter_is_a_train_flag_with_its_default() -> None:
    import dataclasses

    import tyro

    from explore_viz.learn.train import command_line, happo_config_of

    defaults = TrainArgs()
    assert defaults.arch == "assigned_small"  # train's default is the shipped policies' network
    for f in dataclasses.fields(HappoConfig):
        if f.name != "arch":
            assert getattr(defaults, f.name) == getattr(HappoConfig(), f.name), f.name
    argv = ["--case", "2", "--ppo-epochs", "3", "--no-random-order", "--gamma", "0.9", "--actor-lr", "1e-4",
            "--num-envs", "16", "--actor-minibatches", "1"]
    args = tyro.cli(TrainArgs, args=argv)
    cfg = happo_config_of(args)
    assert (cfg.ppo_epochs, cfg.random_order, cfg.gamma, cfg.actor_lr, cfg.num_envs, cfg.actor_minibatches) == \
        (3, False, 0.9, 1e-4, 16, 1)
    # The command a run records reproduces its arguments.
    again = tyro.cli(TrainArgs, args=__import__("shlex").split(command_line(args))[2:])
    assert happo_config_of(again) == cfg and again.case == 2


def test_minutes_count_every_start_of_the_run(tmp_path) -> None:
    # --minutes is the run's budget, its starts together: a resume whose --minutes the time before
    # already spent stops at once (before, each start had its own budget and it ran on).
    assert run_train(_small_args(tmp_path / "run", 4)) == 0  # 2 updates
    wall_before = read_checkpoint_state(tmp_path / "run" / "checkpoint")["wall_s"]
    assert wall_before > 0
    resumed = _small_args(tmp_path / "run", 8, resume=True)
    resumed.minutes = wall_before / 60 / 2
    assert run_train(resumed) == 0
    assert read_checkpoint_state(tmp_path / "run" / "checkpoint")["update_idx"] == 2
    meta = json.loads((tmp_path / "run" / "policy.json").read_text())["training"]
    assert meta["updates"] == 2 and f"--minutes {resumed.minutes}" in meta["command"]


def test_shipped_commands_still_parse_to_themselves() -> None:
    import shlex

    import tyro

    from explore_viz.learn.train import command_line

    root = Path(__file__).resolve().parents[1] / "policies"
    for folder in sorted(root.glob("case*")):
        command = json.loads((folder / "policy.json").read_text())["training"]["command"]
        args = tyro.cli(TrainArgs, args=shlex.split(command)[2:])
        assert command_line(args) == command


def test_resume_refuses_another_hyper_parameter(tmp_path) -> None:
    assert run_train(_small_args(tmp_path / "run", 2)) == 0
    again = _small_args(tmp_path / "run", 4, resume=True)
    again.ppo_epochs = 2
    with pytest.raises(UserError, match="ppo_epochs"):
        run_train(again)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a machine without CUDA")
def test_device_cuda_without_gpu_is_a_clear_error(tmp_path) -> None:
    args = _small_args(tmp_path / "gpu", 2)
    args.device = "cuda"
    with pytest.raises(UserError, match="--device cuda: no CUDA device"):
        run_train(args)
    assert not (tmp_path / "gpu").exists()


def test_bad_hyper_parameter_is_a_one_line_error_naming_the_flag(tmp_path, capsys) -> None:
    from explore_viz.cli import main

    out = tmp_path / "bad"
    assert main(["train", "--out", str(out), "--ppo-epochs", "0"]) == 2
    assert capsys.readouterr().err.strip() == "explore-viz: error: --ppo-epochs must be positive, got 0"
    assert not out.exists()


def test_final_evaluation_runs_on_validation_arenas(tmp_path) -> None:
    """A run's own evaluation (policy.json) uses the validation seed, whatever the training seed,
    so nobody picks a run by the test arenas (seed 0)."""
    from explore_viz.learn.evaluate import VALIDATION_SEED, eval_seed

    args = _small_args(tmp_path / "run", 2)
    args.seed, args.eval_episodes = 0, 2
    assert run_train(args) == 0
    evaluation = json.loads((tmp_path / "run" / "policy.json").read_text())["evaluation"]
    assert evaluation["seed"] == VALIDATION_SEED == 1 and evaluation["split"] == "validation"
    assert evaluation["summary"]["episodes"] == 2 and eval_seed(VALIDATION_SEED, 0) != eval_seed(0, 0)


def test_evaluation_arenas_do_not_follow_a_policys_training_generator(tmp_path) -> None:
    """A policy trained on `--env arena_generator=mix` is evaluated on the usual (rectangles)
    arenas unless --env says otherwise: its test figures stay comparable."""
    from explore_viz.learn.evaluate import resolve_config

    args = _small_args(tmp_path / "mix", 2)
    args.env = ["arena_generator=mix"]
    assert run_train(args) == 0
    meta = json.loads((tmp_path / "mix" / "policy.json").read_text())
    assert meta["env_config"]["arena_generator"] == "mix"
    config = resolve_config(EvaluateArgs(policy=[str(tmp_path / "mix")]))
    assert config.arena_generator == "rectangles" and config.grid_size == 12
