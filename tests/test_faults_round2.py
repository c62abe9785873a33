"""Faults, round two (issue #30): no hang, no traceback, no half-written file, no silent acceptance.

Each case runs the real command through ``explore_viz.cli.main`` where it can; work that must not
start is replaced by a function that fails the test if called. A full disk is a real 64 KiB tmpfs
when this process may mount one (root), else the write is made to raise ENOSPC.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from explore_viz.cli import main
from explore_viz.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--grid-size", "12", "--agents", "2"]
OPEN_12 = ["." * 12] * 12


def _one_line_error(capsys, code: int) -> str:
    """The command's one error line (progress bars of work that ran before a late failure, such
    as a full disk at the end, are not errors and are left out)."""
    assert code == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "ep/s]" not in line and line.strip()]
    assert len(err) == 1 and err[0].startswith("explore-viz: error: "), err
    return err[0]


def _must_not_run(*args, **kwargs):
    raise AssertionError("the work started although its input is bad")


@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "pipe.json"
    os.mkfifo(path)
    return path


def _in_thread(fn, timeout: float = 60.0):
    """Run fn in a thread; a hang fails the test instead of the suite."""
    box: dict = {}

    def run() -> None:
        try:
            box["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed to the test
            box["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), "hung (reading a FIFO nobody writes to?)"
    if "error" in box:
        raise box["error"]
    return box.get("value")


# --- the one bounded, regular-file read ---------------------------------------------------------


def test_read_bounded_refuses_fifos_devices_folders_and_big_files(tmp_path, fifo) -> None:
    from explore_viz.fileio import read_bounded

    with pytest.raises(ValueError, match=r"pipe.json: not a regular file \(a FIFO\)$"):
        _in_thread(lambda: read_bounded(fifo, "arena"))
    with pytest.raises(ValueError, match=r"/dev/zero: not a regular file \(a character device\)"):
        read_bounded("/dev/zero", "world")
    with pytest.raises(ValueError, match="is a folder"):
        read_bounded(tmp_path, "arena")
    big = tmp_path / "big.json"
    big.write_bytes(b" " * 101)
    with pytest.raises(ValueError, match=r"big.json: 101 bytes, more than the 100 a policy file may have"):
        read_bounded(big, "policy", limit=100)
    big.write_bytes(b" " * 100)
    assert read_bounded(big, "policy", limit=100) == b" " * 100  # the limit itself is allowed


@pytest.mark.parametrize("argv", [
    ["record", "--policy", "random", "--out", "{tmp}/r.rrd", "--steps", "1", "--no-progress", "--arena", "{src}"],
    ["simulate", "--world", "{src}", "--max-steps", "1"],
    ["evaluate", "--episodes", "1", *TINY, "--arenas", "{src}"],
])
@pytest.mark.parametrize("source", ["fifo", "/dev/zero"])
def test_fifo_and_dev_zero_as_input_file_are_one_line(tmp_path, capsys, fifo, argv, source) -> None:
    src = str(fifo) if source == "fifo" else source
    argv = [a.replace("{tmp}", str(tmp_path)).replace("{src}", src) for a in argv]
    line = _one_line_error(capsys, _in_thread(lambda: main(argv)))
    assert src in line and "not a regular file" in line, line
    assert not (tmp_path / "r.rrd").exists()


def test_fifo_policy_json_is_one_line(tmp_path) -> None:
    from explore_viz.learn.policy import read_policy_meta

    folder = tmp_path / "pol"
    shutil.copytree(ROOT / "policies" / "case4", folder)
    (folder / "policy.json").unlink()
    os.mkfifo(folder / "policy.json")
    with pytest.raises(UserError, match=r"pol/policy.json: not a regular file \(a FIFO\)"):
        _in_thread(lambda: read_policy_meta(folder))


def test_the_app_loads_a_fifo_outside_the_session_lock(fifo) -> None:
    from explore_viz.app.session import Session

    session = Session(policy="manual", seed=0)
    with pytest.raises(UserError, match="not a regular file"):
        _in_thread(lambda: session.editor.load_arena_file(fifo))
    with pytest.raises(UserError, match="character device"):
        session.editor.load_arena_file("/dev/zero")
    # the file is read before the lock is taken: a read that blocks cannot freeze other tabs
    from explore_viz.app import arena_files

    entered = threading.Event()
    release = threading.Event()
    real = arena_files.json_from_file

    def slow_read(path, kind):
        entered.set()
        release.wait(30)
        return real(path, kind)

    arena_files.json_from_file = slow_read
    try:
        t = threading.Thread(target=lambda: pytest.raises(UserError, session.editor.load_arena_file, fifo), daemon=True)
        t.start()
        assert entered.wait(30)
        assert session.lock.acquire(timeout=5)  # another tab's action gets the session meanwhile
        session.lock.release()
    finally:
        release.set()
        arena_files.json_from_file = real
        t.join(30)


def test_the_app_does_not_save_over_a_policy_json(tmp_path) -> None:
    from explore_viz.app.session import Session

    folder = tmp_path / "pol"
    shutil.copytree(ROOT / "policies" / "case4", folder)
    before = (folder / "policy.json").read_bytes()
    session = Session(policy="manual", seed=0)
    with pytest.raises(UserError, match=r"cannot save arena over .*policy.json: it is not an arena or world file"):
        session.editor.save_arena_file(folder / "policy.json")
    assert (folder / "policy.json").read_bytes() == before
    saved = session.editor.save_arena_file(tmp_path / "a.json")
    assert session.editor.save_arena_file(saved) == saved  # an arena file is replaced as before


# --- sizes ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["train", "--out", "{tmp}/run", "--episodes", "2", "--no-progress", "--grid-size", "100000"],
     "--grid-size must be at most 1024, got 100000"),
    (["evaluate", "--episodes", "1", "--grid-size", "20000"], "--grid-size must be at most 1024, got 20000"),
    (["evaluate", "--episodes", "1", "--agents", "0"], "--agents must be a positive integer, got 0"),
    (["evaluate", "--episodes", "1", "--grid-size", "0"], "--grid-size must be a positive integer, got 0"),
])
def test_huge_and_zero_sizes_name_the_value_and_the_limit(tmp_path, capsys, monkeypatch, argv, message) -> None:
    from explore_viz.learn import evaluate

    monkeypatch.setattr(evaluate, "evaluate_policy", _must_not_run)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert _one_line_error(capsys, main(argv)) == f"explore-viz: error: {message}"
    assert not (tmp_path / "run").exists()


def test_grid_size_1024_is_allowed_and_128_too() -> None:
    from explore_viz.env import EnvConfig

    assert EnvConfig(grid_size=1024).grid_size == 1024 and EnvConfig(grid_size=128).grid_size == 128
    with pytest.raises(ValueError, match="grid_size must be at most 1024, got 1025"):
        EnvConfig(grid_size=1025)


def test_huge_grid_in_policy_json_and_world_names_the_limit(tmp_path) -> None:
    from explore_viz.learn.policy import read_policy_meta
    from explore_viz.robots import load_world

    folder = tmp_path / "pol"
    shutil.copytree(ROOT / "policies" / "case4", folder)
    meta = json.loads((folder / "policy.json").read_text())
    meta["grid_size"] = 100000
    meta.pop("env_config", None)
    (folder / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(UserError, match=r"policy.json: 'grid_size' must be at most 1024, got 100000"):
        read_policy_meta(folder)
    world = tmp_path / "w.json"
    world.write_text(json.dumps({"name": "w", "size": 50000.0, "cell_size": 0.5, "boxes": [],
                                 "setups": {"1": [[1.0, 1.0]]}}))
    with pytest.raises(UserError, match=r"w.json: size 50000 / cell_size 0.5 is 100000 cells a side, more than "
                                        r"the 1024 allowed"):
        load_world(world)


def test_all_wall_arena_says_so(tmp_path) -> None:
    from explore_viz.env import load_arena

    path = tmp_path / "walls.json"
    path.write_text(json.dumps({"rows": ["#" * 5] * 5}))
    with pytest.raises(ValueError) as err:
        load_arena(path)
    assert str(err.value) == f"{path}: arena has no free cell: every cell is a wall"


# --- numbers --------------------------------------------------------------------------------------


@pytest.mark.parametrize("flag, value, message", [
    ("--gamma", "nan", "--gamma must be in [0, 1], got nan"),
    ("--gamma", "2", "--gamma must be in [0, 1], got 2.0"),
    ("--gae-lambda", "-0.1", "--gae-lambda must be in [0, 1], got -0.1"),
    ("--clip", "-0.2", "--clip must be in (0, 1) (PPO's ratio clip), got -0.2"),
    ("--clip", "nan", "--clip must be in (0, 1) (PPO's ratio clip), got nan"),
    ("--max-grad-norm", "0", "--max-grad-norm must be a positive number, got 0.0"),
])
def test_train_numbers_round_two(tmp_path, capsys, flag, value, message) -> None:
    out = tmp_path / "run"
    argv = ["train", "--out", str(out), "--episodes", "2", "--num-envs", "2", "--max-steps", "10", "--no-progress",
            *TINY, flag, value]
    assert _one_line_error(capsys, main(argv)) == f"explore-viz: error: {message}"
    assert not out.exists()


def test_simulate_noise_nan_is_refused_before_the_run(capsys, monkeypatch) -> None:
    from explore_viz.robots import simulate

    monkeypatch.setattr(simulate, "load_world", _must_not_run)
    line = _one_line_error(capsys, main(["simulate", "--noise", "nan"]))
    assert line == "explore-viz: error: --noise must be a number >= 0 (metres), got nan"


@pytest.mark.parametrize("argv, message", [
    (["--seed", "-5"], "--seed must be a non-negative integer, got -5"),
    (["--set", "actor_lr=-1"], "--actor-lr must be a positive number, got -1.0"),
    (["--set", "threads=0"], "--threads must be >= 1, got 0"),
    (["--set", "gamma=0.9,nan"], "--gamma must be in [0, 1], got nan"),
    (["--max-failures", "-1"], "--max-failures must be >= 0, got -1"),
])
def test_sweep_runs_every_train_check_before_ray(tmp_path, capsys, monkeypatch, argv, message) -> None:
    from explore_viz.learn import ray_cluster

    monkeypatch.setattr(ray_cluster, "connect", _must_not_run)
    out = tmp_path / "sw"
    assert _one_line_error(capsys, main(["sweep", "--out", str(out), *argv])) == f"explore-viz: error: {message}"
    assert not out.exists()


# --- words ----------------------------------------------------------------------------------------


def test_out_under_a_file_says_file_is_a_file(tmp_path, capsys, monkeypatch) -> None:
    from explore_viz.learn import ray_cluster
    from explore_viz.robots import simulate

    monkeypatch.setattr(simulate, "simulate", _must_not_run)
    monkeypatch.setattr(ray_cluster, "connect", _must_not_run)
    afile = tmp_path / "FILE"
    afile.write_text("x")
    line = _one_line_error(capsys, main(["simulate", "--setup", "1", "2", "--out", str(afile / "table")]))
    assert line == f"explore-viz: error: --out {afile / 'table'}: {afile} is a file, not a folder"
    line = _one_line_error(capsys, main(["sweep", "--out", str(afile / "res")]))
    assert line == f"explore-viz: error: --out {afile / 'res'}: {afile} is a file, not a folder"
    line = _one_line_error(capsys, main(["record", "--policy", "random", "--out", str(afile / "x.rrd")]))
    assert line == f"explore-viz: error: cannot write recording '{afile / 'x.rrd'}': '{afile}' is a file, not a folder"
    assert afile.read_text() == "x"


# --- a full disk ----------------------------------------------------------------------------------


@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 KiB tmpfs (root), else None (the tests then make the writes raise ENOSPC)."""
    where = tmp_path / "tiny"
    where.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0:
        yield None
        return
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(where)], capture_output=True)
    if done.returncode != 0:
        yield None
        return
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def _full_disk_writes(monkeypatch) -> None:
    import explore_viz.fileio as fileio

    real = os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self.f, name)

    monkeypatch.setattr(fileio.os, "fdopen", lambda fd, *a, **k: Full(real(fd, *a, **k)))


