"""The control panel (server.gui: one panel shared by every tab) and its live readouts.

Each widget, when a person uses it, calls one method of the session (or of its parts: runs,
editor, steering, recording) or of the view state with the widget's value, through the app's
`act(client, fn, *args)`: a refusal is told to the tab that asked and changes nothing. The
session owns the state; `update` and `sync_inputs` show it from a Snapshot.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from explore_viz.app.panels_lab import LabPanel, compare_plot_data, compare_series, runs_html
from explore_viz.app.panels_team import HTML_BOX, AgentFolders, SettingsFolder, pct, swatch
from explore_viz.app.replies import Act, Download, Notice
from explore_viz.app.scene import ARENA_DRAGS, OVERLAYS, ViewOptions
from explore_viz.app.debounce import Debounced
from explore_viz.app.settings import BRUSH_MAX, SCENE_HZ_RANGE, checked_comm
from explore_viz.app.session import Session
from explore_viz.app.session_edit import LayoutEditor
from explore_viz.app.snapshot import WORLD_GRID, Snapshot
from explore_viz.app.view_state import ViewState
from explore_viz.app.watch import Watching
from explore_viz.env.config import STUDY_CASES
from explore_viz.palette import FAILED_LINK_COLOR, MAP_COLORS, MERGE_COLOR, TX_COLORS, agent_color
from explore_viz.paths import STATIC_DIR

PLOT_PERIOD_S = 0.1  # plots redraw at most 10x a second; readouts and maps every step


COMM_LATENCY_MAX = 50  # steps (the slider; EnvConfig allows up to max_steps)
COMM_BANDWIDTH_MAX = 2500  # cells per exchange (the slider; 50 x 50 arena)
# Number inputs hold floats: viser casts what a tab sends to the widget's current type, so an
# int widget would turn a seed of 2.5 into 2 (silently) and NaN into a traceback; the server's
# checks (settings.py) refuse both with a notification.


def comm_readout(snap: Snapshot) -> str:
    """The comm knobs and what they did this episode; empty while every knob is 0 (the paper's
    instant, lossless exchange)."""
    if not snap.comm_knobs_set:
        return ""
    c = snap.config
    if not snap.comm_knobs:  # the TurtleBot3 world: the knobs are set but nothing honours them
        return "<br>\n<b>Comm</b> knobs not simulated in this world (exchanges are instant and lossless)"
    flying = 0 if snap.in_flight is None else int(snap.in_flight.sum())
    bw = c.comm_bandwidth or "all"
    return (f"<br>\n<b>Comm</b> loss {c.comm_loss:g} · latency {c.comm_latency} · bandwidth {bw} · "
            f"<b>lost links</b> {snap.lost_links} · <b>late</b> {snap.late_sent} sent, {flying} in flight")




def legend_markdown() -> str:
    """Every mark the scene and the maps draw, with its colour."""
    cls = " ".join(f"{swatch(c)} {t}" for c, t in zip(MAP_COLORS, ("free", "occupied", "unknown")))
    tx = " ".join(f"{swatch(c)} {t}" for c, t in zip(
        TX_COLORS, ("outside comm square", "inside", "linked agent", "own cell", "failed link")))
    gold, failed = swatch(MERGE_COLOR), swatch(FAILED_LINK_COLOR)
    return (f"**Maps** {cls} · own cell in agent colour  \n**Transmission** {tx}  \n"
            "**Scene** ground = the overlay's map (colours as Maps); dark blocks known, pale blocks not yet "
            "known · robot in its agent's colour, white tick = heading, name above · agent-coloured line = "
            "its path · thick square = detection range, thin square = comm range · solid line between "
            "agents = link in range (colour: its network's lowest agent) · "
            f"{gold} thick gold line = maps merged this step · {failed} dashed line = link that failed this "
            f"step (Comm loss) · {gold} gold diamonds stacked above an agent = messages on their way to it "
            "(Comm latency, one per message) · sphere with arrows = a start (Drag starts) · dots = laser "
            "hits, arrows on a box = its handle (TurtleBot3 world) · a name above an arena = its run "
            "(compare / fork)")


def _slider_speed(speed: float) -> int:
    return float(round(min(max(speed, 1.0), 60.0)))  # the slider offers 1-60; the session allows more


def comm_from_tab(session: Session, loss: Any, latency: Any, bandwidth: Any) -> None:
    """The Comm sliders' values as a tab sent them: checked first (whatever it sent), then set."""
    session.set_comm(*checked_comm(session.config, loss, latency, bandwidth))


