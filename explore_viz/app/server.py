"""`explore-viz serve`: the live viser app (one shared session for every browser tab).

Threads: viser's event loop and its callback pool (GUI/scene events) and one simulation
thread that steps while playing. Every session mutation happens under `session.lock`;
drawing happens under `render_lock`, which takes a snapshot first so two redraws can
never show states out of order. Lock order is always render_lock -> session.lock.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from explore_viz.app.panels import SCENE_HZ_RANGE, Panels
from explore_viz.app.scene import SceneView
from explore_viz.app.session import WORLD_GRID, WORLD_TURTLEBOT, EditRefused, Session
from explore_viz.errors import UserError


DEFAULT_SCENE_HZ = 10.0  # 3-D redraws per second while playing (readouts and maps: every step)
MAX_DRAW_HZ = 60.0  # at most this many drawn steps per second while playing faster
SPLIT_WAIT_S = 0.004  # viser's window generator needs a moment to take the GUI window alone


@dataclasses.dataclass
class ServeArgs:
    """Serve the live browser app."""

    host: str = "127.0.0.1"
    """Interface to bind (loopback unless asked; 0.0.0.0 exposes the app to the network)."""
    port: int = 8080
    """TCP port (0 picks a free one; a busy port makes viser try the next)."""
    policy: str | None = None
    """Policy folder, 'frontier', 'random' or 'manual' (default: policies/case4 if it exists, else frontier)."""
    record: str | None = None
    """Stream the session to this .rrd file from the start."""
    seed: int = 0
    """Seed of the first random arena and of the policy."""
    study_case: int | None = None
    """Reward study case 1-4 (default: the policy's own, else 4)."""
    scene_hz: float = DEFAULT_SCENE_HZ
    """3-D scene redraws per second while playing (1-60; readouts and maps update every step).
    1-2 keeps a browser without a GPU (software WebGL) showing every step."""


def check_scene_hz(hz: float) -> None:
    lo, hi = SCENE_HZ_RANGE
    if not lo <= hz <= hi:
        raise UserError(f"--scene-hz {hz:g} is not in {lo:g}..{hi:g} (3-D redraws per second while playing)")


def available_worlds() -> list[str]:
    try:
        from explore_viz.robots import TurtleBotEnv  # noqa: F401
    except ImportError:
        return [WORLD_GRID]
    return [WORLD_GRID, WORLD_TURTLEBOT]


class App:
    """The viser server, scene, panels and simulation thread around one `Session`."""

    def __init__(self, session: Session, host: str = "127.0.0.1", port: int = 8080,
                 record: str | None = None, scene_hz: float = DEFAULT_SCENE_HZ) -> None:
        check_scene_hz(scene_hz)
        self.session = session
        self.server = viser.ViserServer(host=host, port=port, label="explore-viz", verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
        self.render_lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self.steps_drawn = 0
        self.scenes_drawn = 0
        self.scene_hz = float(scene_hz)
        self._last_scene = 0.0
        if record is not None:
            session.start_recording(record)
        snap = session.snapshot()
        self.view = SceneView(self.server, snap, self._on_cell_click, self._on_start_drag, self._on_box_drag)
        self.panels = Panels(self, snap, available_worlds())
        self.refresh(sync_inputs=True)
        self._thread = threading.Thread(target=self._loop, name="explore-viz-sim", daemon=True)
        self._thread.start()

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
            scene_due = (force_agents or sync_inputs or not snap.playing
                         or now - self._last_scene >= 1.0 / self.scene_hz)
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

    # ----- actions from the GUI (run on viser's callback threads) -----
    def act(self, client: Any, fn: Callable[..., Any], *args: Any) -> Any:
        """Run a session action; on UserError tell that client why (nothing changed)."""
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
        self._wake.set()
        self.refresh(sync_inputs=True)  # every tab's inputs show the shared state
        return out

    def notify(self, client: Any, title: str, body: str, color: str = "red") -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            c.add_notification(title, body, auto_close_seconds=8.0, color=color)

    def step_once(self) -> None:
        with self.session.lock:
            self.session.playing = False
            if not self.session.step():
                raise UserError("the episode is over: press Reset or New random arena")

    def all_comm_now(self) -> None:
        if not self.session.all_communicate_now():
            raise UserError("the episode is over: press Reset or New random arena")

    def set_start_text(self, agent: str, text: str) -> None:
        try:
            y, x = (int(v) for v in text.replace("(", " ").replace(")", " ").replace(",", " ").split())
        except ValueError as err:
            raise EditRefused(f"start must be two integers 'y, x', got {text!r}") from err
        self.session.set_start(agent, y, x)

    def save_arena(self, path: str) -> None:
        p = self.session.save_arena_file(Path(path).expanduser())
        self.notify(None, "Arena saved", str(p.resolve()), color="green")

    def download_arena(self) -> None:
        data = self.session.arena_json_bytes()
        self.server.send_file_download("arena.json", data, save_immediately=True)

    def set_recording(self, on: bool) -> None:
        if on:
            try:
                self.session.start_recording(None)
            except ImportError as err:
                raise UserError(f"recording is not available: {err}") from err
        else:
            self.session.stop_recording()

    def choose_policy(self, client: Any, spec: str) -> None:
        """The policy dropdown: say so when the policy brings its own study case (the episode restarts)."""
        before = self.session.config.study_case
        self.act(client, self.session.set_policy, spec)
        after = self.session.config.study_case
        if after != before:
            self.notify(client, f"Study case {after}",
                        f"{spec} was trained under study case {after}: its rewards are shown and the "
                        "episode restarted. Pick another case to compare.", color="blue")

    def export_recording(self) -> None:
        data = self.session.recording_bytes()
        self.server.send_file_download("explore-viz.rrd", data, save_immediately=True)

    def _on_cell_click(self, client: Any, y: int, x: int) -> None:
        if not self.panels.click_edits.value or self.session.world != WORLD_GRID:
            return
        self.act(client, self.session.toggle_cell, y, x, int(self.panels.brush.value))

    def add_box_centre(self) -> None:
        half = self.session.config.grid_size * self.session.config.cell_size / 2
        self.session.add_box(half, half)

    def resize_box(self, index: int, w: float, h: float) -> None:
        self.session.set_box(index, None, None, w=w, h=h)

    def _on_box_drag(self, client: Any, index: int, x: float, y: float, yaw: float) -> None:
        self.act(client, self.session.set_box, index, x, y, yaw)

    def _on_start_drag(self, client: Any, agent: str, px: float, py: float) -> None:
        l = self.session.config.cell_size
        self.act(client, self.session.set_start, agent, int(py // l), int(px // l))

    # ----- simulation thread -----
    def _loop(self) -> None:
        s = self.session
        due = last_draw = time.perf_counter()
        while not self._stop.is_set():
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
                self.notify(None, "Simulation stopped", f"{type(err).__name__}: {err}")
                continue
            due = max(due + period, time.perf_counter() - period)  # late: no catch-up burst
            if stepped and s.done:
                snap = s.snapshot()
                self.notify(None, "Episode finished",
                            f"step {snap.step}, team coverage {100 * snap.team_coverage:.1f} %", color="blue")

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
        self.session.close()


def run_serve(args: ServeArgs) -> int:
    """Start the app, print its URL, serve until Ctrl-C. Returns the exit code."""
    if not 0 <= args.port <= 65535:
        raise UserError(f"port {args.port} is not in 0..65535")
    if args.study_case is not None and args.study_case not in (1, 2, 3, 4):
        raise UserError(f"unknown study case {args.study_case}: use 1, 2, 3 or 4")
    check_scene_hz(args.scene_hz)
    if args.record is not None:
        from explore_viz.record import check_writable

        check_writable(args.record)  # UserError naming the problem, before anything starts
    session = Session(policy=args.policy, seed=args.seed, study_case=args.study_case)
    app = App(session, host=args.host, port=args.port, record=args.record, scene_hz=args.scene_hz)
    print(f"explore-viz: open {app.url}  (policy {session.policy_spec}, study case {session.config.study_case}; "
          "Ctrl-C stops)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return 0
