"""Recordings finish when their process ends: at interpreter exit (a script that forgot
``close()``, Ctrl-C) and on SIGTERM / SIGHUP (``kill``, a closed terminal), which would
otherwise end the process at once and leave the file without the steps not yet handed over
(the writer process, which ignores both, still writes the footer when this one is gone).

On SIGTERM/SIGHUP every open recorder is closed (all steps, footer), then the signal is
delivered again with its default action, so the process still ends the way its parent expects
(killed by that signal). A signal that arrives while this process is inside the recorder waits
until that call returns (a second one does not wait). Handlers are installed only where the default action is in effect
(an application's own handler is left alone) and only from the main thread, which is where
Python runs them.
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
from types import FrameType
from typing import Any

# Strong references: a recorder the caller dropped without close() still gets every step and its
# footer at exit (losing data to garbage collection would be worse than the memory).
_open: set[Any] = set()
pending: int | None = None  # a signal that waits for the recorder call in progress to return
_installed = False
_SIGNALS = tuple(getattr(signal, s) for s in ("SIGTERM", "SIGHUP") if hasattr(signal, s))


def add(rec: Any) -> None:
    _open.add(rec)
    _install()


def discard(rec: Any) -> None:
    _open.discard(rec)


@atexit.register
def close_all() -> None:
    for rec in list(_open):
        try:
            rec.close()
        except Exception:
            pass


def _install() -> None:
    global _installed
    if _installed or threading.current_thread() is not threading.main_thread():
        return
    _installed = True
    for sig in _SIGNALS:
        try:
            if signal.getsignal(sig) == signal.SIG_DFL:
                signal.signal(sig, _on_signal)
        except (OSError, ValueError):  # not allowed here: the writer still finishes the file
            pass


def _in_recorder(frame: FrameType | None) -> bool:
    while frame is not None:
        name = frame.f_globals.get("__name__", "")
        if name == "explore_viz.record.recorder" or name.startswith("explore_viz.record._"):
            return True
        frame = frame.f_back
    return False


def _on_signal(signum: int, frame: FrameType | None) -> None:
    global pending
    if pending is None and _in_recorder(frame):  # a block half-written: finish the call first (deliver)
        pending = signum
        return
    _finish(signum)  # (a second signal while one waits: the call may be stuck, end now)


def deliver() -> None:
    """Called as a recorder call returns: act on a signal that arrived during it."""
    global pending
    if pending is not None and threading.current_thread() is threading.main_thread():
        signum, pending = pending, None
        _finish(signum)


def _finish(signum: int) -> None:
    close_all()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)
