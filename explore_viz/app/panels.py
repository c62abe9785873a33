"""The control panel (server.gui: one panel shared by every tab) and its live readouts.

The panel knows the app only through `PanelActions`: each widget, when a person uses it, calls
one action with the tab that asked and the widget's value. The app owns the state; `update`
and `sync_inputs` show it from a Snapshot.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np
import viser
import viser.uplot as uplot

from explore_viz.app.images import MAP_LABELS, map_image, map_strip_html
from explore_viz.app.panels_lab import LabActions, LabPanel, compare_plot_data, compare_series, runs_html
from explore_viz.app.scene import ARENA_DRAGS, OVERLAYS, ViewOptions
from explore_viz.app.settings import SCENE_HZ_RANGE
from explore_viz.app.snapshot import Snapshot
from explore_viz.env.config import STUDY_CASES
from explore_viz.env.grid import ACTION_NAMES
from explore_viz.palette import MAP_COLORS, MERGE_COLOR, TX_COLORS, agent_color
from explore_viz.paths import STATIC_DIR

PLOT_PERIOD_S = 0.1  # plots redraw at most 10x a second; readouts and maps every step


class PanelActions(LabActions, Protocol):
    """What the panel's widgets ask for. `client` is the tab that asked; a refused request is
    told to that tab and changes nothing."""

    def play(self, client: Any, on: bool) -> None: ...
    def step(self, client: Any) -> None: ...
    def reset(self, client: Any) -> None: ...
    def new_arena(self, client: Any, seed: Any = None) -> None: ...
    def set_speed(self, client: Any, steps_per_s: Any) -> None: ...
    def choose_policy(self, client: Any, spec: str) -> None: ...
    def set_world(self, client: Any, world: str) -> None: ...
    def set_study_case(self, client: Any, case: int) -> None: ...
    def set_comm(self, client: Any, loss: Any = None, latency: Any = None, bandwidth: Any = None) -> None: ...
    def all_communicate(self, client: Any) -> None: ...
    def set_always_comm(self, client: Any, on: bool) -> None: ...
    def force_comm(self, client: Any, agent: str) -> None: ...
    def set_manual_action(self, client: Any, agent: str, action: int) -> None: ...
    def set_start_text(self, client: Any, agent: str, text: str) -> None: ...
    def set_view(self, client: Any, options: ViewOptions) -> None: ...
    def set_scene_hz(self, client: Any, hz: Any) -> None: ...
    def add_box(self, client: Any) -> None: ...
    def resize_box(self, client: Any, index: Any, w: Any, h: Any) -> None: ...
    def delete_box(self, client: Any, index: Any) -> None: ...
    def save_arena(self, client: Any, path: str) -> None: ...
    def load_arena(self, client: Any, path: str) -> None: ...
    def download_arena(self, client: Any) -> None: ...
    def upload_arena(self, client: Any, name: str, content: bytes) -> None: ...
    def set_recording(self, client: Any, on: bool) -> None: ...
    def export_recording(self, client: Any) -> None: ...


COMM_LATENCY_MAX = 50  # steps (the slider; EnvConfig allows up to max_steps)
COMM_BANDWIDTH_MAX = 2500  # cells per exchange (the slider; 50 x 50 arena)
BRUSH_MAX = 7  # the brush slider's largest square (cells)
# Number inputs hold floats: viser casts what a tab sends to the widget's current type, so an
# int widget would turn a seed of 2.5 into 2 (silently) and NaN into a traceback; the server's
# checks (settings.py) refuse both with a notification.


def comm_readout(snap: Snapshot) -> str:
    """The comm knobs and what they did this episode; empty while every knob is 0 (the paper's
    instant, lossless exchange)."""
    if not (snap.comm_loss or snap.comm_latency or snap.comm_bandwidth):
        return ""
    flying = 0 if snap.in_flight is None else int(snap.in_flight.sum())
    bw = snap.comm_bandwidth or "all"
    return (f"<br>\n<b>Comm</b> loss {snap.comm_loss:g} · latency {snap.comm_latency} · bandwidth {bw} · "
            f"<b>lost links</b> {snap.lost_links} · <b>late</b> {snap.late_sent} sent, {flying} in flight")


def _swatch(rgb: Any) -> str:
    r, g, b = (int(c) for c in rgb)
    return f'<span style="color:rgb({r},{g},{b})">&#9632;</span>'


def legend_markdown() -> str:
    cls = " ".join(f"{_swatch(c)} {t}" for c, t in zip(MAP_COLORS, ("free", "occupied", "unknown")))
    tx = " ".join(f"{_swatch(c)} {t}" for c, t in zip(
        TX_COLORS, ("outside comm square", "inside", "linked agent", "own cell", "failed link")))
    return (f"**Maps** {cls} · own cell in agent colour  \n**Transmission** {tx}  \n"
            "**Scene** dark blocks known, pale blocks not yet known; thin square = comm range, "
            "thick = detection; link colour = network (its lowest agent's colour), "
            f"{_swatch(MERGE_COLOR)} thick yellow = maps merged this step")


_HTML_BOX = '<div style="font-size:0.875em;line-height:1.45;padding:0 0.6em 0.4em">'


def _pct(v: float) -> str:
    return f"{100.0 * v:.1f} %"


def _slider_speed(speed: float) -> int:
    return float(round(min(max(speed, 1.0), 60.0)))  # the slider offers 1-60; the session allows more


def record_text(snap: Snapshot) -> str:
    where = "in memory" if snap.record_path is None else f"to `{snap.record_path}`"
    if snap.recording:
        return f"recording {where} (Export recording downloads it)"
    return "not recording" if not snap.recorded else f"stopped; last recording {where} can be exported"


class Panels:
    """Builds every GUI element once; `update(snap)` pushes readouts, maps and plots."""

    def __init__(self, gui: viser.GuiApi, snap: Snapshot, actions: PanelActions, worlds: list[str],
                 policies: list[str], scene_hz: float, view: ViewOptions, watch: str | None = None) -> None:
        self.gui = gui
        self.actions = actions
        self._last_plot = 0.0
        self._plot_len = -1
        self._plot_runs: list[str] = [snap.run_name]  # one run: per-agent curves; more: one curve per run
        self._readout_cache: dict[str, str] = {}

        with gui.add_folder("Simulation"):
            # Readouts are HTML, not markdown: the browser sets innerHTML instead of re-parsing
            # markdown 5x per step.
            self.readout = gui.add_html("")
            self.runs_readout = gui.add_html("")  # compare / fork: one line per run
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.step = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT)
            self.reset = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.speed = gui.add_slider("Speed (steps/s)", min=1, max=60, step=1, initial_value=_slider_speed(snap.speed))
            choices = policies if snap.policy in policies else [snap.policy, *policies]
            self.policy = gui.add_dropdown("Policy", choices, initial_value=snap.policy)
            self.world = gui.add_dropdown("World", worlds, initial_value=snap.world_choice)
            self.case = gui.add_dropdown("Study case", tuple(map(str, STUDY_CASES)), initial_value=str(snap.study_case))
            self.seed = gui.add_number("Seed", initial_value=float(snap.seed), min=0, step=1)
            # The env's comm knobs (restart the episode on the same arena); bandwidth 0: unlimited.
            self.comm_loss = gui.add_slider("Comm loss", min=0.0, max=1.0, step=0.05, initial_value=snap.comm_loss)
            self.comm_latency = gui.add_slider("Comm latency (steps)", min=0, max=COMM_LATENCY_MAX, step=1,
                                               initial_value=float(snap.comm_latency))
            self.comm_bandwidth = gui.add_slider("Comm bandwidth (cells, 0 = all)", min=0, max=COMM_BANDWIDTH_MAX,
                                                 step=50, initial_value=float(snap.comm_bandwidth))
            self.new_arena = gui.add_button("New random arena", icon=viser.Icon.DICE)

        self.lab = LabPanel(gui, snap, actions, policies, watch)

        with gui.add_folder("Communication"):
            self.all_comm = gui.add_button("All communicate now", icon=viser.Icon.BROADCAST)
            self.always = gui.add_checkbox("Always communicate", initial_value=snap.always_comm)

        with gui.add_folder("View"):
            self.overlay = gui.add_dropdown("Ground overlay", OVERLAYS, initial_value=view.overlay)
            self.overlay_agent = gui.add_dropdown("Overlay agent", snap.agents, initial_value=snap.agents[view.overlay_agent])
            self.squares = gui.add_checkbox("Show squares", initial_value=view.show_squares)
            self.scene_hz = gui.add_slider("3-D updates/s", min=SCENE_HZ_RANGE[0], max=SCENE_HZ_RANGE[1], step=1,
                                           initial_value=round(scene_hz),
                                           hint="while playing; readouts and maps update every step. "
                                                "1-2 if the page lags (a browser without GPU)")
            gui.add_markdown(legend_markdown())

        with gui.add_folder("Edit", expand_by_default=False):
            self.click_edits = gui.add_checkbox("Click toggles obstacles", initial_value=view.click_edits)
            self.brush = gui.add_slider("Brush size", min=1, max=BRUSH_MAX, step=1, initial_value=float(view.brush))
            self.arena_drag = gui.add_dropdown("Drag on arena", ARENA_DRAGS, initial_value=view.arena_drag,
                                               hint="grid world: drag an obstacle block as one (snapped to "
                                                    "cells), or paint / erase the cells along a drag")
            self.drag = gui.add_checkbox("Drag starts", initial_value=view.drag_starts)
            self.edit_boxes = gui.add_checkbox("Edit boxes", initial_value=view.edit_boxes,
                                               hint="TurtleBot3 world: move/rotate boxes with handles")
            self.add_box = gui.add_button("Add box", icon=viser.Icon.PLUS)
            self.box_index = gui.add_number("Box #", initial_value=0, min=0, step=1)
            self.box_w = gui.add_number("Box width (m)", initial_value=1.0, min=0.1, step=0.1)
            self.box_h = gui.add_number("Box depth (m)", initial_value=1.0, min=0.1, step=0.1)
            self.resize_box = gui.add_button("Resize box")
            self.delete_box = gui.add_button("Delete box", icon=viser.Icon.TRASH)
            self.arena_path = gui.add_text("Arena file", initial_value="arena.json", hint="an arena .json, or a ROS map .yaml beside its image (Save writes a map_server pair); "
                                           "TurtleBot3 world: a file, a map .yaml, or a shipped world's name to Load: " + ", ".join(sorted(p.stem for p in (STATIC_DIR / "worlds").glob("*.json"))))
            self.save = gui.add_button("Save arena", icon=viser.Icon.DEVICE_FLOPPY)
            self.load = gui.add_button("Load arena", icon=viser.Icon.FOLDER_OPEN)
            self.download_arena = gui.add_button("Download arena", icon=viser.Icon.DOWNLOAD)
            self.upload = gui.add_upload_button("Upload arena", icon=viser.Icon.UPLOAD, mime_type="application/json")

        with gui.add_folder("Recording", expand_by_default=False):
            self.record = gui.add_checkbox("Record", initial_value=snap.recording)
            self.export = gui.add_button("Export recording", icon=viser.Icon.DOWNLOAD)
            self.record_status = gui.add_markdown(record_text(snap))

        with gui.add_folder("Plots"):
            h = snap.history
            series_cov = self._agent_series(snap.agents)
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
        self.action_names = list(ACTION_NAMES)
        self.agent_names = list(snap.agents)
        for i, a in enumerate(snap.agents):
            with gui.add_folder(a, expand_by_default=True):
                self.agent_readouts.append(gui.add_html(""))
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
        self._wire()

    # ----- callbacks: each widget calls one action with its value -----
    def _wire(self) -> None:
        act = self.actions
        self.play.on_click(lambda e: act.play(e.client, True))
        self.pause.on_click(lambda e: act.play(e.client, False))
        self.step.on_click(lambda e: act.step(e.client))
        self.reset.on_click(lambda e: act.reset(e.client))
        self.new_arena.on_click(lambda e: act.new_arena(e.client))
        self.all_comm.on_click(lambda e: act.all_communicate(e.client))
        self.save.on_click(lambda e: act.save_arena(e.client, self.arena_path.value))
        self.load.on_click(lambda e: act.load_arena(e.client, self.arena_path.value))
        self.download_arena.on_click(lambda e: act.download_arena(e.client))
        self.export.on_click(lambda e: act.export_recording(e.client))
        self.add_box.on_click(lambda e: act.add_box(e.client))
        self.delete_box.on_click(lambda e: act.delete_box(e.client, self.box_index.value))
        self.resize_box.on_click(lambda e: act.resize_box(e.client, self.box_index.value, self.box_w.value,
                                                          self.box_h.value))
        self.upload.on_upload(lambda e: act.upload_arena(e.client, self.upload.value.name,
                                                         self.upload.value.content))

        def user(fn: Any) -> Any:
            # Server-side assignments also fire on_update (client None): only act on people.
            return lambda e: None if e.client is None else fn(e)

        self.speed.on_update(user(lambda e: act.set_speed(e.client, self.speed.value)))
        self.scene_hz.on_update(user(lambda e: act.set_scene_hz(e.client, self.scene_hz.value)))
        self.policy.on_update(user(lambda e: act.choose_policy(e.client, self.policy.value)))
        self.world.on_update(user(lambda e: act.set_world(e.client, self.world.value)))
        self.case.on_update(user(lambda e: act.set_study_case(e.client, int(self.case.value))))
        self.seed.on_update(user(lambda e: act.new_arena(e.client, self.seed.value)))
        self.comm_loss.on_update(user(lambda e: act.set_comm(e.client, loss=float(self.comm_loss.value))))
        self.comm_latency.on_update(user(lambda e: act.set_comm(e.client, latency=self.comm_latency.value)))
        self.comm_bandwidth.on_update(user(lambda e: act.set_comm(e.client, bandwidth=self.comm_bandwidth.value)))
        self.always.on_update(user(lambda e: act.set_always_comm(e.client, self.always.value)))
        self.record.on_update(user(lambda e: act.set_recording(e.client, self.record.value)))
        for h in (self.overlay, self.overlay_agent, self.squares, self.drag, self.edit_boxes, self.click_edits,
                  self.brush, self.arena_drag):
            h.on_update(user(lambda e: act.set_view(e.client, self.view_options())))

    def view_options(self) -> ViewOptions:
        return ViewOptions(overlay=self.overlay.value, overlay_agent=(self.agent_names.index(self.overlay_agent.value)
                                          if self.overlay_agent.value in self.agent_names else -1),
                           show_squares=self.squares.value, drag_starts=self.drag.value,
                           edit_boxes=self.edit_boxes.value, click_edits=self.click_edits.value,
                           brush=self.brush.value, arena_drag=self.arena_drag.value)

    def _force_cb(self, agent: str) -> Any:
        return lambda e: self.actions.force_comm(e.client, agent)

    def _manual_cb(self, agent: str, dd: Any) -> Any:
        def cb(e: Any) -> None:
            if e.client is not None:
                self.actions.set_manual_action(e.client, agent, self.action_names.index(dd.value))
        return cb

    def _start_cb(self, agent: str, text: Any) -> Any:
        return lambda e: self.actions.set_start_text(e.client, agent, text.value)

    # ----- readouts -----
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
        chosen = snap.runs[snap.selected].forced
        forced = f" · forced comm: {', '.join(chosen)}" if chosen else ""
        self._set_html("main", self.readout,
                     f"{_HTML_BOX}<b>Step</b> {snap.step} · {status}<br>\n"
                     f"<b>Team coverage</b> {_pct(snap.team_coverage)} · <b>J</b> {snap.jaccard:.3f} · "
                     f"<b>D_shared</b> {snap.d_shared}<br>\n"
                     f"<b>Edits</b> {snap.edits} · seed {snap.seed} · case {snap.study_case}{forced}"
                     f"{comm_readout(snap)}</div>")
        self._set_html("runs", self.runs_readout, runs_html(snap))
        self.lab.update(snap)
        main, snap = snap, snap.runs[snap.selected]  # the agent folders show the selected run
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
        snap = main
        self._update_plots(snap)
        if sync_inputs:
            self.sync_inputs(snap)

    def _update_plots(self, snap: Snapshot) -> None:
        now = time.perf_counter()
        names = [r.run_name for r in snap.runs]
        n_hist = max(len(r.history["step"]) for r in snap.runs)
        changed = names != self._plot_runs
        if not changed and (n_hist == self._plot_len or not (
                now - self._last_plot >= PLOT_PERIOD_S or n_hist < self._plot_len or not snap.playing)):
            return
        self._last_plot, self._plot_len = now, n_hist
        if len(names) == 1:
            if changed:
                self.cov_plot.series = self._agent_series(snap.agents)
                self.ds_plot.series = (uplot.Series(label="step"),
                                       uplot.Series(label="D_shared", stroke="rgb(200,140,0)", width=2))
            self.cov_plot.data = self._cov_data(snap.history)
            self.ds_plot.data = (snap.history["step"], snap.history["d_shared"])
        else:
            cov, ds = compare_plot_data(snap)
            if changed:
                self.cov_plot.series = compare_series(names, "team")
                self.ds_plot.series = compare_series(names, "D_shared")
            self.cov_plot.data, self.ds_plot.data = cov, ds
        self._plot_runs = names

    @staticmethod
    def _agent_series(agents: list[str]) -> tuple[uplot.Series, ...]:
        return (uplot.Series(label="step"), uplot.Series(label="team", stroke="black", width=2),
                *(uplot.Series(label=a, stroke="rgb(%d,%d,%d)" % agent_color(i), width=1)
                  for i, a in enumerate(agents)))

    def sync_view(self, view: ViewOptions) -> None:
        """The View / Edit widgets back to the options in effect (after a refused change)."""
        self.overlay.value = view.overlay
        self.overlay_agent.value = self.agent_names[view.overlay_agent]
        self.brush.value = float(view.brush)
        self.arena_drag.value = view.arena_drag

    def sync_inputs(self, snap: Snapshot) -> None:
        """Reflect session state changed elsewhere (another tab, New random arena) in inputs."""
        self.seed.value = float(snap.seed)
        self.speed.value = _slider_speed(snap.speed)
        for i, a in enumerate(snap.agents):
            self.manual[i].value = self.action_names[snap.manual_actions[i]]
        self.case.value = str(snap.study_case)
        self.comm_loss.value = snap.comm_loss
        self.comm_latency.value = float(snap.comm_latency)
        self.comm_bandwidth.value = float(snap.comm_bandwidth)
        self.always.value = snap.always_comm
        self.world.value = snap.world_choice
        if snap.policy in self.policy.options:
            self.policy.value = snap.policy
        self.record_status.content = record_text(snap)
        self.record.value = snap.recording
        for i, (y, x) in enumerate(snap.starts):
            self.start_texts[i].value = f"{y}, {x}"
