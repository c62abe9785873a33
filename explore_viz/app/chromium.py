"""Headless Chromium (/usr/bin/chromium, driven by Playwright) showing the live app: one launch
for `bench app`'s browser half, the README screenshots and the browser tests."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

CHROMIUM = "/usr/bin/chromium"
# runs as root in a container without a GPU; no background network or update work beside the page
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def launch_chromium(pw: Any) -> Any:
    """A Chromium browser from a started Playwright (`sync_playwright()`)."""
    return pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


@contextmanager
def open_app_page(url: str, viewport: dict[str, int], timeout_ms: float) -> Iterator[Any]:
    """A Chromium page on the app at `url`, once its panel ("Team coverage") shows; the browser
    closes when the block ends."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = launch_chromium(pw)
        page = browser.new_page(viewport=viewport)
        page.goto(url)
        page.get_by_text("Team coverage").first.wait_for(timeout=timeout_ms)
        yield page
        browser.close()
