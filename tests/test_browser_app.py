"""End-to-end: the live app in real headless Chromium (/usr/bin/chromium via Playwright).

One in-process server (free port) and one page for the module; each test puts the shared
session into the state it needs, acts through the browser only, and checks the browser's
DOM plus the server-side session. Layout: 50x50 arena with only the outer ring occupied,
agents start at (1,1), (1,3), (40,40), (40,44).
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from browser_helpers import STARTS, Live, button, live_app, skip_without_chromium, wait_text, write_ring_arena

pytestmark = pytest.mark.browser

TIMEOUT_MS = 15_000

skip_without_chromium()
_wait_text = partial(wait_text, timeout_ms=TIMEOUT_MS)


def _read_int(page: Any, label: str) -> int:
    m = re.search(rf"{label}\s+(\d+)", page.inner_text("body"))
    assert m is not None, f"{label} readout not on the page"
    return int(m.group(1))


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("arena")
    with live_app(write_ring_arena(tmp / "ring.json", "ring"), tmp, TIMEOUT_MS) as live:
        yield live


def _restart(live: Live, policy: str = "manual") -> None:
    """Back to the ring layout at step 0 (server side), shown in the page."""
    s = live.session
    s.set_playing(False)
    s.set_policy(policy)
    s.steering.set_always_comm(False)
    s.editor.load_arena_file(live.arena_file)
    live.app.refresh(sync_inputs=True)
    _wait_text(live.page, rf"Edits\s+{s.edits}\b")


def test_page_connects(live: Live) -> None:
    body = live.page.inner_text("body")
    assert "Step 0" in body and "Team coverage" in body
    for name in ("Play", "Pause", "Step", "Reset", "New random arena", "All communicate now"):
        assert button(live.page, name).count() == 1, name
    for a in live.session.agents:
        assert button(live.page, f"Force comm {a}").count() == 1


def test_step_button_advances_readout(live: Live) -> None:
    _restart(live)
    button(live.page, "Step").click()
    _wait_text(live.page, r"Step\s+1\b")
    button(live.page, "Step").click()
    _wait_text(live.page, r"Step\s+2\b")
    assert live.session.snapshot().step == 2


_MAPS_JS = """() => Array.from(document.querySelectorAll('img[data-map]')).map(i => [
    i.dataset.map, i.getAttribute('src'), i.naturalWidth, i.naturalHeight, i.getBoundingClientRect().width,
    getComputedStyle(i).imageRendering])"""


def test_agent_maps_shown_crisp_and_live(live: Live) -> None:
    """Every agent folder shows its three maps as 50x50 images scaled up unsmoothed; a step
    changes the moving agent's images in the page to the server's new PNGs."""
    import base64

    from explore_viz.app.images import MAP_LABELS

    _restart(live)
    live.page.wait_for_function("() => document.querySelectorAll('img[data-map]').length === 12",
                                timeout=TIMEOUT_MS)
    maps = {k: rest for k, *rest in live.page.evaluate(_MAPS_JS)}
    assert sorted(maps) == sorted(f"{a}/{label}" for a in live.session.agents for label in MAP_LABELS)
    for key, (src, w, h, shown, rendering) in maps.items():
        assert (w, h) == (50, 50), key
        assert shown > 50 and rendering == "pixelated", key
    # agent_1's ring sits on its cell (1, 3) in each of its maps: centre at column 3.5 / 50 and,
    # +y up, row 48.5 / 50 of the shown image
    boxes = live.page.evaluate("""() => Array.from(document.querySelectorAll('span[data-own="agent_1"]')).map(s => {
        const r = s.getBoundingClientRect(), i = s.parentElement.querySelector('img').getBoundingClientRect();
        return [(r.left + r.width / 2 - i.left) / i.width, (r.top + r.height / 2 - i.top) / i.height]; })""")
    assert len(boxes) == 3
    for cx, cy in boxes:
        assert cx == pytest.approx(3.5 / 50, abs=0.01) and cy == pytest.approx(48.5 / 50, abs=0.01)
    k = MAP_LABELS.index("transmission")
    before = maps[f"agent_1/{MAP_LABELS[k]}"][0]
    assert base64.b64decode(before.split(",", 1)[1]) == live.app.panels.map_pngs[1][k]
    live.session.steering.set_manual_action("agent_1", 0)  # up: (1, 3) -> (2, 3)
    button(live.page, "Step").click()
    _wait_text(live.page, r"Step\s+1\b")
    live.page.wait_for_function(
        "([key, old]) => document.querySelector(`img[data-map='${key}']`).getAttribute('src') !== old",
        arg=[f"agent_1/{MAP_LABELS[k]}", before], timeout=TIMEOUT_MS)
    after = {m[0]: m[1] for m in live.page.evaluate(_MAPS_JS)}[f"agent_1/{MAP_LABELS[k]}"]
    assert base64.b64decode(after.split(",", 1)[1]) == live.app.panels.map_pngs[1][k]
    live.session.steering.set_manual_action("agent_1", 8)


def test_play_moves_agents(live: Live) -> None:
    _restart(live, policy="random")
    button(live.page, "Play").click()
    live.page.wait_for_function(
        "() => { const m = /Step\\s+(\\d+)/.exec(document.body.innerText); return m && +m[1] >= 5; }",
        timeout=TIMEOUT_MS)
    button(live.page, "Pause").click()
    live.page.wait_for_function("() => /Step\\s+\\d+ · paused/.test(document.body.innerText)", timeout=TIMEOUT_MS)
    snap = live.session.snapshot()
    assert snap.step >= 5 and not snap.playing
    moved = [tuple(p) != s for p, s in zip(snap.positions.tolist(), STARTS)]
    assert any(moved)
    assert all(len(t) == snap.step + 1 for t in snap.trajectories)


def test_click_arena_toggles_a_cell(live: Live) -> None:
    _restart(live)
    s = live.session
    before, edits = s.env.arena.copy(), s.edits
    box = live.page.locator("canvas").first.bounding_box()
    live.page.mouse.click(box["x"] + box["width"] * 0.4, box["y"] + box["height"] * 0.5)
    _wait_text(live.page, rf"Edits\s+{edits + 1}\b")
    diff = np.argwhere(s.env.arena != before)
    assert len(diff) == 1  # brush size 1: exactly one cell
    y, x = diff[0]
    assert 0 < y < 49 and 0 < x < 49 and s.env.arena[y, x] == 1


def test_edit_in_one_tab_appears_in_another(live: Live) -> None:
    _restart(live)
    other = live.browser.new_page(viewport={"width": 900, "height": 700})
    try:
        other.goto(live.app.url)
        _wait_text(other, rf"Edits\s+{live.session.edits}\b")
        box = live.page.locator("canvas").first.bounding_box()
        live.page.mouse.click(box["x"] + box["width"] * 0.35, box["y"] + box["height"] * 0.55)
        _wait_text(other, rf"Edits\s+{live.session.edits}\b")
        assert _read_int(other, "Edits") == _read_int(live.page, "Edits")
    finally:
        other.close()


def test_force_comm_makes_next_action_comm_and_merges(live: Live) -> None:
    _restart(live)
    button(live.page, "Force comm agent_0").click()
    button(live.page, "Force comm agent_1").click()
    _wait_text(live.page, r"forced comm: agent_0, agent_1")
    button(live.page, "Step").click()
    _wait_text(live.page, r"Step\s+1\b")
    # agent_0 at (1,1) gains 8 cells, agent_1 at (1,3) gains 4 (see test_app_session).
    _wait_text(live.page, r"D_shared\s+12\b")
    text = live.page.inner_text("body")
    assert re.search(r"agent_0\s+at \(1, 1\).*?last action\s+comm", text, re.S)
    snap = live.session.snapshot()
    assert snap.last_actions[:2] == ["comm", "comm"] and snap.merge_pairs == [(0, 1)]


def test_invalid_start_is_refused_with_message(live: Live) -> None:
    _restart(live)
    field = live.page.locator('input[value="1, 1"]').first
    field.fill("0, 0")
    button(live.page, "Set start agent_0").click()
    _wait_text(live.page, r"agent_0's start \(0, 0\) would be on an obstacle")
    assert live.session.starts[0] == (1, 1)


def test_screenshot_not_blank(live: Live, tmp_path: Path) -> None:
    from PIL import Image

    png = live.page.screenshot(path=str(tmp_path / "app.png"))
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)
    scene = img[:, : int(img.shape[1] * 0.6)]  # left of the control panel
    colours = np.unique(scene.reshape(-1, 3), axis=0)
    assert scene.std() > 10 and len(colours) > 50


def test_record_toggle_and_export_download(live: Live) -> None:
    _restart(live)
    page = live.page
    page.get_by_text("Recording", exact=True).click()  # the folder starts collapsed
    page.get_by_label("Record", exact=True).check()
    page.wait_for_function("() => /recording in memory \\(Export/.test(document.body.innerText)", timeout=TIMEOUT_MS)
    assert live.session.recording.recorder is not None
    button(page, "Step").click()
    _wait_text(page, r"Step\s+1\b")
    with page.expect_download(timeout=TIMEOUT_MS) as dl:
        button(page, "Export recording").click()
    data = Path(dl.value.path()).read_bytes()
    assert dl.value.suggested_filename == "explore-viz.rrd" and data[:4] == b"RRF2" and len(data) > 1000
    page.get_by_label("Record", exact=True).uncheck()
    _wait_text(page, r"stopped; last recording in memory can be exported")
    assert live.session.recording.recorder is None


def _top_down_over(live: Live, x: float, y: float, height: float = 8.0) -> float:
    """Point every client's camera straight down at world (x, y); returns pixels per metre at
    the ground (canvas centre = (x, y), +x right, +y up on screen)."""
    import math

    for c in live.app.server.get_clients().values():
        c.camera.up_direction = (0.0, 0.0, 1.0)
        c.camera.position = (x, y - 0.05, height)  # a hair off vertical: "up" stays defined
        c.camera.look_at = (x, y, 0.0)
    live.page.wait_for_timeout(1500)
    fov = next(iter(live.app.server.get_clients().values())).camera.fov  # vertical, radians
    box = live.page.locator("canvas").first.bounding_box()
    return box["height"] / 2 / (height * math.tan(fov / 2))


def _plane_handle(page: Any) -> tuple[float, float]:
    """Screen position of the XY-plane handle (the blue square) of the gizmo at the canvas centre."""
    from PIL import Image

    box = page.locator("canvas").first.bounding_box()
    cx, cy = int(box["x"] + box["width"] / 2), int(box["y"] + box["height"] / 2)
    page.mouse.move(box["x"] + 5, box["y"] + box["height"] - 5)  # a hovered handle turns yellow
    page.wait_for_timeout(400)
    img = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)
    win = img[cy - 60: cy + 1, cx: cx + 61]  # the handle sits up and right of the gizmo's origin
    r, g, b = win[..., 0], win[..., 1], win[..., 2]
    ys, xs = np.nonzero((b > 200) & (r < 90) & (g > 90) & (g < 170))
    assert len(xs) > 50, "no drag handle found at the start gizmo"
    return cx + float(xs.mean()), cy - 60 + float(ys.mean())


def _drag(page: Any, start: tuple[float, float], dx: float, dy: float) -> None:
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(start[0] + dx, start[1] + dy, steps=12)
    page.mouse.up()


def test_drag_start_positions_in_the_browser(live: Live) -> None:
    """A real drag of agent_2's start gizmo: the start snaps to the cell under it; a drag onto an
    obstacle is refused with a visible message and the start stays."""
    _restart(live)
    s, page = live.session, live.page
    l = s.config.cell_size
    page.get_by_text("Edit", exact=True).click()
    page.get_by_label("Drag starts", exact=True).check()
    try:
        y0, x0 = s.starts[2]
        ppm = _top_down_over(live, (x0 + 0.5) * l, (y0 + 0.5) * l)
        _drag(page, _plane_handle(page), 3 * l * ppm, 3 * l * ppm)  # 3 cells right, 3 down (-y)
        _wait_text(page, r"agent_2 at \(37, 43\)")
        assert s.starts[2] == (37, 43) and s.snapshot().positions[2].tolist() == [37, 43]

        s.editor.toggle_cell(37, 45, 1)  # an obstacle two cells right of the new start
        live.app.refresh(sync_inputs=True, force_agents=True)
        ppm = _top_down_over(live, (43 + 0.5) * l, (37 + 0.5) * l)
        _drag(page, _plane_handle(page), 2 * l * ppm, 0.0)
        _wait_text(page, r"agent_2's start \(37, 45\) would be on an obstacle")
        assert s.starts[2] == (37, 43)
        gizmo = live.app.view.start_gizmos[2].position
        assert np.allclose(gizmo[:2], [(43 + 0.5) * l, (37 + 0.5) * l])  # put back
    finally:
        page.get_by_label("Drag starts", exact=True).uncheck()
        cam = live.app.server.initial_camera
        for c in live.app.server.get_clients().values():
            c.camera.position, c.camera.look_at = cam.position, cam.look_at
        page.wait_for_timeout(1000)



def test_a_negative_seed_typed_in_is_refused_and_step_still_works(live: Live) -> None:
    """#20: seed -5 typed into the Seed field used to leave the session stuck (Step, Reset and
    New random arena all failed). Now the tab is told why and nothing changes."""
    _restart(live)
    page = live.page
    field = page.get_by_label("Seed", exact=True)
    field.fill("-5")
    field.press("Enter")
    _wait_text(page, r"seed must be a whole number")
    assert live.session.seed == 0
    button(page, "Step").click()
    _wait_text(page, r"Step\s+1\b")
    assert live.session.snapshot().step == 1
