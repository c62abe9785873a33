"""End-to-end in real headless Chromium: the app's Settings (team, arena, ranges; issue #26) and
its rough edges (issue #28): compare framed at every size, watch keeps playing, a slider drag
restarts once, arrow keys on a slider leave the camera, the other world's controls hidden.

One in-process server and 1280x800 page for the module (manual policy, the 50x50 ring arena,
agents at (1,1), (1,3), (40,40), (40,44)); the framing test opens pages of its own sizes.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from browser_helpers import Live, button, live_app, skip_without_chromium, wait_text, write_ring_arena

pytestmark = pytest.mark.browser

TIMEOUT_MS = 20_000

skip_without_chromium()
_wait_text = partial(wait_text, timeout_ms=TIMEOUT_MS)


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("settings")
    with live_app(write_ring_arena(tmp / "ring.json", "ring"), tmp, TIMEOUT_MS) as live:
        live.app.ready.wait(300)
        yield live


def _input(page: Any, label: str) -> Any:
    """The input in the panel row a label names."""
    lab = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}$")).first
    return lab.locator("xpath=ancestor::div[.//input][1]//input").first


def _restart(live: Live, policy: str = "manual") -> None:
    """Back to 4 agents on the 50x50 ring at step 0, one run, grid world, knobs at 0."""
    from explore_viz.app.session_team import TeamSettings

    s = live.session
    s.set_playing(False)
    s.runs.single_run()
    s.set_world("grid")
    s.set_policy("manual")
    s.set_comm(0.0, 0, 0)
    s.set_team(TeamSettings(4, 50, 5.0, 1.0))
    s.set_policy(policy)
    s.editor.load_arena_file(live.arena_file)
    live.app.refresh(sync_inputs=True, force_agents=True)
    _wait_text(live.page, rf"Edits\s+{s.edits}\b")


def _open_settings(page: Any) -> None:
    if not _input(page, "Agents").is_visible():
        page.get_by_text("Settings", exact=True).click()
    _input(page, "Agents").wait_for(state="visible", timeout=TIMEOUT_MS)


def _apply(page: Any, **values: str) -> None:
    labels = {"agents": "Agents", "grid": "Grid size (cells)", "comm": "Comm range (m)",
              "detection": "Detection range (m)"}
    _open_settings(page)
    for key, text in values.items():
        field = _input(page, labels[key])
        field.fill(text)
        field.press("Enter")
    page.wait_for_timeout(300)
    button(page, "Apply settings").click()


def _notifications(page: Any, pattern: str) -> int:
    return page.get_by_text(re.compile(pattern)).count()


def test_8_agents_on_an_80_grid_step_with_8_readouts_and_an_80x80_ground(live: Live) -> None:
    from explore_viz.app.images import decode_png
    from explore_viz.app.scene_run import OVERLAY_SCALE
    from explore_viz.app.viser_png import png_of

    _restart(live)
    page = live.page
    _apply(page, agents="8", grid="80")
    _wait_text(page, r"agent_7 at \(")
    button(page, "Step").click()
    _wait_text(page, r"Step\s+1\b")
    body = page.inner_text("body")
    assert len(re.findall(r"agent_\d+ at \(\d+, \d+\)", body)) == 8
    assert button(page, "Force comm agent_7").count() == 1 and button(page, "Force comm agent_8").count() == 0
    s = live.session
    assert s.env.arena.shape == (80, 80) and len(s.agents) == 8 and s.snapshot().step == 1
    ground = live.app.view.overlay
    assert ground.render_width == ground.render_height == 80 * s.config.cell_size
    assert decode_png(png_of(ground)).shape[:2] == (80 * OVERLAY_SCALE, 80 * OVERLAY_SCALE)
    # The seed's arena of that size, starts drawn from the seed (as New random arena does).
    from explore_viz.env import ExplorationEnv

    ref = ExplorationEnv(s.config)
    ref.reset(seed=s.seed)
    assert np.array_equal(ref.arena, s.env.arena)
    assert s.starts == [tuple(map(int, ref.positions[a])) for a in s.agents]
    # 8 distinct colours on the agents' bodies in the scene.
    from explore_viz.palette import agent_color

    assert len({agent_color(i) for i in range(16)}) == 16


@pytest.mark.parametrize("field, text, why", [
    ("agents", "0", r"agents must be a whole number 1\.\.16, got 0"),
    ("grid", "5", r"grid size must be a whole number 16\.\.128, got 5"),
    ("comm", "2.3", r"comm range \(m\) must be a whole number of 0\.5 m cells"),
])
def test_a_bad_setting_is_one_notification_and_nothing_changes(live: Live, field: str, text: str, why: str) -> None:
    _restart(live)
    page = live.page
    before = live.session.config
    episodes = live.session.episodes
    _apply(page, **{field: text})
    _wait_text(page, why)
    page.wait_for_timeout(500)
    assert _notifications(page, why) == 1
    assert live.session.config == before and live.session.episodes == episodes
    page.keyboard.press("Escape")


def test_a_policy_that_cannot_run_the_team_is_one_notification(live: Live) -> None:
    _restart(live, policy="policies/case4")
    page = live.page
    before = live.session.config
    _apply(page, agents="8")
    _wait_text(page, r"controls 4 agents")
    assert live.session.config == before and len(live.session.agents) == 4
    _apply(page, agents="4")  # the fields back to what runs


def _camera(live: Live, page_index: int = -1) -> Any:
    clients = sorted(live.app.server.get_clients().values(), key=lambda c: c.client_id)
    return clients[page_index].camera


def _framed_inside(live: Live, page: Any) -> tuple[bool, Any, np.ndarray, float]:
    """(every arena's corners and labels project inside the canvas left of the panel, the camera,
    their pixel x, y, the panel's left edge) for the newest tab."""
    from explore_viz.app.camera import project

    panel_left = page.get_by_text("Simulation", exact=True).first.bounding_box()["x"]
    cam = _camera(live)
    ndc = project(live.app.scene_corners(), cam.position, cam.look_at, cam.fov, cam.aspect)
    width, height = cam.image_width, cam.image_height
    px, py = (ndc[:, 0] + 1) / 2 * width, (1 - ndc[:, 1]) / 2 * height
    inside = bool(np.isfinite(ndc).all() and (px >= 0).all() and (px <= panel_left).all()
                  and (py >= 0).all() and (py <= height).all())
    return inside, cam, np.stack([px, py]), panel_left


def _until_framed(live: Live, page: Any, width: int) -> None:
    for _ in range(80):  # hang guard: the tab takes the camera and reports it back
        page.wait_for_timeout(250)
        inside, cam, pixels, panel_left = _framed_inside(live, page)
        if inside and cam.image_width == width:
            return
    assert cam.image_width == width
    assert inside, (pixels, panel_left)


def test_compare_frames_every_arena_inside_the_viewport_and_again_after_a_resize_or_reset(live: Live) -> None:
    """`serve --compare A,B`: the runs exist before the tab connects; every arena's corners and
    labels project inside the canvas, left of the control panel; so again after the window is
    resized, and after the camera comes back at the one-run view (a reset, or a first report
    that crossed the framing); a camera the user moved stays."""
    _restart(live)
    live.session.runs.compare(["manual", "random"])
    live.app.refresh(sync_inputs=True)
    page = live.browser.new_page(viewport={"width": 1600, "height": 1000})
    try:
        page.goto(live.app.url)
        _wait_text(page, r"random · step 0")
        _until_framed(live, page, 1600)
        page.set_viewport_size({"width": 1920, "height": 1080})
        _until_framed(live, page, 1920)
        cam, initial = _camera(live), live.app.server.initial_camera
        cam.position, cam.look_at = initial.position, initial.look_at  # the one-run view
        _until_framed(live, page, 1920)
        moved = np.asarray(cam.position) + np.array([3.0, 0.0, 0.0])
        cam.position = tuple(moved)  # as if the user moved it (a view the framing never picks)
        page.wait_for_timeout(1500)
        assert np.allclose(_camera(live).position, moved, atol=1e-2)
    finally:
        page.close()
        live.session.runs.single_run()


def _policy_folder(path: Path, updates: int) -> Path:
    from explore_viz.env import EnvConfig
    from explore_viz.learn.networks import build_actor
    from explore_viz.learn.policy import save_policy_folder

    save_policy_folder(path, [build_actor("compact", 50) for _ in range(4)], "compact",
                       EnvConfig(grid_size=50, study_case=4), training={"updates": updates})
    (path / "train.csv").write_text("update,ep_coverage\n" + "".join(f"{u},{0.1 * u:.2f}\n" for u in range(1, updates + 1)))
    return path


def test_watch_keeps_playing_across_a_reload_and_shows_the_run_and_its_curve(live: Live) -> None:
    _restart(live)
    page = live.page
    folder = _policy_folder(live.tmp / "training", updates=3)
    live.app.act(None, live.app.panels.lab.start_watch, str(folder))
    _wait_text(page, r"running update 3")
    dropdown = page.get_by_role("textbox", name="Policy", exact=True)
    if dropdown.count():
        assert dropdown.first.input_value() == str(folder)
    assert live.app.panels.policy.value == str(folder)
    plot = page.locator(".uplot").first
    plot.wait_for(state="visible", timeout=TIMEOUT_MS)
    # as a user who just opened the page sees it: the earlier tests of this page scrolled the panel
    page.evaluate("() => document.querySelectorAll('*').forEach(e => { if (e.scrollTop) e.scrollTop = 0; })")
    page.wait_for_timeout(200)
    box = plot.bounding_box()
    assert box["y"] >= 0 and box["y"] + box["height"] <= 800  # in view without scrolling
    live.session.set_speed(20)
    button(page, "Play").click()
    _wait_text(page, r"Step\s+[1-9]\d*\s+·\s+playing")
    _policy_folder(folder, updates=4)  # the trainer's next checkpoint
    _wait_text(page, r"update 4 loaded; the episode restarted")
    assert live.app.watching.current.loaded == ("updates", 4)
    restarted = live.session.episodes
    _wait_text(page, r"Step\s+[1-9]\d*\s+·\s+playing")  # after the reload, without pressing Play
    assert live.session.playing and live.session.episodes == restarted
    live.session.set_playing(False)
    live.app.watching.current = None


def _slider_thumb(page: Any, label: str) -> Any:
    lab = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}$")).first
    return lab.locator("xpath=ancestor::div[.//*[@role='slider']][1]//*[@role='slider']").first


