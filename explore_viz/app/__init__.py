"""`explore-viz serve`: the live browser app (viser).

`run_serve(ServeArgs)` starts it; `Session` is the viser-free session logic (env, policy,
edits, overrides, history) that the app draws; `bench_app()` measures it.
"""

from explore_viz.app.layout import EditRefused
from explore_viz.app.session import Session

__all__ = ["EditRefused", "ServeArgs", "Session", "bench_app", "run_serve"]


def __getattr__(name: str):  # viser and playwright load only when the server/bench is asked for
    if name in ("ServeArgs", "run_serve", "App"):
        from explore_viz.app import server

        return getattr(server, name)
    if name == "bench_app":
        from explore_viz.app.bench import bench_app

        return bench_app
    raise AttributeError(name)
