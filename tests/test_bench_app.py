"""`explore-viz bench app`'s browser half in real headless Chromium (/usr/bin/chromium).

A module of its own: it starts its own server and Playwright, which must not overlap the
module-scoped page of test_browser_app.py (one sync Playwright per thread).
"""

from __future__ import annotations

import shutil

import pytest

pytestmark = pytest.mark.browser

pytest.importorskip("playwright.sync_api")
if shutil.which("/usr/bin/chromium") is None:
    pytest.skip("/usr/bin/chromium not installed", allow_module_level=True)


def test_bench_app_browser_side_counts_what_the_page_showed() -> None:
    """`bench app`'s browser half on a short run: the page counted steps and map changes, and it
    cannot have shown more map changes than the server sent, nor steps faster than it played."""
    from explore_viz.bench.app import browser_side

    out = browser_side(play_s=1.5, speed=20.0, clicks=1)
    assert out["map_images"] == 12
    assert 0 < out["browser_steps_per_s"] <= out["server_steps_per_s_while_viewed"] + 1.0
    assert out["server_steps_per_s_while_viewed"] <= 22.0  # 20 steps/s, plus the first one at once
    assert 0.0 < out["map_changes_shown_share"] <= 1.0
    assert out["images_updating"] >= 4  # at least every agent's transmission map followed its moves
    assert out["edits_timed"] == 1 and out["edit_latency_ms_median"] > 0
