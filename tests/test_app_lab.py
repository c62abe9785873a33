"""The app as a lab bench, server side: compare runs in lockstep, fork from any step, watch a
training folder. Browser tests of the same are in test_browser_lab.py."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from explore_viz.app.session import Session
from explore_viz.errors import UserError

ROOT = Path(__file__).resolve().parent.parent


def _state(snap) -> tuple:
    return (snap.step, snap.positions.tolist(), snap.maps.tobytes(), snap.links.tolist(), snap.d_shared,
            snap.returns.tolist(), snap.history["team"].tolist())


def test_compare_runs_two_policies_in_lockstep_on_the_same_layout() -> None:
    s = Session(policy="random", seed=3, grid_size=20)
    s.runs.compare(["random", "frontier"])
    snap = s.snapshot()
    assert [r.run_name for r in snap.runs] == ["random", "frontier"]
    assert [r.policy for r in snap.runs] == ["random", "frontier"]
    for _ in range(6):
        assert s.step()
    snap = s.snapshot()
    a, b = snap.runs
    assert a.step == b.step == 6
    assert np.array_equal(a.arena, b.arena) and a.starts == b.starts
    assert len(a.history["team"]) == len(b.history["team"]) == 7
    # same arena and starts, different policies: the two runs went different ways
    assert a.positions.tolist() != b.positions.tolist()
    s.reset()  # applies to every run
    assert [r.step for r in s.snapshot().runs] == [0, 0]
    s.runs.single_run()
    assert s.snapshot().others == []


def test_compare_replays_the_same_run_as_a_plain_session() -> None:
    """Run 1 of a compare steps exactly as a session of that policy alone would."""
    alone = Session(policy="frontier", seed=5, grid_size=20)
    s = Session(policy="random", seed=5, grid_size=20)
    s.runs.compare(["random", "frontier"])
    for _ in range(8):
        alone.step()
        s.step()
    assert _state(s.snapshot().others[0])[1:] == _state(alone.snapshot())[1:]


def test_fork_copies_the_exact_state_and_steps_identically() -> None:
    s = Session(policy="random", seed=1, grid_size=20)
    for _ in range(7):
        s.step()
    k = s.runs.fork()
    assert k == 1 and s.runs.selected == 1
    orig, fork = s.snapshot().runs
    assert fork.run_name == "random fork@7"
    assert _state(fork) == _state(orig)  # the fork's first state is the original's at step 7
    for _ in range(5):
        s.step()
    orig, fork = s.snapshot().runs
    assert fork.step == 12 and _state(fork) == _state(orig)  # same policy object copied: same steps


def test_fork_with_another_policy_starts_from_the_same_state() -> None:
    from explore_viz.env.grid import STAY

    s = Session(policy="random", seed=2, grid_size=20)
    for _ in range(4):
        s.step()
    s.runs.fork(policy="manual")
    orig, fork = s.snapshot().runs
    assert _state(fork) == _state(orig) and fork.policy == "manual"
    at_fork = fork.positions.tolist()
    for a in s.agents:
        s.steering.set_manual_action(a, STAY)
    s.step()
    orig, fork = s.snapshot().runs
    assert fork.step == orig.step == 5
    assert fork.last_actions == ["stay"] * 4 and fork.positions.tolist() == at_fork


def test_force_comm_acts_on_the_selected_run_only() -> None:
    s = Session(policy="manual", seed=0, grid_size=20)
    s.runs.fork()
    s.runs.select(1)
    s.steering.force_comm("agent_0")
    s.step()
    orig, fork = s.snapshot().runs
    assert fork.last_actions[0] == "comm" and orig.last_actions[0] != "comm"
    assert fork.comm_actions == 1 and orig.comm_actions == 0


def test_bad_policy_in_compare_changes_nothing(tmp_path: Path) -> None:
    other = tmp_path / "grid30"
    other.mkdir()
    meta = json.loads((ROOT / "policies" / "case4" / "policy.json").read_text())
    meta["grid_size"] = meta["env_config"]["grid_size"] = 30  # a consistent policy for another grid
    (other / "policy.json").write_text(json.dumps(meta))
    s = Session(policy="random", seed=0, grid_size=50)
    s.step()
    before = _state(s.snapshot())
    with pytest.raises(UserError, match="30x30 grid"):
        s.runs.compare(["random", str(other)])
    with pytest.raises(UserError, match="2 to 4"):
        s.runs.compare(["random"])
    assert len(s.runs) == 1 and _state(s.snapshot()) == before


def test_fork_limits() -> None:
    s = Session(policy="random", seed=0, grid_size=20)
    for _ in range(3):
        s.runs.fork()
    with pytest.raises(UserError, match="at most 4"):
        s.runs.fork()
    assert len(s.runs) == 4


# ----- obstacle blocks and painted paths (session side of the drags) -----
def _ring_with_block(tmp_path: Path) -> Session:
    """20x20: outer ring, a 2x3 block at rows 8-9, columns 8-10; starts (1,1), (1,3), (15,15), (15,17)."""
    g = np.zeros((20, 20), np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    g[8:10, 8:11] = 1
    rows = ["".join("#" if v else "." for v in row) for row in g[::-1]]
    path = tmp_path / "block.json"
    path.write_text(json.dumps({"name": "block", "cell_size": 0.5, "rows": rows,
                                "starts": [[1, 1], [1, 3], [15, 15], [15, 17]]}))
    s = Session(policy="manual", seed=0, grid_size=20)
    s.editor.load_arena_file(path)
    return s


def test_a_block_moves_as_one(tmp_path: Path) -> None:
    s = _ring_with_block(tmp_path)
    s.editor.move_block(9, 10, 3, -2)  # grabbed at its corner cell, 3 up, 2 left
    expect = np.zeros((20, 20), np.uint8)
    expect[0, :] = expect[-1, :] = expect[:, 0] = expect[:, -1] = 1
    expect[11:13, 6:9] = 1
    assert np.array_equal(s.env.arena, expect) and s.snapshot().step == 0


def test_a_block_onto_a_start_or_splitting_space_is_refused(tmp_path: Path) -> None:
    from explore_viz.app.layout import EditRefused

    s = _ring_with_block(tmp_path)
    before, edits = s.env.arena.copy(), s.edits
    with pytest.raises(EditRefused, match="agent_2's start \\(15, 15\\) would be on an obstacle"):
        s.editor.move_block(8, 8, 6, 6)
    with pytest.raises(EditRefused, match="leave the 20x20 arena"):
        s.editor.move_block(8, 8, 0, 12)
    with pytest.raises(EditRefused, match="not an obstacle"):
        s.editor.move_block(5, 5, 1, 1)
    assert np.array_equal(s.env.arena, before) and s.edits == edits


def test_paint_and_erase_along_a_path(tmp_path: Path) -> None:
    from explore_viz.app.geometry import cells_between
    from explore_viz.app.layout import EditRefused

    s = _ring_with_block(tmp_path)
    path = cells_between((4, 4), (4, 7))
    assert path == [(4, 4), (4, 5), (4, 6), (4, 7)]
    s.editor.paint_cells(path, 1)
    assert s.env.arena[4, 4:8].tolist() == [1, 1, 1, 1]
    s.editor.paint_cells(cells_between((8, 8), (9, 10)), 0)  # (8,8) (8,9)/(9,9) (9,10) erased
    assert s.env.arena[8, 8] == 0 and s.env.arena[9, 10] == 0
    before = s.env.arena.copy()
    wall = cells_between((1, 5), (18, 5))  # a full wall splits the free space
    with pytest.raises(EditRefused, match="split"):
        s.editor.paint_cells(wall, 1)
    assert np.array_equal(s.env.arena, before)


# ----- the app: compare readouts, plots and scene copies; watch -----
@pytest.fixture
def app():
    from explore_viz.app.server import App

    a = App(Session(policy="random", seed=0, grid_size=20), port=0)
    told: list[tuple[str, str]] = []
    a.notify = lambda client, title, body, color="red": told.append((title, body))  # type: ignore[method-assign]
    a.told = told
    try:
        yield a
    finally:
        a.stop()


def test_compare_in_the_app_shows_a_line_a_curve_and_an_arena_per_run(app) -> None:
    app.act(None, app.session.runs.compare, ["random", "frontier"])
    app.act(None, app.session.step_once)
    app.act(None, app.session.step_once)
    assert len(app.view.layers) == 2 and app.view.layers[1].prefix == "/runs/run_1"
    html = app.panels.runs_readout.content
    assert html.count("data-run=") == 2 and "<b>frontier</b> · step 2" in html
    assert [s["label"] for s in app.panels.cov_plot.series] == ["step", "random team", "frontier team"]
    steps, cov0, cov1 = app.panels.cov_plot.data
    assert steps.tolist() == [0, 1, 2] and len(cov0) == len(cov1) == 3
    assert app.panels.lab.maps_of.options == ("random", "frontier")
    app.act(None, app.session.runs.single_run)
    assert len(app.view.layers) == 1 and app.panels.runs_readout.content == ""
    assert [s["label"] for s in app.panels.cov_plot.series][:2] == ["step", "team"]


def test_fork_in_the_app_selects_the_fork_for_the_agent_folders(app) -> None:
    for _ in range(3):
        app.act(None, app.session.step_once)
    app.act(None, app.session.runs.fork, None, None)
    assert app.session.runs.selected == 1 and app.panels.lab.maps_of.value == "random fork@3"
    app.act(None, app.session.runs.select, 0)
    assert app.session.runs.selected == 0


def _policy_copy(tmp_path: Path, updates: int) -> Path:
    """A train --out folder for the 20x20 app: untrained compact actors, checkpoint `updates`."""
    import torch

    from explore_viz.env import EnvConfig
    from explore_viz.learn.networks import build_actor
    from explore_viz.learn.policy import save_policy_folder

    torch.manual_seed(0)
    folder = tmp_path / "run"
    save_policy_folder(folder, [build_actor("compact", 20) for _ in range(4)], "compact",
                       EnvConfig(grid_size=20, study_case=4), training={"updates": updates})
    (folder / "train.csv").write_text("update,ep_coverage\n1,0.5\n2,0.6\n")
    return folder


def test_watch_reloads_the_policy_at_a_new_checkpoint(app, tmp_path: Path) -> None:
    folder = _policy_copy(tmp_path, updates=40)
    app.act(None, app.panels.lab.start_watch, str(folder))
    assert app.session.policy_spec == str(folder) and app.told[-1][0] == "Watching"
    assert app.panels.lab.train_plot.data[1].tolist() == [0.5, 0.6]
    app.act(None, app.session.step_once)
    app.watching.current.next_poll = 0.0
    app.poll_watch()  # nothing new
    assert app.session.snapshot().step == 1
    meta = json.loads((folder / "policy.json").read_text())
    meta["training"]["updates"] = 41
    (folder / "policy.json").write_text(json.dumps(meta))
    with open(folder / "train.csv", "a") as f:
        f.write("3,0.7\n")
    app.watching.current.next_poll = 0.0
    app.poll_watch()
    assert app.told[-1] == ("Policy updated", "run: update 41 loaded; the episode restarted on the same arena")
    assert app.session.snapshot().step == 0 and app.watching.current.loaded == ("updates", 41)
    assert app.panels.lab.train_plot.data[1].tolist() == [0.5, 0.6, 0.7]


def test_watch_tolerates_a_folder_mid_write(app, tmp_path: Path) -> None:
    folder = _policy_copy(tmp_path, updates=40)
    app.act(None, app.panels.lab.start_watch, str(folder))
    app.act(None, app.session.step_once)
    meta = json.loads((folder / "policy.json").read_text())
    meta["training"]["updates"] = 41
    (folder / "policy.json").write_text(json.dumps(meta))
    (folder / "agent_2.safetensors").write_bytes(b"half")  # caught mid-write
    app.watching.current.next_poll = 0.0
    app.poll_watch()
    assert app.session.snapshot().step == 1 and app.watching.current.loaded == ("updates", 40)


@pytest.mark.parametrize("which", ["missing", "empty"])
def test_watch_a_bad_folder_is_one_notification(app, tmp_path: Path, which: str) -> None:
    folder = tmp_path / "nothing"
    if which == "empty":
        folder.mkdir()
    app.act(None, app.session.step_once)
    app.told.clear()
    app.act(None, app.panels.lab.start_watch, str(folder))
    assert len(app.told) == 1 and str(folder) in app.told[0][1]
    assert app.watching.current is None and app.session.policy_spec == "random" and app.session.snapshot().step == 1


def test_compare_with_a_policy_for_another_grid_is_one_notification(app) -> None:
    app.act(None, app.session.step_once)
    app.told.clear()
    app.act(None, app.session.runs.compare, ["random", str(ROOT / "policies" / "case4")])  # trained on 50x50, the app runs 20x20
    assert len(app.told) == 1 and "50x50 grid" in app.told[0][1]
    assert len(app.session.runs) == 1 and app.session.snapshot().step == 1


def test_a_run_that_finishes_waits_while_the_others_go_on() -> None:
    from explore_viz.app.panels_lab import runs_html

    s = Session(policy="frontier", seed=4, grid_size=12)
    s.runs.compare(["frontier", "random"])
    while not s.done:
        s.step()
    first, second = s.snapshot().runs
    assert first.done_step is not None and second.done_step is not None
    early, late = sorted((first, second), key=lambda r: r.done_step)
    assert early.done_step < late.done_step  # seed 4: frontier finishes well before random
    assert early.step == early.done_step and len(early.history["step"]) == early.done_step + 1  # it waited
    assert late.step == late.done_step
    assert f"done at step {early.done_step}" in runs_html(s.snapshot())


def test_serve_refuses_a_bad_watch_folder_or_compare_before_starting(tmp_path: Path) -> None:
    from explore_viz.app.server import ServeArgs, run_serve

    with pytest.raises(UserError, match="nowhere: no such folder"):
        run_serve(ServeArgs(port=0, watch=str(tmp_path / "nowhere")))
    with pytest.raises(UserError, match="no policy.json"):
        run_serve(ServeArgs(port=0, watch=str(tmp_path)))
    with pytest.raises(UserError, match="2 to 4 policies"):
        run_serve(ServeArgs(port=0, policy="random", compare="random"))


@pytest.mark.parametrize("to_file", [True, False])
def test_compare_session_records_every_run_under_runs_name(tmp_path: Path, to_file: bool) -> None:
    """A compare session of 2 runs recorded for 5 steps (and a fork made after 3, recorded from its first step on): one
    recording with a /runs/<name> tree per run, each holding its run's team coverage per step."""
    from explore_viz.record.readback import read_recording

    s = Session(policy="random", seed=3, grid_size=20)
    s.runs.compare(["random", "frontier"])
    out = tmp_path / "cmp.rrd"
    s.recording.start(str(out) if to_file else None)
    for _ in range(3):
        assert s.step()
    s.runs.fork(0)
    for _ in range(2):
        assert s.step()
    snap = s.snapshot()
    s.recording.stop()
    if to_file:
        assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp.rrd"]  # the runs' files merged
    else:
        out.write_bytes(s.recording.rrd_bytes())
    data = read_recording(out)
    assert not any(p.startswith(("/arena", "/agents", "/metrics", "/events")) for p in data)
    names = {"random": "random", "frontier": "frontier"}
    for run in snap.runs[:2]:
        team = data[f"/runs/{names[run.run_name]}/metrics/team_coverage"].rows_with("Scalars:scalars")
        assert [s for s, _ in team] == list(range(6))
        np.testing.assert_allclose([float(np.ravel(v)[0]) for _, v in team], run.history["team"])
    fork = [p for p in data if p.startswith("/runs/") and p.endswith("/metrics/team_coverage")]
    assert len(fork) == 3  # the fork joins the recording at its first step
    (fork_path,) = set(fork) - {"/runs/random/metrics/team_coverage", "/runs/frontier/metrics/team_coverage"}
    steps = [s for s, _ in data[fork_path].rows_with("Scalars:scalars")]
    assert steps == [4, 5]
