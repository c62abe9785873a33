"""`explore-viz serve`: the live browser app (viser).

`run_serve(ServeArgs)` starts it; `Session` is the viser-free session logic (env, policy,
edits, overrides, history) that the app draws (`explore_viz.bench.app` measures it).
"""

from explore_viz.app.layout import EditRefused
from explore_viz.app.session import Session

__all__ = ["EditRefused", "ServeArgs", "Session", "run_serve"]


def __getattr__(name: str):  # viser loads only when the server is asked for
    if name in ("ServeArgs", "run_serve", "App"):
        from explore_viz.app import server

        return getattr(server, name)
    raise AttributeError(name)