def test_train_on_a_full_disk_is_one_line_and_leaves_no_folder(tmp_path, capsys, monkeypatch, tiny_disk) -> None:
    where = tiny_disk or tmp_path
    if tiny_disk is None:
        _full_disk_writes(monkeypatch)
    out = where / "run"
    argv = ["train", "--out", str(out), "--episodes", "2", "--num-envs", "2", "--max-steps", "10", "--no-progress",
            "--eval-episodes", "0", *TINY]
    line = _one_line_error(capsys, main(argv))
    assert line == f"explore-viz: error: --out {out}: cannot write (No space left on device); nothing was kept"
    assert not out.exists()  # no empty run/ nor run/checkpoint/
    assert not [p for p in where.iterdir() if p.name.startswith(".")]  # no temp file either


def test_evaluate_on_a_full_disk_writes_nothing(tmp_path, capsys, monkeypatch, tiny_disk) -> None:
    where = tiny_disk or tmp_path
    if tiny_disk is None:
        _full_disk_writes(monkeypatch)
    out = where / "res"
    line = _one_line_error(capsys, main(["evaluate", "--episodes", "2", "--max-steps", "20", *TINY, "--out", str(out)]))
    assert line == f"explore-viz: error: --out {out}: cannot write (No space left on device); nothing was written"
    assert not out.exists()


