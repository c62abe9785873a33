"""What the View and Edit folders set for every tab: how the scene is drawn, what a click on the
arena does, and how often the 3-D scene is redrawn while playing (no viser here)."""

from __future__ import annotations

import dataclasses
from typing import Any

from explore_viz.app.scene import ARENA_DRAGS, OVERLAYS, ViewOptions
from explore_viz.app.settings import BRUSH_MAX, checked_choice, checked_scene_hz, checked_whole


class ViewState:
    """The view options in effect and the scene rate; `version` counts option changes."""

    def __init__(self, scene_hz: Any) -> None:
        self.options = ViewOptions()
        self.scene_hz = checked_scene_hz(scene_hz)
        self.version = 0

    def set_options(self, options: ViewOptions, n_agents: int) -> None:
        """Take what a tab sent, or UserError (an unknown overlay, a brush of 1e6) and keep the old."""
        checked_choice(options.overlay, "overlay", OVERLAYS)
        checked_choice(options.arena_drag, "drag on arena", ARENA_DRAGS)
        checked_whole(options.brush, "brush size", 1, BRUSH_MAX)
        checked_whole(options.overlay_agent, "overlay agent", 0, n_agents - 1)
        self.options = dataclasses.replace(options, brush=int(options.brush))
        self.version += 1

    def set_scene_hz(self, hz: Any) -> None:
        self.scene_hz = checked_scene_hz(hz, "3-D updates/s")