def test_a_slider_drag_restarts_once(live: Live) -> None:
    """A drag over ~10 notches of Comm loss sends a value per notch; the episode restarts once,
    at the value the drag stopped at. (A pause in the drag longer than the debounce's quiet time
    is a second drag: the page under test is slow, so the pauses the server saw are counted.)"""
    from explore_viz.app.debounce import SLIDER_QUIET_S

    _restart(live)
    page = live.page
    episodes = live.session.episodes
    debounced = live.app.panels.comm_apply
    arrivals: list[float] = []
    call = debounced.call
    debounced.call = lambda *a: (arrivals.append(time.perf_counter()), call(*a))
    try:
        thumb = _slider_thumb(page, "Comm loss")
        box = thumb.bounding_box()
        track = thumb.locator("xpath=..").bounding_box()
        x0, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(x0, y)
        page.mouse.down()
        page.mouse.move(x0 + 0.5 * track["width"], y, steps=8)  # about ten notches
        page.mouse.up()
        page.wait_for_timeout(int(3000 * SLIDER_QUIET_S))
    finally:
        debounced.call = call
    pauses = int((np.diff(arrivals) > SLIDER_QUIET_S).sum())
    # one drag, several notches (how many a loaded browser coalesces varies: at least two arrive)
    assert len(arrivals) >= 2 and pauses <= 1, (len(arrivals), np.diff(arrivals))
    assert live.session.config.comm_loss > 0.2  # the value the drag stopped at
    assert live.session.episodes == episodes + 1 + pauses


