"""The app's server side without a browser: what the scene/GUI handles hold, recording, CLI args.

Layout as in test_app_session: 50x50, only the outer ring occupied, starts (1,1), (1,3),
(40,40), (40,44).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from explore_viz.app.images import MAP_LABELS, decode_png, map_image
from explore_viz.app.layout import EditRefused
from explore_viz.app.geometry import grid_heading
from explore_viz.app.scene import OVERLAY_SCALE
from explore_viz.app.session import Session
from explore_viz.app.viser_png import png_of
from explore_viz.errors import UserError
from explore_viz.palette import MAP_COLORS, TX_COLORS, agent_color

STARTS = [(1, 1), (1, 3), (40, 40), (40, 44)]


def ring_arena() -> np.ndarray:
    g = np.zeros((50, 50), np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    return g


def write_arena(path: Path, grid: np.ndarray, starts: list[tuple[int, int]]) -> Path:
    rows = ["".join("#" if v else "." for v in row) for row in grid[::-1]]
    path.write_text(json.dumps({"name": path.stem, "cell_size": 0.5, "rows": rows, "starts": [list(p) for p in starts]}))
    return path


@pytest.fixture
def app(tmp_path: Path) -> Iterator:
    from explore_viz.app.server import App

    s = Session(policy="manual", seed=0)
    s.editor.load_arena_file(write_arena(tmp_path / "ring.json", ring_arena(), STARTS))
    a = App(s, port=0)
    try:
        yield a
    finally:
        a.stop()


def _png(handle) -> np.ndarray:
    return decode_png(png_of(handle))


def _said(app, monkeypatch) -> list[tuple[str, str]]:
    """The notifications the app sends from now on, as (title, body)."""
    said: list[tuple[str, str]] = []
    monkeypatch.setattr(app, "notify", lambda client, title, body, color="red": said.append((title, body)))
    return said


def test_binds_loopback_by_default(app) -> None:
    assert app.server.get_host() == "127.0.0.1"
    assert app.url.startswith("http://127.0.0.1:")


def test_ground_overlay_is_crisp_and_unflipped(app) -> None:
    img = _png(app.view.overlay)
    assert img.shape == (50 * OVERLAY_SCALE, 50 * OVERLAY_SCALE, 3)
    cells = img.reshape(50, OVERLAY_SCALE, 50, OVERLAY_SCALE, 3)
    assert (cells == cells[:, :1, :, :1]).all()  # every cell is one flat colour block
    # Image row r lies at +y = r in the scene node, so row index == y (no flip).
    assert tuple(cells[1, 0, 1, 0]) == tuple(MAP_COLORS[0])  # (1,1): agent_0 sees it, free
    assert tuple(cells[0, 0, 1, 0]) == tuple(MAP_COLORS[1])  # (0,1): seen wall
    assert tuple(cells[25, 0, 25, 0]) == tuple(MAP_COLORS[2])  # (25,25): nobody has seen it
    assert tuple(cells[49, 0, 1, 0]) == tuple(MAP_COLORS[2])  # top wall, unseen


def test_panel_maps_are_flipped_with_own_cell_marked(app) -> None:
    spec = decode_png(app.panels.map_pngs[0][0])
    assert spec.shape == (50, 50, 3)  # 1 px per cell: the browser scales it up, unsmoothed
    # Shown with +y up: cell (y, x) is at image row 49 - y. agent_0 stands on (1, 1).
    assert tuple(spec[49 - 1, 1]) == agent_color(0)
    assert tuple(spec[49 - 0, 1]) == tuple(MAP_COLORS[1])  # wall below it
    assert tuple(spec[0, 0]) == tuple(MAP_COLORS[2])  # top-left: unknown
    tx = decode_png(app.panels.map_pngs[0][2])
    assert tuple(tx[49 - 1, 1]) == tuple(TX_COLORS[3])  # own cell
    assert tuple(tx[49 - 1, 3]) == tuple(TX_COLORS[2])  # agent_1: linked
    assert tuple(tx[49 - 11, 11]) == tuple(TX_COLORS[1])  # inside the comm square
    assert tuple(tx[49 - 12, 1]) == tuple(TX_COLORS[0])  # 11 cells up: outside


def test_panel_map_strip_carries_the_three_pngs(app) -> None:
    """Each agent folder shows one HTML block: its three maps as labelled data-URI images, in
    the order agent-specific, collaborative, transmission, exactly the PNGs in map_pngs."""
    import base64
    import re

    content = app.panels.map_strips[1].content
    found = re.findall(r'<img data-map="([^"]+)" alt="[^"]*" src="data:image/png;base64,([^"]+)"', content)
    assert [k for k, _ in found] == [f"agent_1/{label}" for label in MAP_LABELS]
    assert [base64.b64decode(b) for _, b in found] == app.panels.map_pngs[1]
    assert "image-rendering:pixelated" in content
    # agent_1 stands on (1, 3) of 50 x 50: a 5-cell ring (10 %) centred on cell column 3.5 (7 %) and,
    # +y up, image row 48.5 (97 %)
    ring = re.search(r'data-own="agent_1" style="position:absolute;left:([\d.]+)%;top:([\d.]+)%;'
                     r'width:([\d.]+)%;height:([\d.]+)%;', content)
    assert ring is not None and content.count('data-own="agent_1"') == 3
    assert [float(v) for v in ring.groups()] == pytest.approx([2.0, 92.0, 10.0, 10.0])
    before = list(app.panels.map_pngs[1])
    app.session.steering.set_manual_action("agent_1", 0)  # up: (1, 3) -> (2, 3)
    app.session.step()
    app.refresh()
    assert app.panels.map_pngs[1][2] != before[2]  # the transmission map follows every move
    assert app.panels.map_pngs[1][0] != before[0]  # a new row seen
    assert app.panels.map_strips[1].content != content


def test_map_image_palette() -> None:
    m = np.full((50, 50), 2, np.uint8)
    m[0, 0] = 1
    img = decode_png(map_image(m, (49, 49), (1, 2, 3), scale=2))
    assert tuple(img[99, 0]) == tuple(MAP_COLORS[1])  # (0,0) bottom-left
    assert tuple(img[0, 99]) == (1, 2, 3)  # (49,49) top-right, own cell


def test_blocks_batched_one_instance_per_occupied_cell(app) -> None:
    assert app.view.blocks.batched_positions.shape == (4 * 50 - 4, 3)
    app.session.editor.toggle_cell(20, 20)
    app.refresh()
    pos = app.view.blocks.batched_positions
    assert pos.shape == (4 * 50 - 4 + 1, 3)
    assert any(np.allclose(p[:2], (10.25, 10.25)) for p in pos)  # centre of cell (20, 20)


def test_links_and_merge_edges(app) -> None:
    s = app.session
    s.steering.force_comm("agent_0")
    s.steering.force_comm("agent_1")
    s.step()
    app.refresh()
    pairs = app.view.pairs
    links = app.view.edges.points
    merges = app.view.merges.points
    length = lambda seg: float(np.linalg.norm(seg[1] - seg[0]))  # noqa: E731
    for k, (i, j) in enumerate(pairs):
        linked = (i, j) in ((0, 1), (2, 3))
        assert (length(links[k]) > 0) == linked, (i, j)
        assert (length(merges[k]) > 0) == ((i, j) == (0, 1)), (i, j)
    k01 = pairs.index((0, 1))
    assert np.allclose(merges[k01][:, :2], [[0.75, 0.75], [1.75, 0.75]])  # cell centres (x, y) m
    assert "<b>D_shared</b> 12" in app.panels.readout.content


def test_trajectory_and_heading(app) -> None:
    s = app.session
    s.steering.set_manual_action("agent_0", 0)  # up
    for _ in range(3):
        s.step()
    app.refresh()
    pts = app.view.trajs[0].points
    assert pts.shape == (1, 2, 3)  # three moves up: one straight segment
    assert np.allclose(pts[0, :, :2], [[0.75, 0.75], [0.75, 2.25]])  # (y, x) = (1, 1) -> (4, 1)
    assert grid_heading(np.array([[1, 1], [2, 1], [2, 1]])) == pytest.approx(np.pi / 2)


def test_refused_edit_notifies_and_keeps_state(app, monkeypatch) -> None:
    s = app.session
    said = _said(app, monkeypatch)
    before = s.env.arena.copy()
    assert app.act(None, s.editor.toggle_cell, 1, 1, 1) is None  # start cell: refused, no raise
    assert np.array_equal(s.env.arena, before)
    app.act(None, app.session.editor.set_start_text, "agent_0", "a, b")
    assert said[-1][0] == "Edit refused" and "two integers" in said[-1][1] and s.starts[0] == (1, 1)
    with pytest.raises(EditRefused):
        s.editor.set_start("agent_0", 0, 0)


def test_recording_in_memory_exports_rrd(app) -> None:
    app.act(None, app.session.recording.switch, True)
    for _ in range(3):
        app.act(None, app.session.step_once)
    data = app.session.recording.rrd_bytes()
    assert data[:4] == b"RRF2" and len(data) > 1000
    app.act(None, app.session.recording.switch, False)
    assert app.session.recording.rrd_bytes()[:4] == b"RRF2"  # still exportable after stopping


def test_record_to_file(tmp_path: Path) -> None:
    s = Session(policy="random", seed=0)
    out = tmp_path / "run.rrd"
    s.recording.start(str(out))
    for _ in range(4):
        s.step()
    s.close()
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"RRF2"


def test_serve_args_refused() -> None:
    from explore_viz.app.server import ServeArgs, run_serve

    args = ServeArgs()
    assert (args.host, args.port, args.record) == ("127.0.0.1", 8080, None)
    with pytest.raises(UserError, match="port"):
        run_serve(ServeArgs(port=70000))
    with pytest.raises(UserError, match="does not exist"):
        run_serve(ServeArgs(port=0, record="/no/such/dir/out.rrd"))
    with pytest.raises(UserError, match=".rrd"):
        run_serve(ServeArgs(port=0, record="out.txt"))
    with pytest.raises(UserError, match="--case"):
        run_serve(ServeArgs(port=0, study_case=7))
    assert args.scene_hz == 10.0
    for bad in (0.0, 61.0):
        with pytest.raises(UserError, match="--scene-hz"):
            run_serve(ServeArgs(port=0, scene_hz=bad))
    for kw, message in ((dict(agents=40), r"^--agents must be a whole number 1\.\.16, got 40$"),
                        (dict(grid_size=8), r"^--grid-size must be a whole number 16\.\.128, got 8$"),
                        (dict(comm_range=-1.0), r"^--comm-range must be a whole number of 0\.5 m cells"),
                        (dict(detection_range=99.0), r"^--detection-range must be .*0\.5\.\.25 m, got 99\.0$")):
        with pytest.raises(UserError, match=message):  # the flag the user typed, not the Settings' label
            run_serve(ServeArgs(port=0, **kw))


def test_scene_redraws_at_most_scene_hz_while_playing_maps_every_step() -> None:
    """`serve --scene-hz 2`: while playing at 40 steps/s the 3-D scene is sent ~2 times a second,
    readouts and maps with every drawn step; the slider shows the rate."""
    from explore_viz.app.server import App

    a = App(Session(policy="random", seed=0), port=0, scene_hz=2.0)
    try:
        assert a.panels.scene_hz.value == 2
        a.session.set_speed(40.0)
        steps0, scenes0, t0 = a.steps_drawn, a.scenes_drawn, time.perf_counter()
        a.act(None, a.session.set_playing, True)
        deadline = time.monotonic() + 60  # wait for progress, not for a time: a slow machine draws fewer steps
        while a.steps_drawn - steps0 < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        steps, scenes, elapsed = a.steps_drawn - steps0, a.scenes_drawn - scenes0, time.perf_counter() - t0
        a.session.set_playing(False)
    finally:
        a.stop()
    assert steps >= 20
    assert 1 <= scenes <= 2.0 * elapsed + 2  # the rate limit: at most 2 a second (+ the first and a late one)


def test_run_serve_prints_url_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    code = "from explore_viz.app import ServeArgs, run_serve; raise SystemExit(run_serve(ServeArgs(port=0)))"
    # Ctrl-C as from a terminal: a parent that runs the suite in the background (no job control)
    # hands its children SIGINT ignored, and Python then installs no KeyboardInterrupt handler.
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        url = None
        deadline = time.time() + 60
        while time.time() < deadline and url is None:
            line = proc.stdout.readline()
            if "open http://" in line:
                url = line.split("open ", 1)[1].split()[0]
        assert url is not None and url.startswith("http://127.0.0.1:")
        import urllib.request

        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=120) == 0  # a hang guard, not a speed bound
    finally:
        if proc.poll() is None:
            proc.kill()


def test_turtlebot_world_boxes(tmp_path: Path) -> None:
    s = Session(policy="manual", seed=0)
    s.set_world("turtlebot")
    snap = s.snapshot()
    assert snap.world == "turtlebot" and len(snap.boxes) == len(s.world_data.boxes) > 0
    assert snap.robot_poses is not None
    x, y, w, h, yaw = snap.boxes[0]
    with pytest.raises(EditRefused, match="outside"):
        s.editor.set_box(0, 0.2, 0.2)  # would stick out of the 25 m arena
    assert s.snapshot().boxes[0] == (x, y, w, h, yaw)
    sy, sx = s.starts[0]
    with pytest.raises(EditRefused, match="obstacle"):
        s.editor.add_box((sx + 0.5) * 0.5, (sy + 0.5) * 0.5)  # a box on agent_0's start cell
    n = len(s.world_data.boxes)
    assert s.env.arena[45, 20] == 0 and s.env.arena[8, 20] == 0
    i = s.editor.add_box(10.0, 22.5)  # 1 m box: covers cell (y 45, x 20)
    assert len(s.world_data.boxes) == n + 1 and s.env.arena[45, 20] == 1
    s.editor.set_box(i, 10.0, 4.0, yaw=0.3)
    assert s.env.arena[8, 20] == 1 and s.env.arena[45, 20] == 0
    s.editor.delete_box(i)
    assert len(s.world_data.boxes) == n
    out = s.editor.save_arena_file(tmp_path / "world.json")
    assert '"boxes"' in out.read_text()
    with pytest.raises(UserError):
        s.editor.toggle_cell(10, 10)
    s.step()
    assert s.snapshot().pose_trails[0].shape == (2, 3)


def test_world_dropdown_lists_shipped_worlds(app) -> None:
    """The World dropdown offers the grid and every shipped TurtleBot3 world, and shows the
    one chosen."""
    assert list(app.panels.world.options) == ["grid", "turtlebot", "turtlebot:paper-noisy", "turtlebot:paper-slam", "turtlebot:rooms",
                                              "turtlebot:warehouse"]
    app.session.set_world("turtlebot:rooms")
    app.panels.sync_inputs(app.session.snapshot())
    assert app.panels.world.value == "turtlebot:rooms"


def test_drag_start_snaps_to_cell(app) -> None:
    app.act(None, app.session.editor.set_start_at, "agent_2", 5.3, 7.9)  # metres -> cell (y 15, x 10)
    assert app.session.starts[2] == (15, 10)
    assert tuple(app.session.env.positions["agent_2"]) == (15, 10)
    assert np.allclose(app.view.start_gizmos[2].position[:2], (5.25, 7.75))  # snapped centre
    app.act(None, app.session.editor.set_start_at, "agent_2", 0.1, 0.1)  # onto the wall: refused, gizmo put back
    assert app.session.starts[2] == (15, 10)
    assert np.allclose(app.view.start_gizmos[2].position[:2], (5.25, 7.75))


def test_path_segments_merge_runs_and_repeats() -> None:
    from explore_viz.app.geometry import path_segments

    # right, right, stay, back left (a repeat), diagonal down-right... in (y, x)
    path = np.array([[1, 1], [1, 2], [1, 3], [1, 3], [1, 2], [2, 3], [3, 4], [3, 3]])
    got = {tuple(map(tuple, s)) for s in path_segments(path).tolist()}
    assert got == {((1, 1), (1, 3)),  # (1,1)-(1,2)-(1,3) and the walk back: one piece
                   ((1, 2), (3, 4)),  # two diagonal moves merged
                   ((3, 3), (3, 4))}  # the last move left, stored in canonical direction
    assert path_segments(np.array([[5, 5], [5, 5]])).tolist() == [[[5, 5], [5, 5]]]  # only stays
    assert path_segments(np.zeros((0, 2))).shape == (0, 2, 2)


def test_choosing_a_trained_policy_says_its_study_case_changed(app, monkeypatch) -> None:
    shipped = str(Path(__file__).resolve().parents[1] / "policies" / "case2")
    said = _said(app, monkeypatch)
    app.act(None, app.session.set_policy, shipped)
    assert app.session.config.study_case == 2 and app.panels.case.value == "2"
    assert said and said[0][0] == "Study case 2" and shipped in said[0][1]
    app.act(None, app.session.set_policy, "frontier")  # no case of its own: nothing to say
    assert len(said) == 1 and app.session.config.study_case == 2


def test_a_bad_seed_or_speed_from_a_tab_is_told_and_changes_nothing(app, monkeypatch) -> None:
    """#20: seed -5 / speed NaN typed in the browser: a notification, the session as it was, and
    the inputs back to the running values; Step still works."""
    said = _said(app, monkeypatch)
    app.act(None, app.session.set_speed, 20)
    app.act(None, app.session.new_random_arena, -5)
    assert said[-1][0] == "Not possible" and "seed" in said[-1][1]
    assert app.session.seed == 0 and app.panels.seed.value == 0
    app.act(None, app.session.set_speed, float("nan"))
    assert said[-1][0] == "Not possible" and "speed" in said[-1][1]
    assert app.session.speed == 20.0 and app.panels.speed.value == 20
    app.act(None, app.session.step_once)
    app.act(None, app.session.reset)
    app.act(None, app.session.new_random_arena)
    assert app.session.seed == 1 and len(said) == 2


def test_serve_on_an_address_this_machine_lacks_exits_2(tmp_path: Path) -> None:
    """#20: `serve --host 10.1.2.3` used to hang without a word once viser gave up. 192.0.2.1 is
    TEST-NET-1 (never a local address); a bind attempt sends no traffic."""
    proc = subprocess.run([sys.executable, "-m", "explore_viz.cli", "serve", "--host", "192.0.2.1", "--port", "0"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("explore-viz: error: --host 192.0.2.1")
    assert "open http" not in proc.stdout


def test_listen_check_names_the_problem() -> None:
    from explore_viz.app.server import check_listen

    check_listen("127.0.0.1", 0)
    with pytest.raises(UserError, match="--host 192.0.2.1: this machine cannot listen"):
        check_listen("192.0.2.1", 8080)
    import socket

    with socket.socket() as busy:  # a busy port is fine: viser takes the next one
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        check_listen("127.0.0.1", busy.getsockname()[1])


def test_panels_need_only_their_actions() -> None:
    """The panel is built on a bare viser server with the session, a view state and a stand-in
    for the app's act, and reports the view and edit settings it shows as one ViewOptions."""
    import viser

    from explore_viz.app.panels import Panels
    from explore_viz.app.scene import ViewOptions
    from explore_viz.app.view_state import ViewState
    from explore_viz.app.watch import Watching

    s = Session(policy="manual", seed=0)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = ViewOptions(overlay="transmission", overlay_agent=2, brush=3)
        state = ViewState(5.0)
        state.set_options(view, len(s.agents))
        p = Panels(server.gui, s.snapshot(), lambda client, fn, *args: None, s, state, Watching(s.reload_policy),
                   worlds=["grid"], policies=["frontier", "random"])
        assert p.view_options() == view and p.scene_hz.value == 5
        assert p.policy.options[0] == "manual"  # the running policy is offered even if not listed
        p.brush.value = 5
        p.squares.value = False
        assert p.view_options() == ViewOptions(overlay="transmission", overlay_agent=2, brush=5, show_squares=False)
    finally:
        server.stop()
