"""The control panel (server.gui: one panel shared by every tab) and its live readouts."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
import viser.uplot as uplot

from explore_viz.app.images import MAP_COLORS, MAP_LABELS, TX_COLORS, agent_color, map_image, map_strip_html
from explore_viz.app.scene import OVERLAYS
from explore_viz.app.session import Snapshot, policy_choices
from explore_viz.paths import STATIC_DIR

if TYPE_CHECKING:
    from explore_viz.app.server import App

PLOT_PERIOD_S = 0.1  # plots redraw at most 10x a second; readouts and maps every step
SCENE_HZ_RANGE = (1.0, 60.0)  # the "3-D updates/s" slider and `serve --scene-hz`


def _swatch(rgb: Any) -> str:
    r, g, b = (int(c) for c in rgb)
    return f'<span style="color:rgb({r},{g},{b})">&#9632;</span>'


def legend_markdown() -> str:
    cls = " ".join(f"{_swatch(c)} {t}" for c, t in zip(MAP_COLORS, ("free", "occupied", "unknown")))
    tx = " ".join(f"{_swatch(c)} {t}" for c, t in zip(
        TX_COLORS, ("outside comm square", "inside", "linked agent", "own cell")))
    return (f"**Maps** {cls} · own cell in agent colour  \n**Transmission** {tx}  \n"
            "**Scene** dark blocks known, pale blocks not yet known; thin square = comm range, "
            "thick = detection; link colour = network (its lowest agent's colour), "
            f"{_swatch((255, 215, 0))} thick yellow = maps merged this step")


_HTML_BOX = '<div style="font-size:0.875em;line-height:1.45;padding:0 0.6em 0.4em">'


def _pct(v: float) -> str:
    return f"{100.0 * v:.1f} %"


class Panels:
    """Builds every GUI element once; `update(snap)` pushes readouts, maps and plots."""

    def __init__(self, app: App, snap: Snapshot, worlds: list[str]) -> None:
        self.app = app
        gui = app.server.gui
        self.gui = gui
        s = app.session
        self._last_plot = 0.0
        self._plot_len = -1
        self._readout_cache: dict[str, str] = {}

        with gui.add_folder("Simulation"):
            # Readouts are HTML, not markdown: the browser sets innerHTML instead of re-parsing
            # markdown 5x per step.
            self.readout = gui.add_html("")
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.step = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.reset = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.speed = gui.add_slider("Speed (steps/s)", min=1, max=60, step=1, initial_value=int(s.speed))
            choices = policy_choices()
            if snap.policy not in choices:
                choices = [snap.policy, *choices]
            self.policy = gui.add_dropdown("Policy", choices, initial_value=snap.policy)
            self.world = gui.add_dropdown("World", worlds, initial_value=snap.world)
            self.case = gui.add_dropdown("Study case", ("1", "2", "3", "4"), initial_value=str(snap.study_case))
            self.seed = gui.add_number("Seed", initial_value=snap.seed, min=0, step=1)
            self.new_arena = gui.add_button("New random arena", icon=viser.Icon.DICE)

        with gui.add_folder("Communication"):
            self.all_comm = gui.add_button("All communicate now", icon=viser.Icon.BROADCAST)
            self.always = gui.add_checkbox("Always communicate", initial_value=snap.always_comm)

        with gui.add_folder("View"):
            self.overlay = gui.add_dropdown("Ground overlay", OVERLAYS, initial_value=OVERLAYS[0])
            self.overlay_agent = gui.add_dropdown("Overlay agent", snap.agents, initial_value=snap.agents[0])
            self.squares = gui.add_checkbox("Show squares", initial_value=True)
            self.scene_hz = gui.add_slider("3-D updates/s", min=SCENE_HZ_RANGE[0], max=SCENE_HZ_RANGE[1], step=1,
                                           initial_value=round(app.scene_hz),
                                           hint="while playing; readouts and maps update every step. "
                                                "1-2 if the page lags (a browser without GPU)")
            gui.add_markdown(legend_markdown())

        with gui.add_folder("Edit", expand_by_default=False):
            self.click_edits = gui.add_checkbox("Click toggles obstacles", initial_value=True)
            self.brush = gui.add_slider("Brush size", min=1, max=7, step=1, initial_value=1)
            self.drag = gui.add_checkbox("Drag starts", initial_value=False)
            self.edit_boxes = gui.add_checkbox("Edit boxes", initial_value=False,
                                               hint="TurtleBot3 world: move/rotate boxes with handles")
            self.add_box = gui.add_button("Add box", icon=viser.Icon.PLUS)
            self.box_index = gui.add_number("Box #", initial_value=0, min=0, step=1)
            self.box_w = gui.add_number("Box width (m)", initial_value=1.0, min=0.1, step=0.1)
            self.box_h = gui.add_number("Box depth (m)", initial_value=1.0, min=0.1, step=0.1)
            self.resize_box = gui.add_button("Resize box")
            self.delete_box = gui.add_button("Delete box", icon=viser.Icon.TRASH)
            self.arena_path = gui.add_text("Arena file", initial_value="arena.json", hint="TurtleBot3 world: a file, or a shipped world's name to Load: " + ", ".join(sorted(p.stem for p in (STATIC_DIR / "worlds").glob("*.json"))))
            self.save = gui.add_button("Save arena", icon=viser.Icon.DEVICE_FLOPPY)
            self.load = gui.add_button("Load arena", icon=viser.Icon.FOLDER_OPEN)
            self.download_arena = gui.add_button("Download arena", icon=viser.Icon.DOWNLOAD)
            self.upload = gui.add_upload_button("Upload arena", icon=viser.Icon.UPLOAD, mime_type="application/json")

        with gui.add_folder("Recording", expand_by_default=False):
            self.record = gui.add_checkbox("Record", initial_value=s.recorder is not None)
            self.export = gui.add_button("Export recording", icon=viser.Icon.DOWNLOAD)
            self.record_status = gui.add_markdown(self._record_text())

        with gui.add_folder("Plots"):
            h = snap.history
            series_cov = (uplot.Series(label="step"), uplot.Series(label="team", stroke="black", width=2),
                          *(uplot.Series(label=a, stroke="rgb(%d,%d,%d)" % agent_color(i), width=1)
                            for i, a in enumerate(snap.agents)))
            self.cov_plot = gui.add_uplot(self._cov_data(h), series_cov, title="coverage",
                                          scales={"x": uplot.Scale(time=False, auto=True),
                                                  "y": uplot.Scale(range=(0.0, 1.0))},
                                          legend=uplot.Legend(show=True), aspect=1.6)
            self.ds_plot = gui.add_uplot((h["step"], h["d_shared"]),
                                         (uplot.Series(label="step"),
                                          uplot.Series(label="D_shared", stroke="rgb(200,140,0)", width=2)),
                                         title="cumulative D_shared",
                                         scales={"x": uplot.Scale(time=False, auto=True)},
                                         legend=uplot.Legend(show=True), aspect=1.6)

        self.agent_readouts: list[Any] = []
        self.map_strips: list[Any] = []  # per agent: one HTML block with its three maps
        self.map_pngs: list[list[bytes]] = []  # per agent: the PNGs shown (specific, collaborative, transmission)
        self.map_changes: dict[str, int] = {}  # "agent_k/label" -> times its image was sent changed
        self.start_texts: list[Any] = []
        self.manual: list[Any] = []
        from explore_viz.env.grid import ACTION_NAMES

        self.action_names = list(ACTION_NAMES)
        for i, a in enumerate(snap.agents):
            with gui.add_folder(a, expand_by_default=True):
                self.agent_readouts.append(gui.add_html(""))
                b = gui.add_button(f"Force comm {a}", icon=viser.Icon.BROADCAST, color=None)
                b.on_click(self._force_cb(a))
                dd = gui.add_dropdown("Manual action", self.action_names,
                                      initial_value=self.action_names[s.manual_actions[a]],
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
        self._wire()

    # ----- callbacks -----
    def _wire(self) -> None:
        app, s = self.app, self.app.session
        self.play.on_click(lambda e: app.act(e.client, s.set_playing, True))
        self.pause.on_click(lambda e: app.act(e.client, s.set_playing, False))
        self.step.on_click(lambda e: app.act(e.client, app.step_once))
        self.reset.on_click(lambda e: app.act(e.client, s.reset))
        self.new_arena.on_click(lambda e: app.act(e.client, s.new_random_arena))
        self.all_comm.on_click(lambda e: app.act(e.client, app.all_comm_now))
        self.save.on_click(lambda e: app.act(e.client, app.save_arena, self.arena_path.value))
        self.load.on_click(lambda e: app.act(e.client, s.load_arena_file, self.arena_path.value))
        self.download_arena.on_click(lambda e: app.act(e.client, app.download_arena))
        self.export.on_click(lambda e: app.act(e.client, app.export_recording))
        self.add_box.on_click(lambda e: app.act(e.client, app.add_box_centre))
        self.delete_box.on_click(lambda e: app.act(e.client, s.delete_box, int(self.box_index.value)))
        self.resize_box.on_click(lambda e: app.act(e.client, app.resize_box, int(self.box_index.value),
                                                   float(self.box_w.value), float(self.box_h.value)))

        def user(fn: Any) -> Any:
            # Server-side assignments also fire on_update (client None): only act on people.
            return lambda e: None if e.client is None else fn(e)

        self.speed.on_update(user(lambda e: app.act(e.client, s.set_speed, float(self.speed.value))))
        self.scene_hz.on_update(user(lambda e: setattr(app, "scene_hz", float(self.scene_hz.value))))
        self.policy.on_update(user(lambda e: app.choose_policy(e.client, self.policy.value)))
        self.world.on_update(user(lambda e: app.act(e.client, s.set_world, self.world.value)))
        self.case.on_update(user(lambda e: app.act(e.client, s.set_study_case, int(self.case.value))))
        self.seed.on_update(user(lambda e: app.act(e.client, s.new_random_arena, int(self.seed.value))))
        self.always.on_update(user(lambda e: app.act(e.client, s.set_always_comm, self.always.value)))
        self.record.on_update(user(lambda e: app.act(e.client, app.set_recording, self.record.value)))
        self.upload.on_upload(lambda e: app.act(e.client, s.load_arena_bytes,
                                                self.upload.value.name, self.upload.value.content))

        def view_changed(e: Any) -> None:
            app.view.set_overlay(self.overlay.value, s.agents.index(self.overlay_agent.value))
            app.view.show_squares = self.squares.value
            app.view.drag_starts = self.drag.value
            app.view.edit_boxes = self.edit_boxes.value
            app.refresh(force_agents=True)

        for h in (self.overlay, self.overlay_agent, self.squares, self.drag, self.edit_boxes):
            h.on_update(view_changed)

    def _force_cb(self, agent: str) -> Any:
        return lambda e: self.app.act(e.client, self.app.session.force_comm, agent)

    def _manual_cb(self, agent: str, dd: Any) -> Any:
        def cb(e: Any) -> None:
            if e.client is not None:
                self.app.act(e.client, self.app.session.set_manual_action, agent,
                             self.action_names.index(dd.value))
        return cb

    def _start_cb(self, agent: str, text: Any) -> Any:
        def cb(e: Any) -> None:
            self.app.act(e.client, self.app.set_start_text, agent, text.value)
        return cb

    # ----- readouts -----
    def _record_text(self) -> str:
        s = self.app.session
        where = "in memory" if s.record_path is None else f"to `{s.record_path}`"
        if s.recorder is not None:
            return f"recording {where} (Export recording downloads it)"
        return "not recording" if s.last_recorder is None else f"stopped; last recording {where} can be exported"

    @staticmethod
    def _cov_data(h: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
        agents = [k for k in h if k.startswith("agent_")]
        return (h["step"], h["team"], *(h[a] for a in agents))

    def _set_html(self, key: str, handle: Any, text: str) -> None:
        if self._readout_cache.get(key) != text:
            self._readout_cache[key] = text
            handle.content = text

    def update(self, snap: Snapshot, sync_inputs: bool = False) -> None:
        status = "finished — press Reset" if snap.done else ("playing" if snap.playing else "paused")
        forced = f" · forced comm: {', '.join(snap.forced)}" if snap.forced else ""
        self._set_html("main", self.readout,
                     f"{_HTML_BOX}<b>Step</b> {snap.step} · {status}<br>\n"
                     f"<b>Team coverage</b> {_pct(snap.team_coverage)} · <b>J</b> {snap.jaccard:.3f} · "
                     f"<b>D_shared</b> {snap.d_shared}<br>\n"
                     f"<b>Edits</b> {snap.edits} · seed {snap.seed} · case {snap.study_case}{forced}</div>")
        for i, a in enumerate(snap.agents):
            y, x = snap.positions[i]
            self._set_html(a, self.agent_readouts[i],
                         f"{_HTML_BOX}{_swatch(agent_color(i))} <b>{a}</b> at ({y}, {x}) · "
                         f"network {int(snap.networks[i])}<br>\n"
                         f"coverage {_pct(snap.coverage[i])} · reward {snap.rewards[i]:+.3f} "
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
        now = time.perf_counter()
        n_hist = len(snap.history["step"])
        if n_hist != self._plot_len and (now - self._last_plot >= PLOT_PERIOD_S or n_hist < self._plot_len
                                         or not snap.playing):
            self._last_plot, self._plot_len = now, n_hist
            self.cov_plot.data = self._cov_data(snap.history)
            self.ds_plot.data = (snap.history["step"], snap.history["d_shared"])
        if sync_inputs:
            self.sync_inputs(snap)

    def sync_inputs(self, snap: Snapshot) -> None:
        """Reflect session state changed elsewhere (another tab, New random arena) in inputs."""
        self.seed.value = snap.seed
        self.speed.value = int(round(snap.speed)) if snap.speed <= 60 else 60
        for i, a in enumerate(snap.agents):
            self.manual[i].value = self.action_names[self.app.session.manual_actions[a]]
        self.case.value = str(snap.study_case)
        self.always.value = snap.always_comm
        self.world.value = snap.world
        if snap.policy in self.policy.options:
            self.policy.value = snap.policy
        self.record_status.content = self._record_text()
        self.record.value = self.app.session.recorder is not None
        for i, (y, x) in enumerate(snap.starts):
            self.start_texts[i].value = f"{y}, {x}"
