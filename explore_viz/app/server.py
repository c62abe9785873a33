"""`explore-viz serve`: the live viser app (one shared session for every browser tab).

The panel's widgets and the scene's pointer input call the session's methods (and the view
state's) through `App.act`, which tells a refusal to the tab that asked and redraws.
Threads: viser's event loop and its callback pool (GUI/scene events) and one simulation
thread that steps while playing. Every session mutation happens under `session.lock`;
drawing happens under `render_lock`, which takes a snapshot first so two redraws can
never show states out of order. Lock order is always render_lock -> session.lock.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

import explore_viz.app.arena_files as arena_files
import explore_viz.app.viser_inbound as viser_inbound
from explore_viz.app.camera import framing
from explore_viz.app.debounce import Debounced
from explore_viz.app.geometry import BLOCK_HEIGHT
from explore_viz.app.layout import EditRefused
from explore_viz.app.memory import release_freed_memory
from explore_viz.app.panels import Panels
from explore_viz.app.policies import allow_command_line_code, policy_choices
from explore_viz.app.replies import Download, Notice
from explore_viz.app.scene import ArenaEdits, SceneView, team_key
from explore_viz.app.serve_args import DEFAULT_SCENE_HZ, ServeArgs, check_listen
from explore_viz.app.session import Session
from explore_viz.app.session_team import FLAG_LABELS, TeamSettings, team_config
from explore_viz.app.settings import checked_scene_hz
from explore_viz.app.snapshot import WORLD_GRID
from explore_viz.app.view_state import ViewState
from explore_viz.app.viser_js import SLIDER_KEYS_JS, run_on_every_tab
from explore_viz.app.warmup import warm_up
from explore_viz.app.watch import Watching, checked_watch_folder
from explore_viz.app.worlds import available_worlds
from explore_viz.env import EnvConfig
from explore_viz.env.config import check_study_case
from explore_viz.errors import UserError


MAX_DRAW_HZ = 60.0  # at most this many drawn steps per second while playing faster
SPLIT_WAIT_S = 0.004  # viser's window generator needs a moment to take the GUI window alone
TRIM_QUIET_S = 1.0  # s after the last disconnect of a burst before the freed heap is given back


class App:
    """The viser server, scene, panels and simulation thread around one `Session`; it holds the
    view state (`view_state`) and the watched training run (`watching`)."""

    def __init__(self, session: Session, host: str = "127.0.0.1", port: int = 8080,
                 record: str | None = None, scene_hz: float = DEFAULT_SCENE_HZ, watch: str | None = None,
                 prepare: bool = True) -> None:
        self.view_state = ViewState(scene_hz)
        check_listen(host, port)
        viser_inbound.install()  # junk from a tab: one log line each, not a traceback
        self.session = session
        self.server = viser.ViserServer(host=host, port=port, label="explore-viz", verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
        self.render_lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self.steps_drawn = 0
        self.scenes_drawn = 0
        self._last_scene = 0.0
        self.watching = Watching(session.reload_policy)
        self._n_runs = 1
        self._framed: dict[int, tuple[int, int, np.ndarray]] = {}  # tab -> canvas size, camera position framed
        if record is not None:
            session.recording.start(record)
        snap = session.snapshot()
        ed = session.editor
        self.view = SceneView(self.server, snap, ArenaEdits(
            self.click_cell, lambda c, agent, x, y: self.act(c, ed.set_start_at, agent, x, y),
            lambda c, i, x, y, yaw: self.act(c, ed.set_box, i, x, y, yaw),
            lambda c, y, x, dy, dx: self.act(c, ed.move_block, y, x, dy, dx),
            lambda c, cells, value: self.act(c, ed.paint_cells, cells, value)))
        self._view_version = self.view_state.version
        self.view.set_options(self.view_state.options)
        self.panels = Panels(self.server.gui, snap, self.act, session, self.view_state, self.watching,
                             available_worlds(), policy_choices(), watch)
        run_on_every_tab(self.server, SLIDER_KEYS_JS)  # arrow keys on a focused slider leave the camera be
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda client: self._framed.pop(client.client_id, None))
        self._trim = Debounced(release_freed_memory, TRIM_QUIET_S)  # off the event loop, once per burst
        viser_inbound.on_every_disconnect(self.server, self._on_disconnect)
        self.ready = threading.Event()  # the kernels are compiled: Play answers at once
        self.prepare_s: float | None = None  # how long the start-up compilation took
        if watch is not None:
            self.act(None, self.panels.lab.start_watch, watch)
        if prepare:
            self.panels.status = "preparing… (compiling the simulation; the first launch only)"
            threading.Thread(target=self._prepare, name="explore-viz-prepare", daemon=True).start()
        else:
            self.ready.set()
        self.refresh(sync_inputs=True)
        self._thread = threading.Thread(target=self._loop, name="explore-viz-sim", daemon=True)
        self._thread.start()

    def _prepare(self) -> None:
        """Compile the kernels the first Play needs (warmup), then say "ready"."""
        with self.session.lock:
            config, specs, seed = self.session.config, [r.policy_spec for r in self.session.runs], self.session.seed
        try:
            self.prepare_s = warm_up(config, specs, seed)
        finally:
            self.panels.status = "ready"
            self.ready.set()
            if not self._stop.is_set():
                self.refresh()

    def _on_connect(self, client: Any) -> None:
        """A new tab: side-by-side runs framed for its canvas (one run: the initial camera)."""
        client.camera.on_update(lambda _camera: self._on_camera(client))
        if self._n_runs > 1:
            self.frame_client(client)

    def _on_camera(self, client: Any) -> None:
        """Side by side, a tab's camera that comes back at the one-run view (its first reports can
        cross the framing on a loaded machine; a reset) or on a canvas of another size than it was
        framed for (a window resize) is framed again; a camera the user moved stays where it is."""
        if self._n_runs <= 1:
            return
        cam, initial = client.camera, self.server.initial_camera
        at_initial = (np.allclose(cam.position, initial.position, atol=1e-3)
                      and np.allclose(cam.look_at, initial.look_at, atol=1e-3))
        framed = self._framed.get(client.client_id)
        resized = (framed is not None and framed[:2] != (cam.image_width, cam.image_height)
                   and np.allclose(cam.position, framed[2], atol=1e-2))
        if at_initial or resized:
            self.frame_client(client)

    def _on_disconnect(self) -> None:
        """A tab went: viser has dropped its state (the app holds none); a quiet second after the
        last of a burst, the freed heap goes back, so RSS does not stay at the most tabs ever
        served at once (memory.py)."""
        self._trim.call()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        host = "localhost" if host in ("0.0.0.0", "::") else host
        return f"http://{host}:{self.server.get_port()}"

    # ----- drawing -----
    def refresh(self, sync_inputs: bool = False, force_agents: bool = False) -> None:
        """Redraw from a fresh snapshot.

        While playing, the 3-D scene is redrawn at most `scene_hz` times a second; readouts
        and the 12 maps every step, in a window of their own. Why: the viser client applies a
        message window that touches the scene only at its next WebGL frame, so a browser whose
        frames are slow (software WebGL) would otherwise show only one step per frame, maps
        included; GUI-only windows are applied at once.
        """
        with self.render_lock:
            snap = self.session.snapshot()
            now = time.perf_counter()
            if self.view_state.version != self._view_version:  # the View / Edit folders changed
                self._view_version = self.view_state.version
                self.view.set_options(self.view_state.options)
                force_agents = True
            if team_key(snap) != self.view.team_key:  # Settings: another team or arena size
                self.view.rebuild(snap)
                self._n_runs = 0  # frame the cameras anew below
                sync_inputs = True
            scene_due = (force_agents or sync_inputs or not snap.playing
                         or now - self._last_scene >= 1.0 / self.view_state.scene_hz)
            with self.server.atomic():  # edits, Step, paused: scene and readouts in one window
                self.panels.update(snap, sync_inputs=sync_inputs)
                if scene_due and not snap.playing:
                    self.view.update(snap, force=force_agents)
            if scene_due and snap.playing:
                self.server.flush()
                time.sleep(SPLIT_WAIT_S)  # let the GUI-only window leave before the scene one
                self.view.update(snap, force=force_agents)
            if scene_due:
                self._last_scene = now
                self.scenes_drawn += 1
            self.steps_drawn += 1
            if len(snap.runs) != self._n_runs:
                self._n_runs = len(snap.runs)
                self.frame_runs()

    def frame_runs(self) -> None:
        """Point every tab's camera so that all runs' arenas are in view left of the panel (one
        run: the initial view)."""
        if self._n_runs > 1:
            self.frame_all()
            return
        cam = self.server.initial_camera
        for c in self.server.get_clients().values():
            c.camera.position, c.camera.look_at = cam.position, cam.look_at

    def frame_all(self) -> None:
        """Every tab's camera above all runs' arenas, left of the panel."""
        for c in self.server.get_clients().values():
            self.frame_client(c)

    def scene_corners(self) -> np.ndarray:
        """float [8, 3]: the corners of all runs' arenas side by side, blocks and labels included."""
        side = self.session.config.grid_size * self.session.config.cell_size
        width = self.view.scene_width(max(1, self._n_runs))
        return np.array([(x, y, z) for x in (0.0, width) for y, z in
                         ((0.0, 0.0), (0.0, BLOCK_HEIGHT), (side, BLOCK_HEIGHT), (side + 1.2, 0.6))], float)

    def frame_client(self, c: Any) -> None:
        """One tab's camera: every run's arena and label inside its canvas, left of the panel."""
        position, look = framing(self.scene_corners(), c.camera.fov, c.camera.aspect, c.camera.image_width)
        self._framed[c.client_id] = (c.camera.image_width, c.camera.image_height, np.asarray(position, float))
        with self.server.atomic():  # one message: no half-moved camera
            c.camera.up_direction = (0.0, 0.0, 1.0)
            c.camera.position = tuple(position)
            c.camera.look_at = tuple(look)

    def wake(self) -> None:
        """Let the simulation thread see a change (playing) at once."""
        self._wake.set()

    def act(self, client: Any, fn: Callable[..., Any], *args: Any) -> Any:
        """Run `fn(*args)` for the tab `client` (None: no tab) and redraw every tab. A refusal
        (UserError) is told to that tab and changed nothing; a returned Notice is shown, a
        Download sent. Returns what `fn` returned (None when refused)."""
        try:
            out = fn(*args)
        except EditRefused as err:
            self.notify(client, "Edit refused", str(err))
            self.refresh(sync_inputs=True, force_agents=True)  # puts dragged gizmos back
            return None
        except UserError as err:
            self.notify(client, "Not possible", str(err))
            self.refresh(sync_inputs=True)  # e.g. the policy dropdown back to the running policy
            return None
        self.wake()
        self.refresh(sync_inputs=True)  # every tab's inputs show the shared state
        if isinstance(out, Notice):
            self.notify(None if out.everyone else client, out.title, out.body, color=out.color)
        elif isinstance(out, Download):
            self.server.send_file_download(out.filename, out.data, save_immediately=True)
        return out

    def notify(self, client: Any, title: str, body: str, color: str = "red") -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            c.add_notification(title, body, auto_close_seconds=8.0, color=color)

    def click_cell(self, client: Any, y: int, x: int) -> None:
        """A click on run 0's arena: toggles cells when the Edit folder says so (grid world)."""
        options = self.view_state.options
        if options.click_edits and self.session.world == WORLD_GRID:
            self.act(client, self.session.editor.toggle_cell, y, x, options.brush)

    def poll_watch(self) -> None:
        """The simulation thread, every POLL_S: a new checkpoint -> reload it, restart, notify."""
        if not self.watching.due():
            return
        notice = self.watching.poll()
        if notice is not None:
            self.notify(None, notice.title, notice.body, color=notice.color)
            self.refresh(sync_inputs=True)
        with self.render_lock:
            self.panels.lab.show_watch()

    # ----- simulation thread -----
    def _loop(self) -> None:
        s = self.session
        due = last_draw = time.perf_counter()
        while not self._stop.is_set():
            self.poll_watch()
            with s.lock:
                playing, period = s.playing, 1.0 / s.speed
            if not playing:
                self._wake.wait(0.05)
                self._wake.clear()
                due = time.perf_counter()
                continue
            now = time.perf_counter()
            if now < due:
                self._stop.wait(min(due - now, 0.05))
                continue
            try:
                stepped = s.step()
                # Faster than MAX_DRAW_HZ, only some steps are drawn: a browser cannot show more,
                # and every window it gets costs it time. The last state is always drawn.
                if s.done or not s.playing or time.perf_counter() - last_draw >= 1.0 / MAX_DRAW_HZ:
                    self.refresh()
                    last_draw = time.perf_counter()
            except Exception as err:  # keep serving; say what broke
                s.set_playing(False)
                self.notify(None, "Simulation stopped", str(err) if isinstance(err, UserError)
                            else f"{type(err).__name__}: {err}")
                continue
            due = max(due + period, time.perf_counter() - period)  # late: no catch-up burst
            if stepped and s.done:
                snap = s.snapshot()
                self.notify(None, "Episode finished",
                            f"step {snap.step}, team coverage {100 * snap.team_coverage:.1f} %", color="blue")

    def stop(self) -> None:
        self._trim.cancel()
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
        self.session.close()


