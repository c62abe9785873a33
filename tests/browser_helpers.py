"""What the browser tests share: the 50x50 ring arena they start from, one in-process server
(free port) with one headless Chromium page on it, and the page lookups they act through.

Imported as `browser_helpers` (pytest puts tests/ on sys.path: the folder has no __init__.py).
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from explore_viz.app.chromium import CHROMIUM, launch_chromium

STARTS = [(1, 1), (1, 3), (40, 40), (40, 44)]


def skip_without_chromium() -> None:
    """Skip the calling test module where Playwright or /usr/bin/chromium is missing."""
    pytest.importorskip("playwright.sync_api")
    if shutil.which(CHROMIUM) is None:
        pytest.skip(f"{CHROMIUM} not installed", allow_module_level=True)


@dataclass
class Live:
    """The module's server, its session and the browser page on it."""

    app: Any
    session: Any
    browser: Any
    page: Any
    arena_file: Path
    tmp: Path


def write_ring_arena(path: Path, name: str, block: tuple[slice, slice] | None = None) -> Path:
    """A 50x50 arena file: the outer ring occupied, plus `block`'s cells if given; agents at STARTS."""
    g = np.zeros((50, 50), np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    if block is not None:
        g[block] = 1
    rows = ["".join("#" if v else "." for v in row) for row in g[::-1]]
    path.write_text(json.dumps({"name": name, "cell_size": 0.5, "rows": rows, "starts": [list(s) for s in STARTS]}))
    return path


def wait_text(page: Any, pattern: str, timeout_ms: float) -> None:
    page.get_by_text(re.compile(pattern)).first.wait_for(timeout=timeout_ms)


def button(page: Any, name: str) -> Any:
    return page.get_by_role("button", name=name, exact=True)


@contextmanager
def live_app(arena_file: Path, tmp: Path, timeout_ms: float) -> Iterator[Live]:
    """A manual-policy session on `arena_file`, served, and a 1280x800 page on it showing step 0;
    page, browser and server stop when the block ends."""
    from playwright.sync_api import sync_playwright

    from explore_viz.app.server import App
    from explore_viz.app.session import Session

    session = Session(policy="manual", seed=0)
    session.editor.load_arena_file(arena_file)
    app = App(session, port=0)
    pw = sync_playwright().start()
    browser = launch_chromium(pw)
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(app.url)
    wait_text(page, r"Step\s+0\b", timeout_ms)
    page.wait_for_timeout(1500)  # first WebGL frames (software rendering) before any input
    try:
        yield Live(app, session, browser, page, arena_file, tmp)
    finally:
        browser.close()
        pw.stop()
        app.stop()
