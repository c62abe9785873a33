"""Apply a slider once its value stops changing: a drag sends a value per notch, and each comm
knob restarts the episode, so only the value still there after a quiet moment is applied."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

SLIDER_QUIET_S = 0.7  # s without a new value before the last one is applied (a slow page sends ~0.4 s apart)


class Debounced:
    """`call(*args)` runs `fn(*args)` of the latest call once `quiet_s` passed without another."""

    def __init__(self, fn: Callable[..., Any], quiet_s: float = SLIDER_QUIET_S) -> None:
        self.fn = fn
        self.quiet_s = quiet_s
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None

    def call(self, *args: Any) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(self.quiet_s, self.fn, args)
            self._timer.daemon = True
            self._timer.start()

    def cancel(self) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
