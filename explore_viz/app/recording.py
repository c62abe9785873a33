"""The session's rerun recording: on or off, to a file or in memory, exportable after it stops.

One run: one Recorder, entities at the root (``/arena``, ``/agents``, ...). Several runs
(compare, fork): one Recorder per run, all of one recording id, each under ``/runs/<name>``;
run 0 writes the chosen file, the others a sibling file each (``<file>.run<k>.rrd``), merged
into the chosen file at stop. A crash leaves every run's file complete up to its last hand-off.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_bytes


def _entity_name(name: str) -> str:
    """A run name as one entity path part (rerun paths split at '/')."""
    return "".join(c if c.isalnum() or c in "-_.@" else "_" for c in name) or "run"


class SessionRecording:
    """The live Recorders (one per recorded run) of the session's `runs`; the last ones stay
    exportable. `start`, `stop`, `switch` and `rrd_bytes` take the session's `lock`; the
    session logs resets and steps holding it."""

    def __init__(self, lock: threading.RLock, runs: Iterable[Any]) -> None:
        self.lock = lock
        self.runs = runs  # the session's runs (runs.Runs: ``.name``, ``.env`` each)
        self.recorders: dict[str, Any] = {}  # run name -> live explore_viz.record.Recorder
        self.path: str | None = None  # where the current / last one writes (None: in memory)
        self.last: list[Any] = []  # the current or last Recorders (Export), run 0's first
        self._per_run = False  # entities under /runs/<name> (several runs when it started)
        self._rid = ""

    @property
    def recorder(self) -> Any:
        """Run 0's live Recorder, or None when not recording."""
        return next(iter(self.recorders.values())) if self.recorders else None

    @property
    def active(self) -> bool:
        return bool(self.recorders)

    def start(self, path: str | None = None) -> None:
        """Log every following step of every run to rerun: into `path` (.rrd) or, without one, in
        memory. The episode so far is not replayed: the recording starts at the current state."""
        from explore_viz.record import check_writable

        with self.lock:
            if self.recorders:
                return
            if path is not None:
                check_writable(path)  # bad path: UserError before anything
            runs = list(self.runs)
            self.path, self.last, self.recorders = path, [], {}
            self._per_run, self._rid = len(runs) > 1, str(uuid.uuid4())
            for run in runs:
                self._add(run)

    def switch(self, on: bool) -> None:
        """The Record checkbox: start in memory, or stop (the recording stays exportable)."""
        if not on:
            self.stop()
            return
        try:
            self.start(None)
        except ImportError as err:
            raise UserError(f"recording is not available: {err}") from err

    def _add(self, run: Any) -> Any:
        from explore_viz.record import Recorder

        k = len(self.last)
        path = self.path if self.path is None or k == 0 else f"{self.path}.run{k}.rrd"
        prefix = f"/runs/{_entity_name(run.name)}" if self._per_run or k > 0 else ""
        if prefix and any(r.entity_prefix == prefix for r in self.last):
            prefix += f"_{k}"  # two names alike once made path-safe
        rec = Recorder(path, app_id="explore-viz", entity_prefix=prefix, recording_id=self._rid)
        rec.log_reset(run.env)
        self.recorders[run.name] = rec
        self.last.append(rec)
        return rec

    def stop(self) -> None:
        """Finish the recording (file footers written; several runs merged into the chosen
        file); it stays exportable."""
        with self.lock:
            self._stop()

    def _stop(self) -> None:
        if not self.recorders:
            return
        for rec in self.recorders.values():
            rec.close()
        self.recorders = {}
        if self.path is not None and len(self.last) > 1:
            from explore_viz.record import merge_rrd

            parts = [Path(str(rec.path)) for rec in self.last]
            atomic_write_bytes(self.path, merge_rrd([p.read_bytes() for p in parts]))
            for p in parts[1:]:
                p.unlink(missing_ok=True)

    def log_reset(self, env: Any, infos: Any, runs: Any = None) -> None:
        """A new episode: run 0 on ``env`` (with ``infos``), the other ``runs`` on their envs."""
        if not self.recorders:
            return
        for k, run in enumerate(runs or [_OneRun(env)]):
            rec = self.recorders.get(run.name) if runs else self.recorder
            if rec is None:
                self._add(run)
            else:
                rec.log_reset(env if k == 0 else run.env, infos if k == 0 else None)

    def log_step(self, env: Any, actions: dict, rewards: dict, infos: dict, terms: dict, truncs: dict,
                 obs: dict, run: Any = None) -> None:
        """One step of ``run`` (default: run 0); a run not recorded yet (a fork) starts here."""
        if not self.recorders:
            return
        rec = self.recorder if run is None else self.recorders.get(run.name)
        if rec is None:
            self._add(run)  # starts at the state after this step
            return
        rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs, observations=obs)

    def rrd_bytes(self) -> bytes:
        """The current (or last finished) recording as .rrd bytes for a download."""
        with self.lock:
            return self._rrd_bytes()

    def _rrd_bytes(self) -> bytes:
        if not self.last:
            raise UserError("nothing recorded yet: switch Record on first")
        if len(self.last) == 1:
            data = self.last[0].drain_bytes()
        elif self.path is None or self.recorders:
            from explore_viz.record import merge_rrd

            pieces = [rec.drain_bytes() for rec in self.last]
            data = merge_rrd([p for p in pieces if p]) if any(pieces) else b""
        else:
            data = Path(self.path).read_bytes()  # merged at stop
        if not data:
            raise UserError("the recording is still empty")
        return data


class _OneRun:
    """The single run of a caller that passes only an env."""

    name = "run 0"

    def __init__(self, env: Any) -> None:
        self.env = env