def test_record_on_a_full_disk_keeps_a_partial_file_and_says_so(tmp_path, capsys, tiny_disk) -> None:
    if tiny_disk is None:
        pytest.skip("needs a real full disk (a tmpfs): rerun's file sink writes from Rust")
    out = tiny_disk / "x.rrd"
    line = _one_line_error(capsys, main(["record", "--policy", "random", "--out", str(out), "--steps", "200",
                                         "--no-progress"]))
    partial = tiny_disk / "x.rrd.partial"
    assert line == (f"explore-viz: error: recording {out} could not be finished (the disk is full); "
                    f"what was written is in {partial}")
    assert not out.exists() and partial.is_file()


@pytest.mark.parametrize("which", ["yaml", "image"])
def test_a_fifo_map_yaml_or_image_is_one_line(tmp_path, capsys, which) -> None:
    """A ROS map whose YAML, or whose image, is a FIFO: refused without reading, no hang."""
    yaml_path, image = tmp_path / "lab.yaml", tmp_path / "lab.pgm"
    if which == "yaml":
        os.mkfifo(yaml_path)
    else:
        yaml_path.write_text("image: lab.pgm\nresolution: 0.05\n")
        os.mkfifo(image)
    line = _one_line_error(capsys, _in_thread(lambda: main(["evaluate", "--arenas", str(yaml_path), "--episodes", "1"])))
    assert line.endswith("not a regular file (a FIFO)") and str(yaml_path if which == "yaml" else image) in line


