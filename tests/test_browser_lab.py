"""End-to-end in real headless Chromium: the lab bench (compare, fork, watch) and the arena
drags (an obstacle block dragged as one, cells painted along a drag) with the real mouse.

One in-process server and page for the module. Layout: 50x50, outer ring, one 3x3 obstacle
block at rows 20-22, columns 20-22; agents start at (1,1), (1,3), (40,40), (40,44).
"""

from __future__ import annotations

import math
import re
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


def _input(page: Any, label: str) -> Any:
    """The input in the panel row a label names (viser's text inputs lack the label's `for` id)."""
    lab = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}$")).first
    return lab.locator("xpath=ancestor::div[.//input][1]//input").first


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("lab")
    arena_file = write_ring_arena(tmp / "block.json", "block", block=np.s_[20:23, 20:23])
    with live_app(arena_file, tmp, TIMEOUT_MS) as live:
        live.page.get_by_text("Lab bench", exact=True).click()  # the folder starts collapsed
        yield live


def _restart(live: Live, policy: str = "manual") -> None:
    s = live.session
    s.set_playing(False)
    s.runs.single_run()
    s.set_world("grid")
    s.set_policy(policy)
    s.editor.load_arena_file(live.arena_file)
    live.app.refresh(sync_inputs=True, force_agents=True)
    _wait_text(live.page, rf"Edits\s+{s.edits}\b")


def _state(snap: Any) -> tuple:
    return (snap.step, snap.positions.tolist(), snap.maps.tobytes(), snap.links.tolist(), snap.d_shared,
            snap.returns.tolist())


def _run_line(page: Any, i: int) -> str:
    return page.locator(f'[data-run="{i}"]').first.inner_text()


def test_compare_two_policies_both_readouts_and_curves_advance(live: Live) -> None:
    _restart(live)
    page = live.page
    field = _input(page, "Compare policies")
    field.fill("random, frontier")
    field.press("Enter")
    button(page, "Compare").click()
    page.locator('[data-run="1"]').first.wait_for(timeout=TIMEOUT_MS)
    for k in (1, 2, 3):
        button(page, "Step").click()
        _wait_text(page, rf"frontier · step {k}\b")
    assert re.search(r"random · step 3 · coverage", _run_line(page, 0))
    assert re.search(r"frontier · step 3 · coverage", _run_line(page, 1))
    body = page.inner_text("body")
    assert "random team" in body and "frontier team" in body  # the overlaid plot's legend
    steps, cov0, cov1 = live.app.panels.cov_plot.data
    assert steps.tolist() == [0, 1, 2, 3] and len(cov0) == len(cov1) == 4
    assert cov0[-1] > cov0[0] and cov1[-1] > cov1[0]  # both runs explored


def test_fork_at_step_k_starts_from_the_originals_state(live: Live) -> None:
    _restart(live, policy="random")
    page = live.page
    for k in (1, 2, 3, 4):
        button(page, "Step").click()
        _wait_text(page, rf"Step\s+{k}\b")
    at_k = _state(live.session.snapshot())
    button(page, "Fork here").click()
    _wait_text(page, r"random fork@4 · step 4\b")
    orig, fork = live.session.snapshot().runs
    assert _state(fork) == _state(orig) == at_k
    button(page, "Step").click()
    _wait_text(page, r"random fork@4 · step 5\b")
    orig, fork = live.session.snapshot().runs
    assert _state(fork) == _state(orig)  # the same policy, copied: the same step


def _policy_folder(path: Path, updates: int) -> Path:
    import torch

    from explore_viz.env import EnvConfig
    from explore_viz.learn.networks import build_actor
    from explore_viz.learn.policy import save_policy_folder

    torch.manual_seed(updates)
    save_policy_folder(path, [build_actor("compact", 50) for _ in range(4)], "compact",
                       EnvConfig(grid_size=50, study_case=4), training={"updates": updates})
    (path / "train.csv").write_text("update,ep_coverage\n" + "".join(f"{u},{0.1 * u:.2f}\n" for u in range(1, updates + 1)))
    return path


