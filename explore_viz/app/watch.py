"""Watch a training run (`explore-viz train --out FOLDER`) from the app: its train.csv curve and
its policy, reloaded when a new checkpoint lands.

`train` rewrites the folder's agent_<k>.safetensors and then policy.json at every checkpoint
(each file atomically), so a checkpoint is new when policy.json's "training"."updates" (or, for
a policy without it, the file's mtime) changed. A folder caught mid-write fails to load: the
watcher keeps the old policy and tries again at the next poll.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from explore_viz.app.replies import Notice
from explore_viz.errors import UserError
from explore_viz.fileio import read_json

POLL_S = 1.0  # the app looks at the folder this often


def checked_watch_folder(folder: str | Path) -> Path:
    """The folder, when it holds a policy (policy.json); else UserError naming it."""
    text = str(folder).strip()
    if not text:
        raise UserError("Watch training run: give a train --out folder")
    p = Path(text).expanduser()
    if not p.is_dir():
        raise UserError(f"watch {p}: no such folder")
    if not (p / "policy.json").is_file():
        raise UserError(f"watch {p}: no policy.json in it yet (not a train --out folder?)")
    return p


def checkpoint_key(folder: Path) -> tuple[Any, ...] | None:
    """What names the folder's current checkpoint: ("updates", N) or ("mtime", ns); None while
    policy.json cannot be read (missing, mid-replace)."""
    path = folder / "policy.json"
    try:
        meta = read_json(path, "policy")  # bounded, regular files only
        updates = meta.get("training", {}).get("updates") if isinstance(meta, dict) else None
        if isinstance(updates, int):
            return ("updates", updates)
        return ("mtime", path.stat().st_mtime_ns)
    except (OSError, ValueError, AttributeError):
        return None


def describe(key: tuple[Any, ...] | None) -> str:
    if key is None:
        return "checkpoint"
    return f"update {key[1]}" if key[0] == "updates" else "a new checkpoint"


def training_curve(folder: Path, column: str = "ep_coverage") -> tuple[np.ndarray, np.ndarray]:
    """(update, `column`) from train.csv; rows being written or without the value are skipped."""
    xs, ys = [], []
    try:
        with open(folder / "train.csv", newline="") as f:
            for row in csv.DictReader(f):
                try:
                    xs.append(float(row["update"]))
                    ys.append(float(row[column]))
                except (KeyError, TypeError, ValueError):
                    continue
    except OSError:
        pass
    return np.asarray(xs, np.float64), np.asarray(ys, np.float64)


class TrainingWatch:
    """One watched folder; `poll()` says when its policy should be reloaded."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = checked_watch_folder(folder)
        self.loaded: tuple[Any, ...] | None = checkpoint_key(self.folder)  # what the app runs now
        self.next_poll = 0.0

    def new_checkpoint(self) -> tuple[Any, ...] | None:
        """The key of a checkpoint newer than the loaded one, else None."""
        key = checkpoint_key(self.folder)
        return key if key is not None and key != self.loaded else None


class Watching:
    """The app's watched training run (None until Watch): `reload(folder)` gives run 0 the
    folder's newest policy (the session's `reload_policy`; UserError when it cannot load)."""

    def __init__(self, reload: Callable[[str], None]) -> None:
        self.reload = reload
        self.current: TrainingWatch | None = None

    def start(self, folder: str) -> Notice:
        """Watch `folder`: its newest policy now, and again at each new checkpoint."""
        w = TrainingWatch(folder)
        self.reload(str(w.folder))
        self.current = w
        return Notice("Watching", f"{w.folder}: {describe(w.loaded)} loaded")

    def due(self) -> bool:
        """A folder is watched and POLL_S have passed since the last look (the next is scheduled)."""
        w = self.current
        if w is None or time.perf_counter() < w.next_poll:
            return False
        w.next_poll = time.perf_counter() + POLL_S
        return True

    def poll(self) -> Notice | None:
        """A new checkpoint: reload it (the episode restarts) and say so; a folder mid-write is
        tried again at the next poll."""
        w = self.current
        key = None if w is None else w.new_checkpoint()
        if w is None or key is None:
            return None
        try:
            self.reload(str(w.folder))
        except UserError:
            return None
        w.loaded = key
        return Notice("Policy updated", f"{w.folder.name}: {describe(key)} loaded; the episode restarted on the "
                      "same arena", everyone=True)

    def status(self) -> tuple[str, tuple[np.ndarray, np.ndarray]] | None:
        """What the Training run folder shows: a line and the training curve (None: nothing watched)."""
        w = self.current
        if w is None:
            return None
        return f"watching <code>{w.folder}</code> · running {describe(w.loaded)}", training_curve(w.folder)