# --- the app's widgets (docs/faults.md "The app's widgets"): what a tab may send ---------------------


@pytest.fixture
def app():
    from explore_viz.app.server import App
    from explore_viz.app.session import Session

    a = App(Session(policy="manual", seed=0), port=0)
    try:
        yield a
    finally:
        a.stop()


def _notifications(app, monkeypatch) -> list[tuple[str, str]]:
    said: list[tuple[str, str]] = []
    monkeypatch.setattr(app, "notify", lambda client, title, body, color="red": said.append((title, body)))
    return said


@pytest.mark.parametrize("kw, message", [
    ({"bandwidth": 1e12}, "comm bandwidth (cells, 0 = all) must be a whole number 0..2500, got 1000000000000.0"),
    ({"bandwidth": 2.5}, "comm bandwidth (cells, 0 = all) must be a whole number 0..2500, got 2.5"),
    ({"latency": 2.5}, "comm latency (steps) must be a whole number 0.."),
    ({"latency": float("nan")}, "comm latency (steps) must be a whole number 0.."),
    ({"loss": float("nan")}, "comm loss must be a number 0..1, got nan"),
])
def test_a_bad_comm_field_from_a_tab_is_one_notification_and_changes_nothing(app, monkeypatch, kw, message) -> None:
    said = _notifications(app, monkeypatch)
    from explore_viz.app.panels import comm_from_tab

    before = app.session.config
    values = {"loss": 0.0, "latency": 0, "bandwidth": 0, **kw}
    app.act(None, comm_from_tab, app.session, values["loss"], values["latency"], values["bandwidth"])
    assert len(said) == 1 and message in said[0][1], said
    assert app.session.config == before


@pytest.mark.parametrize("field, value, message", [
    ("brush", 1e6, "brush size must be a whole number 1..7, got 1000000.0"),
    ("overlay", "zzz", "overlay must be one of"),
    ("arena_drag", "zzz", "drag on arena must be one of"),
])
def test_a_bad_view_option_from_a_tab_is_one_notification_and_changes_nothing(app, monkeypatch, field, value,
                                                                             message) -> None:
    import dataclasses

    said = _notifications(app, monkeypatch)
    before = app.view_state.options
    app.act(None, app.view_state.set_options, dataclasses.replace(before, **{field: value}),
            app.session.snapshot().n)
    assert len(said) == 1 and message in said[0][1], said
    assert app.view_state.options == before


@pytest.mark.parametrize("w, h, message", [(-3.0, 1.0, "box width must be"), (float("nan"), 1.0, "box width must be"),
                                           (1.0, 1e12, "box depth must be")])
def test_a_bad_box_size_from_a_tab_is_one_notification_and_changes_nothing(app, monkeypatch, w, h, message) -> None:
    app.session.set_world("turtlebot")
    app.act(None, app.session.editor.add_box)
    said = _notifications(app, monkeypatch)
    boxes = lambda: [(b.x, b.y, b.w, b.h, b.yaw) for b in app.session.world_data.boxes]  # noqa: E731
    before = boxes()
    app.act(None, app.session.editor.resize_box, 0, w, h)
    assert len(said) == 1 and message in said[0][1], said
    assert boxes() == before and before