def test_watch_a_training_folder_reloads_at_a_new_checkpoint(live: Live) -> None:
    _restart(live)
    page = live.page
    folder = _policy_folder(live.tmp / "training", updates=3)
    field = _input(page, "Watch training run")
    field.fill(str(folder))
    field.press("Enter")
    button(page, "Watch").click()
    _wait_text(page, r"running update 3")
    assert live.session.policy_spec == str(folder)
    button(page, "Step").click()
    _wait_text(page, r"Step\s+1\b")
    _policy_folder(folder, updates=4)  # the trainer's next checkpoint
    _wait_text(page, r"training: update 4 loaded; the episode restarted")
    _wait_text(page, r"Step\s+0\b")
    assert live.app.watching.current.loaded == ("updates", 4)
    live.app.watching.current = None


def test_watch_a_missing_folder_is_one_message(live: Live) -> None:
    _restart(live)
    page = live.page
    field = _input(page, "Watch training run")
    field.fill(str(live.tmp / "nowhere"))
    field.press("Enter")
    button(page, "Watch").click()
    _wait_text(page, r"nowhere: no such folder")
    assert live.app.watching.current is None and live.session.policy_spec == "manual"


# ----- the arena with the real mouse -----
def _top_down_over(live: Live, x: float, y: float, height: float = 8.0) -> tuple[float, float]:
    """Every tab's camera straight down at world (x, y); returns (canvas centre x, y). The
    pixels per metre at height z are `_ppm(live, height - z)`."""
    for c in live.app.server.get_clients().values():
        c.camera.up_direction = (0.0, 0.0, 1.0)
        c.camera.position = (x, y - 0.02, height)  # a hair off vertical: "up" stays defined
        c.camera.look_at = (x, y, 0.0)
    live.page.wait_for_timeout(1500)
    box = live.page.locator("canvas").first.bounding_box()
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def _ppm(live: Live, distance: float) -> float:
    fov = next(iter(live.app.server.get_clients().values())).camera.fov  # vertical, radians
    box = live.page.locator("canvas").first.bounding_box()
    return box["height"] / 2 / (distance * math.tan(fov / 2))


def _drag(page: Any, start: tuple[float, float], dx: float, dy: float) -> None:
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(start[0] + dx, start[1] + dy, steps=15)
    page.wait_for_timeout(200)
    page.mouse.up()


def _back_to_initial_camera(live: Live) -> None:
    cam = live.app.server.initial_camera
    for c in live.app.server.get_clients().values():
        c.camera.position, c.camera.look_at = cam.position, cam.look_at
    live.page.wait_for_timeout(800)


def test_drag_an_obstacle_block_as_one(live: Live) -> None:
    """Mouse down on the 3x3 block's top, move 4 cells right and 3 up, release: the whole
    block moves there, snapped to cells."""
    _restart(live)
    s, page = live.session, live.page
    l = s.config.cell_size
    edits = s.edits
    try:
        centre = _top_down_over(live, 21.5 * l, 21.5 * l)
        ppm = _ppm(live, 8.0 - 0.5)  # the block's top face
        _drag(page, centre, 4 * l * ppm, -3 * l * ppm)  # screen up = +y
        _wait_text(page, rf"Edits\s+{edits + 1}\b")
        expect = np.zeros((50, 50), np.uint8)
        expect[0, :] = expect[-1, :] = expect[:, 0] = expect[:, -1] = 1
        expect[23:26, 24:27] = 1
        assert np.array_equal(s.env.arena, expect)
        # onto agent_2's start (40, 40): refused with a message, nothing moves
        centre = _top_down_over(live, 25.5 * l, 24.5 * l)
        ppm = _ppm(live, 8.0 - 0.5)
        _drag(page, centre, 15 * l * ppm, -15 * l * ppm)
        _wait_text(page, r"agent_2's start \(40, 40\) would be on an obstacle")
        assert np.array_equal(s.env.arena, expect)
    finally:
        _back_to_initial_camera(live)


