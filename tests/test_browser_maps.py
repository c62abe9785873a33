"""A ROS map YAML loaded and saved through the app's Edit panel, in headless Chromium."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from browser_helpers import STARTS, Live, button, live_app, skip_without_chromium, wait_text, write_ring_arena

from explore_viz.env import Arena, load_arena, save_arena

skip_without_chromium()
pytestmark = [pytest.mark.browser, pytest.mark.slow]
TIMEOUT_MS = 20_000


def _input(page: Any, label: str) -> Any:
    lab = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}$")).first
    return lab.locator("xpath=ancestor::div[.//input][1]//input").first


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("maps")
    with live_app(write_ring_arena(tmp / "ring.json", "ring"), tmp, TIMEOUT_MS) as live:
        live.page.get_by_text("Edit", exact=True).click()  # the folder starts collapsed
        yield live


def test_load_a_map_yaml_and_save_one_in_the_browser(live: Live) -> None:
    grid = np.zeros((50, 50), np.uint8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 1
    grid[10:30, 25] = 1  # a wall the ring arena does not have
    save_arena(Arena("lab", grid, 0.5, starts=STARTS), live.tmp / "lab.yaml")
    page = live.page
    field = _input(page, "Arena file")
    field.fill(str(live.tmp / "lab.yaml"))
    field.press("Enter")
    button(page, "Load arena").click()
    deadline = time.monotonic() + TIMEOUT_MS / 1000
    while not np.array_equal(live.session.env.arena, grid) and time.monotonic() < deadline:
        time.sleep(0.1)
    np.testing.assert_array_equal(live.session.env.arena, grid)

    out = live.tmp / "saved.yaml"
    field.fill(str(out))
    field.press("Enter")
    button(page, "Save arena").click()
    wait_text(page, "Arena saved", TIMEOUT_MS)
    d = yaml.safe_load(out.read_text())
    assert d["image"] == "saved.pgm" and d["starts"] == [list(s) for s in STARTS]
    back: Path = live.tmp / d["image"]
    assert back.is_file()
    np.testing.assert_array_equal(load_arena(out).grid, grid)
