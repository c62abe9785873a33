"""The lab bench's actions of the live app (`panels_lab.LabActions`), a mixin of `server.App`.

The host provides `session`, `act(client, fn, *args)`, `notify(client, title, body, color)`,
`refresh(sync_inputs)`, `render_lock`, `panels` and `watcher` (the TrainingWatch, or None).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from explore_viz.app.watch import POLL_S, TrainingWatch, describe, training_curve
from explore_viz.errors import UserError


class LabBenchActions:
    """Compare, fork, run selection and training-folder watching."""

    def compare(self, client: Any, specs: list[str]) -> None:
        self.act(client, self.session.compare, specs)

    def fork(self, client: Any, policy: str | None) -> None:
        self.act(client, self.session.fork, None, policy)

    def single_run(self, client: Any) -> None:
        self.act(client, self.session.single_run)

    def select_run(self, client: Any, index: int) -> None:
        self.act(client, self.session.select_run, index)

    def watch(self, client: Any, folder: str) -> None:
        """Watch a training folder: its newest policy now, and again at each new checkpoint."""
        def start() -> None:
            w = TrainingWatch(folder)
            self.session.reload_policy(str(w.folder))
            self.watcher = w
        self.act(client, start)
        if self.watcher is not None and Path(str(folder).strip()).expanduser() == self.watcher.folder:
            self._show_watch()
            self.notify(client, "Watching", f"{self.watcher.folder}: {describe(self.watcher.loaded)} loaded",
                        color="blue")

    def _show_watch(self) -> None:
        w = self.watcher
        if w is not None:
            self.panels.lab.show_training(f"watching <code>{w.folder}</code> · running {describe(w.loaded)}",
                                          training_curve(w.folder))

    def poll_watch(self) -> None:
        """The simulation thread, every POLL_S: a new checkpoint -> reload it, restart, notify."""
        w = self.watcher
        if w is None or time.perf_counter() < w.next_poll:
            return
        w.next_poll = time.perf_counter() + POLL_S
        key = w.new_checkpoint()
        if key is not None:
            try:
                self.session.reload_policy(str(w.folder))
            except UserError:
                return  # mid-write: the next poll tries again
            w.loaded = key
            self.notify(None, "Policy updated", f"{w.folder.name}: {describe(key)} loaded; the episode "
                        "restarted on the same arena", color="blue")
            self.refresh(sync_inputs=True)
        with self.render_lock:
            self._show_watch()
