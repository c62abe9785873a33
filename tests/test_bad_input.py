"""Bad input loses nothing and ends with one line naming the flag or file (docs/bad-input.md).

Each case runs the real command through ``explore_viz.cli.main`` where it can; work that must
not start (an evaluation, a simulation) is replaced by a function that fails the test if called.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest

from explore_viz.cli import main
from explore_viz.env import load_arena
from explore_viz.errors import UserError
from explore_viz.learn.policy import read_policy_meta

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--grid-size", "12", "--agents", "2"]


def _one_line_error(capsys, code: int) -> str:
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("explore-viz: error: "), err
    return err[0]


def _digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def _must_not_run(*args, **kwargs):
    raise AssertionError("the work started although its output path is bad")


def _write_arena(path: Path, rows: list[str], **fields) -> Path:
    path.write_text(json.dumps({"name": "t", "rows": rows, **fields}))
    return path


OPEN_12 = ["." * 12] * 12


# --- 1. train --out on a policy folder ------------------------------------------------------


def test_train_refuses_an_existing_policy_folder(tmp_path, capsys) -> None:
    pcopy = tmp_path / "pcopy"
    shutil.copytree(ROOT / "policies" / "case4", pcopy)
    before = _digest(pcopy)
    argv = ["train", "--case", "4", "--out", str(pcopy), "--episodes", "2", "--num-envs", "2", "--max-steps", "10",
            "--eval-episodes", "0", "--no-progress", *TINY]
    line = _one_line_error(capsys, main(argv))
    assert str(pcopy) in line and "already holds a policy" in line and "--overwrite" in line
    assert _digest(pcopy) == before  # nothing replaced
    assert main([*argv, "--overwrite"]) == 0  # said explicitly: replaced
    assert read_policy_meta(pcopy)["grid_size"] == 12


# --- 3. evaluate / simulate --out checked before the work -----------------------------------


def test_evaluate_out_under_a_file_fails_before_the_first_episode(tmp_path, capsys, monkeypatch) -> None:
    from explore_viz.learn import evaluate

    monkeypatch.setattr(evaluate, "evaluate_policy", _must_not_run)
    (tmp_path / "FILE").write_text("x")
    line = _one_line_error(capsys, main(["evaluate", "--episodes", "2", *TINY, "--out", str(tmp_path / "FILE" / "res")]))
    assert "--out" in line and "is a file" in line
    line = _one_line_error(capsys, main(["evaluate", "--episodes", "2", *TINY, "--out", str(tmp_path / "FILE")]))
    assert "--out" in line and "is a file" in line


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_evaluate_out_in_a_read_only_folder_fails_before_the_first_episode(tmp_path, capsys, monkeypatch) -> None:
    from explore_viz.learn import evaluate

    monkeypatch.setattr(evaluate, "evaluate_policy", _must_not_run)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        line = _one_line_error(capsys, main(["evaluate", "--episodes", "2", *TINY, "--out", str(ro / "res")]))
    finally:
        ro.chmod(0o755)
    assert "--out" in line and "cannot write" in line


def test_simulate_out_under_a_file_fails_before_the_run(tmp_path, capsys, monkeypatch) -> None:
    from explore_viz.robots import simulate

    monkeypatch.setattr(simulate, "simulate", _must_not_run)
    (tmp_path / "FILE").write_text("x")
    line = _one_line_error(capsys, main(["simulate", "--out", str(tmp_path / "FILE" / "x.json")]))
    assert "--out" in line and "is a file" in line
    # a table (several setups) writes a folder: one under a file fails before any run
    line = _one_line_error(capsys, main(["simulate", "--setup", "1", "2", "--out", str(tmp_path / "FILE" / "table")]))
    assert "--out" in line and "file" in line


def test_check_writable_output_creates_nothing(tmp_path) -> None:
    from explore_viz.fileio import check_writable_output

    target = tmp_path / "a" / "b"
    assert check_writable_output(target, "--out") == target
    assert check_writable_output(tmp_path / "a" / "x.json", "--out", kind="file") == tmp_path / "a" / "x.json"
    assert list(tmp_path.iterdir()) == []  # checked, not created


# --- 6. tracebacks --------------------------------------------------------------------------


def test_deeply_nested_arena_json_is_one_line(tmp_path, capsys) -> None:
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="deep.json: JSON nested too deeply"):
        load_arena(deep)  # the app's arena loader turns this ValueError into a notification
    line = _one_line_error(capsys, main(["evaluate", "--episodes", "1", *TINY, "--arenas", str(deep)]))
    assert "deep.json" in line and "nested too deeply" in line


def test_the_app_refuses_a_deeply_nested_arena_in_one_line(tmp_path) -> None:
    from explore_viz.app.session import Session

    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    session = Session(policy="manual", seed=0)
    with pytest.raises(UserError, match="deep.json: JSON nested too deeply"):  # the server notifies it
        session.editor.load_arena_file(deep)
    with pytest.raises(UserError, match="nested too deeply"):
        session.editor.load_arena_bytes("up.json", deep.read_bytes())


def _policy_with(tmp_path: Path, **changes) -> Path:
    folder = tmp_path / "pol"
    shutil.copytree(ROOT / "policies" / "case4", folder)
    meta = json.loads((folder / "policy.json").read_text())
    meta.update(changes)
    (folder / "policy.json").write_text(json.dumps(meta))
    return folder


@pytest.mark.parametrize("changes, message", [
    ({"grid_size": None}, "'grid_size' must be a positive integer, got null"),
    ({"grid_size": "abc"}, "'grid_size' must be a positive integer, got \"abc\""),
    ({"n_agents": True}, "'n_agents' must be a positive integer, got true"),
    ({"n_agents": 2.5}, "'n_agents' must be a positive integer, got 2.5"),
    ({"study_case": 9}, "'study_case' must be one of 1, 2, 3, 4, got 9"),
    ({"env_config": "x"}, "'env_config' must be an object"),
    ({"grid_size": 40}, "'grid_size' is 40 but env_config says 50"),
])
def test_bad_policy_json_names_the_file_and_the_key(tmp_path, changes, message) -> None:
    folder = _policy_with(tmp_path, **changes)
    with pytest.raises(UserError) as err:
        read_policy_meta(folder)
    assert str(err.value) == f"{folder / 'policy.json'}: {message}"


def test_binary_policy_json_names_the_file(tmp_path) -> None:
    folder = _policy_with(tmp_path)
    (folder / "policy.json").write_bytes(bytes(range(256)))
    with pytest.raises(UserError, match=r"pol/policy.json: not a text file"):
        read_policy_meta(folder)


@pytest.mark.parametrize("command", [
    ["evaluate", "--episodes", "1"],
    ["record", "--out", "{tmp}/r.rrd", "--steps", "1"],
    ["train", "--out", "{tmp}/run", "--episodes", "1", "--no-progress", "--init-from"],
])
def test_null_grid_size_in_policy_json_is_one_line_in_every_command(tmp_path, capsys, command) -> None:
    folder = _policy_with(tmp_path, grid_size=None)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in command]
    argv += [str(folder)] if argv[-1] == "--init-from" else ["--policy", str(folder)]
    line = _one_line_error(capsys, main(argv))
    assert f"{folder / 'policy.json'}: 'grid_size' must be a positive integer, got null" in line
    assert not (tmp_path / "run").exists()


# --- 7. one line that says what and where ----------------------------------------------------


def test_negative_seed_names_the_flag(capsys) -> None:
    line = _one_line_error(capsys, main(["evaluate", "--seed", "-5", "--episodes", "1", *TINY]))
    assert line == "explore-viz: error: --seed must be a non-negative integer, got -5"


def test_wrong_size_arena_names_the_file(tmp_path, capsys, monkeypatch) -> None:
    from explore_viz.learn import evaluate

    monkeypatch.setattr(evaluate, "evaluate_policy", _must_not_run)
    small = _write_arena(tmp_path / "small.json", OPEN_12)
    # Without a grid size the env takes the arena's (issue 27); one given explicitly must fit.
    line = _one_line_error(capsys, main(["evaluate", "--episodes", "1", "--env", "grid_size=50", "--arenas", str(small)]))
    assert line == f"explore-viz: error: --arenas {small}: the arena is 12x12, the environment is 50x50"
    starts = _write_arena(tmp_path / "starts.json", OPEN_12, starts=[[0, 0], [1, 1], [2, 2]])
    line = _one_line_error(capsys, main(["evaluate", "--episodes", "1", *TINY, "--arenas", str(starts)]))
    assert line == f"explore-viz: error: --arenas {starts}: 3 starts for 2 agents"


@pytest.mark.parametrize("argv, names", [
    (["evaluate", "--episodes", "abc"], "--episodes"),
    (["evaluate", "--epsiodes", "3"], "--epsiodes"),
    (["train", "--case"], "--case"),
])
def test_a_bad_argument_is_one_line_plus_see_help(capsys, argv, names) -> None:
    line = _one_line_error(capsys, main(argv))
    assert names in line and line.endswith(f"see explore-viz {argv[0]} --help")


# --- 8. values accepted silently -------------------------------------------------------------


@pytest.mark.parametrize("fields, message", [
    ({"starts": [[1.5, 2], [3, 3]]}, "start of agent_0 [1.5, 2] must be a (y, x) pair of whole numbers"),
    ({"starts": [[True, 2], [3, 3]]}, "start of agent_0 [True, 2] must be a (y, x) pair of whole numbers"),
    ({"starts": [[1, "2"], [3, 3]]}, "start of agent_0 [1, '2'] must be a (y, x) pair of whole numbers"),
    ({"cell_size": float("nan")}, "'cell_size' must be a positive number, got NaN"),
    ({"cell_size": True}, "'cell_size' must be a positive number, got true"),
    ({"cell_size": float("inf")}, "'cell_size' must be a positive number, got Infinity"),
])
def test_arena_values_that_were_accepted_silently(tmp_path, fields, message) -> None:
    path = _write_arena(tmp_path / "a.json", OPEN_12, **fields)
    with pytest.raises(ValueError) as err:
        load_arena(path)
    assert str(err.value) == f"{path}: {message}"


def test_whole_number_starts_still_load(tmp_path) -> None:
    arena = load_arena(_write_arena(tmp_path / "a.json", OPEN_12, starts=[[1.0, 2], [3, 3]]))
    assert arena.starts == [(1, 2), (3, 3)] and all(type(v) is int for s in arena.starts for v in s)


# --- 9. train leaves no empty folder; a run folder is a policy from the start -----------------


def _tiny_train(out: Path, **changes):
    from explore_viz.learn.train import TrainArgs

    args = TrainArgs(case=4, out=out, episodes=4, seed=0, arch="compact", num_envs=2, grid_size=12, agents=2, max_steps=10,
                     checkpoint_every=1, eval_episodes=0, threads=1, progress=False)
    for k, v in changes.items():
        setattr(args, k, v)
    return args


class _Stop(Exception):
    pass


def test_failed_train_removes_the_empty_out_folder_it_created(tmp_path, monkeypatch) -> None:
    from explore_viz.learn import train

    def broken(*args, **kwargs):
        raise _Stop

    monkeypatch.setattr(train, "Happo", broken)
    with pytest.raises(_Stop):
        train.run_train(_tiny_train(tmp_path / "new" / "run"))
    assert list(tmp_path.iterdir()) == []
    kept = tmp_path / "kept"
    kept.mkdir()
    with pytest.raises(_Stop):
        train.run_train(_tiny_train(kept))
    assert kept.is_dir()  # not this run's to remove


def test_run_folder_is_a_policy_before_the_first_update(tmp_path, monkeypatch) -> None:
    from explore_viz.env import EnvConfig
    from explore_viz.learn import train
    from explore_viz.learn.policy import load_policy

    out = tmp_path / "run"
    seen = []

    def first_update(self, *args, **kwargs):
        seen.append(load_policy(out, EnvConfig(grid_size=12, n_agents=2)).n_agents)
        raise _Stop

    monkeypatch.setattr(train.Happo, "iteration", first_update)
    with pytest.raises(_Stop):
        train.run_train(_tiny_train(out))
    assert seen == [2]


@pytest.mark.parametrize("flag, value, message", [
    ("--threads", "0", "--threads must be >= 1, got 0"),
    ("--imitate-frontier", "-5", "--imitate-frontier must be >= 0, got -5"),
    ("--critic-warmup", "-1", "--critic-warmup must be >= 0, got -1"),
    ("--eval-episodes", "-1", "--eval-episodes must be >= 0, got -1"),
    ("--minutes", "-1", "--minutes must be positive, got -1.0"),
    ("--actor-lr", "-1", "--actor-lr must be a positive number, got -1.0"),
    ("--critic-lr", "nan", "--critic-lr must be a positive number, got nan"),
])
def test_train_numbers_that_were_accepted_silently(tmp_path, capsys, flag, value, message) -> None:
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), "--episodes", "2", "--num-envs", "2", "--max-steps", "10", "--no-progress",
            *TINY, flag, value]
    assert _one_line_error(capsys, main(argv)) == f"explore-viz: error: {message}"
    assert not out.exists()


@pytest.mark.parametrize("flag, value, message", [
    ("--case", "7", "--case must be one of (1, 2, 3, 4), got 7"),
    ("--grid-size", "2", "--grid-size must be at least 3, got 2"),
    ("--max-steps", "0", "--max-steps must be a positive integer, got 0"),
])
def test_train_env_errors_name_the_flag(tmp_path, capsys, flag, value, message) -> None:
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), "--episodes", "2", "--no-progress", flag, value]
    assert _one_line_error(capsys, main(argv)) == f"explore-viz: error: {message}"
    assert not out.exists()