def saved(editor: LayoutEditor, path: str) -> Notice:
    """Save arena: the file written, told to every tab."""
    p = editor.save_arena_file(Path(path).expanduser())
    return Notice("Arena saved", str(p.resolve()), color="green", everyone=True)


def record_text(snap: Snapshot) -> str:
    where = "in memory" if snap.record_path is None else f"to `{snap.record_path}`"
    if snap.recording:
        return f"recording {where} (Export recording downloads it)"
    return "not recording" if not snap.recorded else f"stopped; last recording {where} can be exported"


class Panels:
    """Builds every GUI element once; `update(snap)` pushes readouts, maps and plots."""

    def __init__(self, gui: viser.GuiApi, snap: Snapshot, act: Act, session: Session, view: ViewState,
                 watching: Watching, worlds: list[str], policies: list[str], watch: str | None = None) -> None:
        self.gui = gui
        self.act, self.session, self.view_state = act, session, view
        scene_hz, options = view.scene_hz, view.options
        self._last_plot = 0.0
        self._plot_len = -1
        self._plot_runs: list[str] = [snap.run_name]  # one run: per-agent curves; more: one curve per run
        self._readout_cache: dict[str, str] = {}
        self.status = "ready"  # the start-up compilation: "preparing…" until the kernels are in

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
            cfg = snap.config
            self.case = gui.add_dropdown("Study case", tuple(map(str, STUDY_CASES)), initial_value=str(cfg.study_case))
            self.seed = gui.add_number("Seed", initial_value=float(snap.seed), min=0, step=1)
            # The env's comm knobs (restart the episode on the same arena); bandwidth 0: unlimited.
            self.comm_loss = gui.add_slider("Comm loss", min=0.0, max=1.0, step=0.05, initial_value=cfg.comm_loss)
            self.comm_latency = gui.add_slider("Comm latency (steps)", min=0, max=COMM_LATENCY_MAX, step=1,
                                               initial_value=float(cfg.comm_latency))
            self.comm_bandwidth = gui.add_slider("Comm bandwidth (cells, 0 = all)", min=0, max=COMM_BANDWIDTH_MAX,
                                                 step=50, initial_value=float(cfg.comm_bandwidth))
            self.comm_note = gui.add_markdown("*The TurtleBot3 world does not simulate comm loss, latency or "
                                              "bandwidth yet: the Comm sliders apply to the grid world.*",
                                              visible=False)
            self.new_arena = gui.add_button("New random arena", icon=viser.Icon.DICE)

        self.settings = SettingsFolder(gui, snap, act, session)
        self.lab = LabPanel(gui, snap, act, session, watching, policies, watch)

        with gui.add_folder("Communication"):
            self.all_comm = gui.add_button("All communicate now", icon=viser.Icon.BROADCAST)
            self.always = gui.add_checkbox("Always communicate", initial_value=snap.always_comm)

        with gui.add_folder("View"):
            self.overlay = gui.add_dropdown("Ground overlay", OVERLAYS, initial_value=options.overlay)
            self.overlay_agent = gui.add_dropdown("Overlay agent", snap.agents,
                                                  initial_value=snap.agents[options.overlay_agent])
            self.squares = gui.add_checkbox("Show squares", initial_value=options.show_squares)
            self.scene_hz = gui.add_slider("3-D updates/s", min=SCENE_HZ_RANGE[0], max=SCENE_HZ_RANGE[1], step=1,
                                           initial_value=round(scene_hz),
                                           hint="while playing; readouts and maps update every step. "
                                                "1-2 if the page lags (a browser without GPU)")
            gui.add_markdown(legend_markdown())

        with gui.add_folder("Edit", expand_by_default=False):
            self.click_edits = gui.add_checkbox("Click toggles obstacles", initial_value=options.click_edits)
            self.brush = gui.add_slider("Brush size", min=1, max=BRUSH_MAX, step=1, initial_value=float(options.brush))
            self.arena_drag = gui.add_dropdown("Drag on arena", ARENA_DRAGS, initial_value=options.arena_drag,
                                               hint="grid world: drag an obstacle block as one (snapped to "
                                                    "cells), or paint / erase the cells along a drag")
            self.drag = gui.add_checkbox("Drag starts", initial_value=options.drag_starts)
            self.edit_boxes = gui.add_checkbox("Edit boxes", initial_value=options.edit_boxes,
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

        self.team = AgentFolders(gui, snap, act, session)  # the panel's last folders (rebuilt with the team)
        self._wire()

    # ----- callbacks: each widget calls one method with its value, through act -----
    def _wire(self) -> None:
        act, s, ed, vs = self.act, self.session, self.session.editor, self.view_state
        self.play.on_click(lambda e: act(e.client, s.set_playing, True))
        self.pause.on_click(lambda e: act(e.client, s.set_playing, False))
        self.step.on_click(lambda e: act(e.client, s.step_once))
        self.reset.on_click(lambda e: act(e.client, s.reset))
        self.new_arena.on_click(lambda e: act(e.client, s.new_random_arena))
        self.all_comm.on_click(lambda e: act(e.client, s.all_communicate_now))
        self.save.on_click(lambda e: act(e.client, saved, ed, self.arena_path.value))
        self.load.on_click(lambda e: act(e.client, ed.load_arena_file, Path(self.arena_path.value).expanduser()))
        self.download_arena.on_click(lambda e: act(e.client, lambda: Download("arena.json", ed.arena_json_bytes())))
        self.export.on_click(lambda e: act(e.client, lambda: Download("explore-viz.rrd", s.recording.rrd_bytes())))
        self.add_box.on_click(lambda e: act(e.client, ed.add_box))
        self.delete_box.on_click(lambda e: act(e.client, ed.delete_box, self.box_index.value))
        self.resize_box.on_click(lambda e: act(e.client, ed.resize_box, self.box_index.value, self.box_w.value,
                                               self.box_h.value))
        self.upload.on_upload(lambda e: act(e.client, ed.load_arena_bytes, self.upload.value.name,
                                            self.upload.value.content))

        def user(fn: Any) -> Any:
            # Server-side assignments also fire on_update (client None): only act on people.
            return lambda e: None if e.client is None else fn(e)

        self.speed.on_update(user(lambda e: act(e.client, s.set_speed, self.speed.value)))
        self.scene_hz.on_update(user(lambda e: act(e.client, vs.set_scene_hz, self.scene_hz.value)))
        self.policy.on_update(user(lambda e: act(e.client, s.set_policy, self.policy.value)))
        self.world.on_update(user(lambda e: act(e.client, s.set_world, self.world.value)))
        self.case.on_update(user(lambda e: act(e.client, s.set_study_case, int(self.case.value))))
        self.seed.on_update(user(lambda e: act(e.client, s.new_random_arena, self.seed.value)))
        # A drag sends every notch; each knob restarts the episode: only the value a drag stops at is
        # applied. The raw values go to the session, which checks them (a tab may send anything).
        self.comm_apply = Debounced(lambda client: act(
            client, comm_from_tab, s, self.comm_loss.value, self.comm_latency.value, self.comm_bandwidth.value))
        for h in (self.comm_loss, self.comm_latency, self.comm_bandwidth):
            h.on_update(user(lambda e: self.comm_apply.call(e.client)))
        self.always.on_update(user(lambda e: act(e.client, s.steering.set_always_comm, self.always.value)))
        self.record.on_update(user(lambda e: act(e.client, s.recording.switch, self.record.value)))
        for h in (self.overlay, self.overlay_agent, self.squares, self.drag, self.edit_boxes, self.click_edits,
                  self.brush, self.arena_drag):
            h.on_update(user(lambda e: act(e.client, vs.set_options, self.view_options(), len(self.agent_names))))

    def view_options(self) -> ViewOptions:
        return ViewOptions(overlay=self.overlay.value, overlay_agent=(self.agent_names.index(self.overlay_agent.value)
                                          if self.overlay_agent.value in self.agent_names else -1),
                           show_squares=self.squares.value, drag_starts=self.drag.value,
                           edit_boxes=self.edit_boxes.value, click_edits=self.click_edits.value,
                           brush=self.brush.value, arena_drag=self.arena_drag.value)

    # the agent folders' pieces, by their old names (tests and the benchmark read them)
    map_pngs = property(lambda self: self.team.map_pngs)
    map_strips = property(lambda self: self.team.map_strips)
    map_changes = property(lambda self: self.team.map_changes)
    agent_names = property(lambda self: self.team.agent_names)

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
                     f"{HTML_BOX}<b>Step</b> {snap.step} · {status} · <span data-status>{self.status}</span><br>\n"
                     f"<b>Team coverage</b> {pct(snap.team_coverage)} · <b>J</b> {snap.jaccard:.3f} · "
                     f"<b>D_shared</b> {snap.d_shared}<br>\n"
                     f"<b>Edits</b> {snap.edits} · seed {snap.seed} · case {snap.config.study_case}{forced}"
                     f"{comm_readout(snap)}</div>")
        self._set_html("runs", self.runs_readout, runs_html(snap))
        self.lab.update(snap)
        if snap.agents != self.team.agent_names:  # the team changed size: folders and choices anew
            self.team.rebuild(snap)
            self.overlay_agent.options = snap.agents
            self._plot_runs = []
        self.team.update(snap.runs[snap.selected])  # the agent folders show the selected run
        self._update_plots(snap)
        if sync_inputs:
            self.sync_inputs(snap)

    def show_world_controls(self, snap: Snapshot) -> None:
        """Only the running world's controls: box editing in the TurtleBot3 world, cell editing,
        random arenas and Settings in the grid world; the Comm sliders only where they work."""
        grid = snap.world == WORLD_GRID
        for h in (self.edit_boxes, self.add_box, self.box_index, self.box_w, self.box_h, self.resize_box,
                  self.delete_box):
            h.visible = not grid
        for h in (self.click_edits, self.brush, self.arena_drag, self.new_arena, self.settings.folder):
            h.visible = grid
        for h in (self.comm_loss, self.comm_latency, self.comm_bandwidth):
            h.disabled = not snap.comm_knobs
        self.comm_note.visible = not snap.comm_knobs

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
        if view.overlay_agent < len(self.agent_names):
            self.overlay_agent.value = self.agent_names[view.overlay_agent]
        self.brush.value = float(view.brush)
        self.arena_drag.value = view.arena_drag

    def sync_inputs(self, snap: Snapshot) -> None:
        """Reflect session state changed elsewhere (another tab, New random arena) in inputs."""
        self.seed.value = float(snap.seed)
        self.speed.value = _slider_speed(snap.speed)
        self.team.sync(snap)
        self.settings.sync(snap)
        self.case.value = str(snap.config.study_case)
        self.comm_loss.value = snap.config.comm_loss
        self.comm_latency.value = float(snap.config.comm_latency)
        self.comm_bandwidth.value = float(snap.config.comm_bandwidth)
        self.sync_view(self.view_state.options)
        self.always.value = snap.always_comm
        self.world.value = snap.world_choice
        if snap.policy not in self.policy.options:  # a watched training run, a folder typed in
            self.policy.options = [snap.policy, *self.policy.options]
        self.policy.value = snap.policy
        self.show_world_controls(snap)
        self.record_status.content = record_text(snap)
        self.record.value = snap.recording
