"""Tabs that come and go leave nothing behind (issue #30: the server's RSS stayed at the most tabs
it ever served): after the connections close, no per-connection object of viser is alive, and
the app has given the freed memory back once, a quiet moment after the burst (memory.py)."""

from __future__ import annotations

import asyncio
import gc
import threading
import time

import viser
import viser.infra._infra as viser_infra
import websockets

import explore_viz.app.server as server_module
from explore_viz.app.memory import release_freed_memory
from explore_viz.app.session import Session


async def _visit(port: int) -> None:
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                  max_size=None) as ws:
        await asyncio.wait_for(ws.recv(), 30)  # the scene's backlog arrives


def _alive(cls: type) -> int:
    gc.collect()
    return sum(isinstance(o, cls) for o in gc.get_objects())


def test_connections_leave_no_state_and_the_memory_is_released(monkeypatch) -> None:
    released = threading.Event()
    calls: list[bool] = []

    def release() -> bool:
        calls.append(release_freed_memory())
        released.set()
        return calls[-1]

    monkeypatch.setattr(server_module, "release_freed_memory", release)
    monkeypatch.setattr(server_module, "TRIM_QUIET_S", 0.2)
    app = server_module.App(Session(policy="random", seed=0, grid_size=20), port=0, prepare=False)
    try:
        async def burst() -> None:
            await asyncio.gather(*(_visit(app.server.get_port()) for _ in range(20)))
        asyncio.run(burst())
        assert released.wait(30)  # a quiet moment after the last disconnect
        # On a loaded machine the burst's disconnects may straggle past the quiet time, and a
        # second release then follows the last of them: wait for it rather than count on none.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (_alive(viser_infra.WebsockClientConnection)
                                               or app.server.get_clients()):
            time.sleep(0.05)
        assert _alive(viser_infra.WebsockClientConnection) == 0 and not app.server.get_clients()
        assert 1 <= len(calls) < 20  # released after the burst, not once per connection
    finally:
        app.stop()
