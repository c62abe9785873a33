"""End-to-end in real headless Chromium: the compare readout marks a policy trained in another
environment than the session's (issue #32). 50x50 ring arena, four agents, comm knobs off."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from browser_helpers import button, live_app, skip_without_chromium, wait_text, write_ring_arena

pytestmark = pytest.mark.browser
TIMEOUT_MS = 20_000

skip_without_chromium()


def test_compare_shows_a_marker_and_the_note_for_the_policy_trained_with_comm_loss(tmp_path: Path) -> None:
    from explore_viz.env import EnvConfig
    from explore_viz.learn.networks import build_actor
    from explore_viz.learn.policy import save_policy_folder

    lossy = save_policy_folder(tmp_path / "lossy", [build_actor("compact", 50) for _ in range(4)], "compact",
                               EnvConfig(comm_loss=0.2))
    with live_app(write_ring_arena(tmp_path / "ring.json", "ring"), tmp_path, TIMEOUT_MS) as live:
        page = live.page
        page.get_by_text("Lab bench", exact=True).click()  # the folder starts collapsed
        lab = page.locator("label").filter(has_text=re.compile(r"^Compare policies$")).first
        field = lab.locator("xpath=ancestor::div[.//input][1]//input").first
        field.fill(f"frontier, {lossy}")
        field.press("Enter")
        button(page, "Compare").click()
        wait_text(page, r"trained with comm_loss 0\.2, running at 0", TIMEOUT_MS)
        lossy_line = page.locator('[data-run="1"]').first.inner_text()
        assert "lossy" in lossy_line and "⚠" in lossy_line
        assert "trained with comm_loss 0.2, running at 0" in lossy_line
        assert "⚠" not in page.locator('[data-run="0"]').first.inner_text()  # frontier: no folder, no note
        assert live.session.config.comm_loss == 0.0  # the session's environment is as it was
