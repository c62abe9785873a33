"""The team's part of the panel: the Settings folder (agents, grid size, comm and detection range)
and one folder per agent (readout, Force comm, manual action, start, its three maps).

The agent folders are built for the running team; `AgentFolders.rebuild` replaces them when the
team changes size (they stay the panel's last folders, so a rebuild keeps the order).
"""

from __future__ import annotations

from typing import Any

import viser

from explore_viz.app.images import MAP_LABELS, map_image, map_strip_html
from explore_viz.app.replies import Act
from explore_viz.app.session import Session
from explore_viz.app.session_team import TeamSettings
from explore_viz.app.settings import AGENTS_RANGE, GRID_RANGE
from explore_viz.app.snapshot import Snapshot
from explore_viz.env.grid import ACTION_NAMES
from explore_viz.palette import agent_color

HTML_BOX = '<div style="font-size:0.875em;line-height:1.45;padding:0 0.6em 0.4em">'


def swatch(rgb: Any) -> str:
    r, g, b = (int(c) for c in rgb)
    return f'<span style="color:rgb({r},{g},{b})">&#9632;</span>'


def pct(v: float) -> str:
    return f"{100.0 * v:.1f} %"


class SettingsFolder:
    """Agents, grid size, comm range and detection range, applied together by one button (a
    typed "80" would otherwise be applied as 8 first)."""

    def __init__(self, gui: viser.GuiApi, snap: Snapshot, act: Act, session: Session) -> None:
        l = snap.config.cell_size
        # No min / max on the inputs: the browser would clamp a bad value silently; the server
        # checks it and says why (one notification).
        with gui.add_folder("Settings", expand_by_default=False) as self.folder:
            self.agents = gui.add_number("Agents", initial_value=len(snap.agents), step=1,
                                         hint=f"{AGENTS_RANGE[0]}-{AGENTS_RANGE[1]}")
            self.grid = gui.add_number("Grid size (cells)", initial_value=snap.n, step=1,
                                       hint=f"{GRID_RANGE[0]}-{GRID_RANGE[1]} cells of {l:g} m a side")
            self.comm = gui.add_number("Comm range (m)", initial_value=snap.config.comm_pad * l, step=l,
                                       hint=f"r_c: a whole number of {l:g} m cells")
            self.detection = gui.add_number("Detection range (m)", initial_value=snap.config.detection_pad * l,
                                            step=l, hint=f"r_d: a whole number of {l:g} m cells")
            self.apply = gui.add_button("Apply settings", icon=viser.Icon.CHECK,
                                        hint="a new episode on the seed's arena of that size")
        self.apply.on_click(lambda e: act(e.client, session.set_team, self.asked()))

    def asked(self) -> TeamSettings:
        return TeamSettings(self.agents.value, self.grid.value, self.comm.value, self.detection.value)

    def sync(self, snap: Snapshot) -> None:
        c = snap.config
        self.agents.value, self.grid.value = len(snap.agents), c.grid_size
        self.comm.value, self.detection.value = c.comm_pad * c.cell_size, c.detection_pad * c.cell_size


class AgentFolders:
    """One folder per agent of the selected run; `update` pushes its readout and maps."""

    def __init__(self, gui: viser.GuiApi, snap: Snapshot, act: Act, session: Session) -> None:
        self.gui = gui
        self.act, self.steering, self.editor = act, session.steering, session.editor
        self.action_names = list(ACTION_NAMES)
        self.map_changes: dict[str, int] = {}  # "agent_k/label" -> times its image was sent changed
        self.folders: list[Any] = []
        self.build(snap)

    def build(self, snap: Snapshot) -> None:
        gui = self.gui
        self.agent_names = list(snap.agents)
        self.readouts: list[Any] = []
        self.map_strips: list[Any] = []  # per agent: one HTML block with its three maps
        self.map_pngs: list[list[bytes]] = []  # per agent: the PNGs shown (specific, collaborative, transmission)
        self.start_texts: list[Any] = []
        self.manual: list[Any] = []
        self._cache: dict[str, str] = {}
        for i, a in enumerate(snap.agents):
            with gui.add_folder(a, expand_by_default=True) as folder:
                self.readouts.append(gui.add_html(""))
                b = gui.add_button(f"Force comm {a}", icon=viser.Icon.BROADCAST, color=None)
                b.on_click(self._force_cb(a))
                dd = gui.add_dropdown("Manual action", self.action_names,
                                      initial_value=self.action_names[snap.manual_actions[i]],
                                      hint="used when the policy is 'manual'")
                dd.on_update(self._manual_cb(a, dd))
                self.manual.append(dd)
                y, x = snap.starts[i]
                t = gui.add_text("Start (y, x)", initial_value=f"{y}, {x}")
                sb = gui.add_button(f"Set start {a}")
                sb.on_click(self._start_cb(a, t))
                self.start_texts.append(t)
                self.map_strips.append(gui.add_html(""))
                self.map_pngs.append([b""] * len(MAP_LABELS))
            self.folders.append(folder)

    def rebuild(self, snap: Snapshot) -> None:
        """New folders for a team of another size (the old ones removed)."""
        for f in self.folders:
            f.remove()
        self.folders = []
        self.build(snap)

    def _force_cb(self, agent: str) -> Any:
        return lambda e: self.act(e.client, self.steering.force_comm, agent)

    def _manual_cb(self, agent: str, dd: Any) -> Any:
        def cb(e: Any) -> None:
            if e.client is not None:
                self.act(e.client, self.steering.set_manual_action, agent, self.action_names.index(dd.value))
        return cb

    def _start_cb(self, agent: str, text: Any) -> Any:
        return lambda e: self.act(e.client, self.editor.set_start_text, agent, text.value)

    def _set_html(self, key: str, handle: Any, text: str) -> None:
        if self._cache.get(key) != text:
            self._cache[key] = text
            handle.content = text

    def update(self, snap: Snapshot) -> None:
        """`snap`: the selected run."""
        for i, a in enumerate(snap.agents):
            y, x = snap.positions[i]
            self._set_html(a, self.readouts[i],
                           f"{HTML_BOX}{swatch(agent_color(i))} <b>{a}</b> at ({y}, {x}) · "
                           f"network {int(snap.networks[i])}<br>\n"
                           f"coverage {pct(snap.coverage[i])} · reward {snap.rewards[i]:+.3f} "
                           f"(Σ {snap.returns[i]:+.2f}) · last action <b>{snap.last_actions[i]}</b></div>")
            own = (int(y), int(x))
            pngs = [map_image(snap.maps[i, k], own, agent_color(i), transmission=k == 2, scale=1)
                    for k in range(len(MAP_LABELS))]
            if pngs != self.map_pngs[i]:
                for label, new, old in zip(MAP_LABELS, pngs, self.map_pngs[i]):
                    if new != old:
                        self.map_changes[f"{a}/{label}"] = self.map_changes.get(f"{a}/{label}", 0) + 1
                self.map_pngs[i] = pngs
                self.map_strips[i].content = map_strip_html(pngs, MAP_LABELS, a, own=(*own, snap.n),
                                                            color=agent_color(i))

    def sync(self, snap: Snapshot) -> None:
        for i, _ in enumerate(snap.agents):
            self.manual[i].value = self.action_names[snap.manual_actions[i]]
        for i, (y, x) in enumerate(snap.starts):
            self.start_texts[i].value = f"{y}, {x}"