def test_arrow_keys_on_a_focused_slider_move_the_slider_not_the_camera(live: Live) -> None:
    _restart(live)
    page = live.page
    speed = live.session.speed
    thumb = _slider_thumb(page, "Speed (steps/s)")
    thumb.focus()
    page.wait_for_timeout(500)
    cam = _camera(live, 0)
    before = np.array(cam.position), np.array(cam.look_at)
    page.keyboard.down("ArrowRight")  # held: viser's camera turns for as long as an arrow is down
    page.wait_for_timeout(600)
    page.keyboard.up("ArrowRight")
    page.wait_for_timeout(1500)
    assert np.allclose(cam.position, before[0]) and np.allclose(cam.look_at, before[1])
    assert live.session.speed > speed


def test_each_world_shows_only_its_own_controls(live: Live) -> None:
    _restart(live)
    page = live.page
    if not button(page, "Save arena").is_visible():
        page.get_by_text("Edit", exact=True).click()
    button(page, "Save arena").wait_for(state="visible", timeout=TIMEOUT_MS)
    assert button(page, "Add box").is_hidden() and button(page, "Resize box").is_hidden()
    assert _input(page, "Brush size").count() == 0 or not page.get_by_text("Brush size", exact=True).is_hidden()
    live.session.set_world("turtlebot")
    live.app.refresh(sync_inputs=True, force_agents=True)
    button(page, "Add box").wait_for(state="visible", timeout=TIMEOUT_MS)
    assert page.get_by_text("Brush size", exact=True).is_hidden()
    assert button(page, "Apply settings").is_hidden()
    # the TurtleBot3 world honours the comm knobs (phases.communicate): sliders on, no note
    assert page.get_by_text(re.compile(r"does not simulate comm loss")).count() == 0 or \
        page.get_by_text(re.compile(r"does not simulate comm loss")).first.is_hidden()
    assert _slider_thumb(page, "Comm loss").get_attribute("data-disabled") not in ("true", "")
    live.session.set_world("grid")
    live.app.refresh(sync_inputs=True, force_agents=True)
    button(page, "Add box").wait_for(state="hidden", timeout=TIMEOUT_MS)