def run_serve(args: ServeArgs) -> int:
    """Start the app, print its URL, serve until Ctrl-C. Returns the exit code."""
    if not 0 <= args.port <= 65535:
        raise UserError(f"port {args.port} is not in 0..65535")
    if args.study_case is not None:
        check_study_case(args.study_case, "--case")
    checked_scene_hz(args.scene_hz)
    check_listen(args.host, args.port)  # before loading anything: viser would hang on a bad one
    if args.record is not None:
        from explore_viz.record import check_writable

        check_writable(args.record)  # UserError naming the problem, before anything starts
    if args.watch is not None:
        checked_watch_folder(args.watch)  # UserError naming it, before anything starts
    allow_command_line_code([s for s in [args.policy, *(args.compare or "").split(",")] if s])
    grid_size = args.grid_size
    if args.arena is not None:  # the app takes the arena's size
        grid_size = int(arena_files.map_arena(args.arena).grid.shape[0])
    labels = FLAG_LABELS if args.arena is None else {**FLAG_LABELS, "grid_size": f"--arena {args.arena}: its side"}
    team_config(EnvConfig(), TeamSettings(args.agents, grid_size, args.comm_range, args.detection_range), labels)
    session = Session(policy=args.policy, seed=args.seed, study_case=args.study_case, n_agents=args.agents,
                      grid_size=grid_size, comm_range=args.comm_range, detection_range=args.detection_range)
    if args.arena is not None:
        session.editor.load_arena_file(args.arena)
    if args.compare is not None:
        session.runs.compare(args.compare.split(","))
    app = App(session, host=args.host, port=args.port, record=args.record, scene_hz=args.scene_hz,
              watch=args.watch)
    print(f"explore-viz: open {app.url}  (policy {session.policy_spec}, study case {session.config.study_case}; "
          "Ctrl-C stops)", flush=True)
    try:
        if not app.ready.wait(0.5):
            print("explore-viz: preparing… (compiling the simulation, the first launch only; the page says "
                  "when it is ready)", flush=True)
            app.ready.wait()
            print(f"explore-viz: ready ({app.prepare_s or 0.0:.0f} s)", flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    if not app.ready.is_set():
        # Ctrl-C while the kernels still compile: numba's compiler, in the preparing thread, must
        # not be torn down by the interpreter's exit (that aborts the process); the server is
        # stopped and nothing is left to write, so leave at once.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0