def test_paint_cells_along_a_drag(live: Live) -> None:
    from explore_viz.app.scene import ViewOptions

    _restart(live)
    s, page, app = live.session, live.page, live.app
    l = s.config.cell_size
    edits = s.edits
    app.panels.arena_drag.value = "paint obstacles"
    app.act(None, app.view_state.set_options, app.panels.view_options(), len(app.session.agents))
    try:
        centre = _top_down_over(live, 10.5 * l, 10.5 * l)
        ppm = _ppm(live, 8.0)
        _drag(page, centre, 5 * l * ppm, 0.0)  # along row 10, columns 10 -> 15
        _wait_text(page, rf"Edits\s+{edits + 1}\b")
        inner = s.env.arena[1:49, 1:49].copy()
        inner[19:22, 19:22] = 0  # the block
        painted = {(int(y) + 1, int(x) + 1) for y, x in np.argwhere(inner)}
        # the drag's cells, ends within half a cell of where the mouse went down and up
        assert {(10, x) for x in range(11, 15)} <= painted <= {(10, x) for x in range(9, 17)}, painted
    finally:
        app.panels.arena_drag.value = "move obstacle block"
        app.act(None, app.view_state.set_options, ViewOptions(), len(app.session.agents))
        _back_to_initial_camera(live)


def _x_arrow(page: Any, reach: int = 110) -> tuple[float, float]:
    """Screen position of the red x-axis arrow of the gizmo at the canvas centre (a box's
    gizmo turns with the box: the arrow points along its yaw)."""
    import io

    from PIL import Image

    box = page.locator("canvas").first.bounding_box()
    cx, cy = int(box["x"] + box["width"] / 2), int(box["y"] + box["height"] / 2)
    page.mouse.move(box["x"] + 5, box["y"] + box["height"] - 5)  # a hovered handle turns yellow
    page.wait_for_timeout(400)
    img = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)
    win = img[cy - reach: cy + reach + 1, cx - reach: cx + reach + 1]
    r, g, b = win[..., 0], win[..., 1], win[..., 2]
    ys, xs = np.nonzero((r > 180) & (g < 90) & (b < 140))
    assert len(xs) > 20, "no x arrow found at the gizmo"
    return cx - reach + float(np.median(xs)), cy - reach + float(np.median(ys))


def test_drag_a_box_in_the_turtlebot_world(live: Live) -> None:
    """The paper world's box 2 (centre (12.5, 13.0) m, yaw 45°) dragged 2 m along its x arrow
    with the mouse: the session's world has it there and the episode restarted on it."""
    pytest.importorskip("pymunk")
    _restart(live)
    s, page, app = live.session, live.page, live.app
    s.set_world("turtlebot")
    app.refresh(sync_inputs=True, force_agents=True)
    _wait_text(page, r"Edits\s+\d+")
    page.get_by_text("Edit", exact=True).click()
    page.get_by_label("Edit boxes", exact=True).check()
    edits = s.edits
    try:
        x0, y0, yaw = s.world_data.boxes[2].x, s.world_data.boxes[2].y, s.world_data.boxes[2].yaw
        _top_down_over(live, x0, y0)
        ppm = _ppm(live, 8.0 - 0.55)  # the handles float just above the boxes
        # 2 m along the box's own x axis (the arrow's direction; screen y points down)
        _drag(page, _x_arrow(page), 2.0 * ppm * math.cos(yaw), -2.0 * ppm * math.sin(yaw))
        _wait_text(page, rf"Edits\s+{edits + 1}\b")
        b = s.world_data.boxes[2]
        assert b.x == pytest.approx(x0 + 2.0 * math.cos(yaw), abs=0.3), b
        assert b.y == pytest.approx(y0 + 2.0 * math.sin(yaw), abs=0.3), b
        assert b.yaw == pytest.approx(yaw, abs=1e-3), b  # moved, not turned
        assert s.snapshot().step == 0 and s.edits == edits + 1
    finally:
        page.get_by_label("Edit boxes", exact=True).uncheck()
        page.get_by_text("Edit", exact=True).click()
        _back_to_initial_camera(live)
        _restart(live)
