"""Junk websocket input to the live app (issue #30): each kind leaves one log line that says what
was dropped and why, no traceback, and the server still serves a real client
(explore_viz/app/viser_inbound.py, the adapter over viser's private consumer)."""

from __future__ import annotations

import asyncio
import logging
import time

import msgspec
import pytest
import viser
import websockets

from explore_viz.app import viser_inbound
from explore_viz.app.session import Session

P = msgspec.msgpack.encode


def test_viser_is_the_version_the_adapter_was_checked_against() -> None:
    assert viser.__version__ == viser_inbound.PINNED_VISER, (
        f"viser {viser.__version__}: check explore_viz/app/viser_inbound.py against viser.infra._infra "
        "(_message_consumer, WebsockMessageHandler._handle_incoming_message), then update PINNED_VISER")


def test_other_viser_versions_are_left_as_they_are(monkeypatch) -> None:
    monkeypatch.setattr(viser, "__version__", "99.0.0")
    before = viser.infra._infra._message_consumer
    assert viser_inbound.install() is False and viser.infra._infra._message_consumer is before


@pytest.fixture(scope="module")
def app():
    from explore_viz.app.server import App

    a = App(Session(policy="random", seed=0, grid_size=20), port=0, prepare=False)
    try:
        yield a
    finally:
        a.stop()


def _junk(app) -> dict[str, tuple[bytes | str, str]]:
    """Each kind of junk and a piece of the line it must leave."""
    speed = app.panels.speed._impl.uuid  # a real slider's id
    return {
        "text frame": ("hello", "a text frame"),
        "not MessagePack": (b"\xc1\xc1\xc1", "not MessagePack"),
        "MessagePack, not a map": (P([1, 2, 3]), "a MessagePack list, not a map"),
        "no type": (P({"uuid": "x"}), "without a message type"),
        "unknown type": (P({"type": "NoSuchMessage"}), "unknown message type 'NoSuchMessage'"),
        "type not a string": (P({"type": 5}), "unknown message type 5"),
        "missing fields": (P({"type": "ViewerCameraMessage"}), "ViewerCameraMessage with missing fields"),
        "unknown field": (P({"type": "GuiUpdateMessage", "uuid": speed, "updates": {}, "zz": 1}),
                          "GuiUpdateMessage with unknown fields ['zz']"),
        "wrong field types": (P({"type": "GuiUpdateMessage", "uuid": 5, "updates": "x"}),
                              "GuiUpdateMessage whose uuid, updates are of the wrong type"),
        "truncated": (P({"type": "GuiUpdateMessage", "uuid": speed, "updates": {"value": 3}})[:-3],
                      "Input data was truncated"),
        "garbled camera": (P({"type": "ViewerCameraMessage", "wxyz": "a", "position": 1, "fov": "x", "near": 0,
                              "far": 0, "image_height": "h", "image_width": None, "look_at": [1],
                              "up_direction": []}), "ViewerCameraMessage whose wxyz, position, fov"),
        "widget lacks the property": (P({"type": "GuiUpdateMessage", "uuid": speed, "updates": {"zzz": 1}}),
                                      "GuiUpdateMessage its handler refused (AssertionError)"),
        "slider value not a number": (P({"type": "GuiUpdateMessage", "uuid": speed, "updates": {"value": "abc"}}),
                                      "could not convert string to float"),
        "enormous frame": (b"\x00" * (51 * 1024 * 1024), "a frame over the size limit"),
    }


async def _send(port: int, payload: bytes | str) -> None:
    try:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                      max_size=None) as ws:
            await ws.send(payload)
            await asyncio.wait_for(ws.wait_closed(), 0.5)  # the oversized frame closes it; the rest stay
    except asyncio.TimeoutError:
        pass
    except Exception:  # the server closed while a 51 MB frame was still on its way: the client's side
        if len(payload) < 2**20:
            raise


async def _first_message(port: int) -> bytes:
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                  max_size=None) as ws:
        return await asyncio.wait_for(ws.recv(), 30)


def _lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "explore_viz.app"]


def test_each_kind_of_junk_is_one_line_and_the_server_serves_on(app, caplog, capfd) -> None:
    caplog.set_level(logging.WARNING, logger="explore_viz.app")
    port = app.server.get_port()
    for kind, (payload, said) in _junk(app).items():
        before = len(_lines(caplog))
        asyncio.run(_send(port, payload))
        deadline = time.monotonic() + 10.0  # the server's threads log it: wait for the line, not a time
        while len(_lines(caplog)) == before and time.monotonic() < deadline:
            time.sleep(0.02)
        new = _lines(caplog)[before:]
        assert len(new) == 1 and said in new[0] and "dropped a websocket message" in new[0], (kind, new)
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err and "Traceback" not in caplog.text
    assert app.panels.speed.value == 10  # nothing junk sent changed a widget
    assert len(asyncio.run(_first_message(port))) > 0  # a real client is still answered
