"""The session's rerun recording: on or off, to a file or in memory, exportable after it stops."""

from __future__ import annotations

from typing import Any

from explore_viz.errors import UserError


class SessionRecording:
    """At most one live Recorder; the last one stays exportable. The caller holds the session lock."""

    def __init__(self) -> None:
        self.recorder: Any = None  # the live explore_viz.record.Recorder, or None
        self.path: str | None = None  # where the current / last one writes (None: in memory)
        self.last: Any = None  # the current or last Recorder (Export)

    @property
    def active(self) -> bool:
        return self.recorder is not None

    def start(self, env: Any, path: str | None) -> None:
        """Log every following step to rerun; the recording starts at the current state."""
        if self.recorder is not None:
            return
        from explore_viz.record import Recorder

        rec = Recorder(path, app_id="explore-viz")  # bad path: UserError before anything
        rec.log_reset(env)
        self.recorder, self.path, self.last = rec, path, rec

    def stop(self) -> None:
        """Finish the recording (file footer written); it stays exportable."""
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None

    def log_reset(self, env: Any, infos: Any) -> None:
        if self.recorder is not None:
            self.recorder.log_reset(env, infos)

    def log_step(self, env: Any, actions: dict, rewards: dict, infos: dict, terms: dict, truncs: dict,
                 obs: dict) -> None:
        if self.recorder is not None:
            self.recorder.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs,
                                   observations=obs)

    def rrd_bytes(self) -> bytes:
        """The current (or last finished) recording as .rrd bytes for a download."""
        if self.last is None:
            raise UserError("nothing recorded yet: switch Record on first")
        data = self.last.drain_bytes()
        if not data:
            raise UserError("the recording is still empty")
        return data
