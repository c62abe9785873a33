"""The one place that touches viser's private websocket internals (pinned: viser 1.1.1).

viser reads every frame a tab sends with `viser.infra._infra._message_consumer`, which asserts a
binary frame and decodes it with `Message.deserialize`; any junk (a text frame, bytes that are
not MessagePack, a map without a known "type", missing or mistyped fields) raises there and
websockets logs a traceback as it drops the connection. A message that decodes but breaks its
handler (a GUI update of a property the widget lacks, a slider value "abc") raises in a task
of viser's event loop: another traceback. `install()` replaces the consumer with one that checks
each frame first and drops junk with one log line (what was dropped and why, the connection
stays open), and wraps the handlers so that a failing one logs one line too.
`on_every_disconnect` hooks the end of every connection (memory.py's release after it).
tests/test_app_junk_input.py pins the version: a new viser must be checked against this module;
until then `install()` leaves viser as it is.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import types
import typing
from collections.abc import Callable
from typing import Any

import msgspec
import viser
import viser.infra._infra as viser_infra
import websockets.exceptions
from viser.infra._messages import Message

PINNED_VISER = "1.1.1"
LOG = logging.getLogger("explore_viz.app")
SHOWN = 80  # characters of a dropped value quoted in the log line


def dropped(source: str, what: str) -> None:
    """The one line a dropped websocket message leaves (`source`: the tab that sent it)."""
    LOG.warning("explore-viz: dropped a websocket message from %s: %s", source, what)


def _peer(websocket: Any) -> str:
    host, port = (tuple(websocket.remote_address or ()) + ("?", "?"))[:2]
    return f"{host}:{port}"


def _fits(value: Any, annotation: Any) -> bool:
    """`value` (decoded MessagePack) can stand for `annotation` the way viser's deserializer
    reads it (numbers for floats, lists for tuples); annotations this does not know pass."""
    if annotation is Any or annotation is typing.Any:
        return True
    if annotation is float:
        return isinstance(value, (int, float))
    if annotation is int:  # viser casts a JavaScript number with int()
        return isinstance(value, (int, float)) and value == value and abs(value) != float("inf")
    if annotation in (str, bool, bytes):
        return isinstance(value, annotation)
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, a) for a in args)
    if origin is typing.Literal:
        return value in args
    if annotation is type(None):
        return value is None
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_fits(v, args[0]) for v in value)
        return len(args) == len(value) and all(_fits(v, a) for v, a in zip(value, args))
    if origin in (list, typing.List):
        return isinstance(value, (list, tuple)) and all(_fits(v, args[0]) for v in value) if args else True
    if origin in (dict, typing.Dict):
        return isinstance(value, dict)
    return True


@functools.lru_cache(maxsize=None)  # per message type, not per frame: get_type_hints is slow
def _fields(message_type: type) -> tuple[dict[str, Any], frozenset[str]]:
    """(field name -> annotation, the fields a message must carry) of a viser message type."""
    hints = typing.get_type_hints(message_type)
    fields = dataclasses.fields(message_type)
    required = frozenset(f.name for f in fields if f.init and f.default is dataclasses.MISSING
                         and f.default_factory is dataclasses.MISSING)
    return {f.name: hints.get(f.name, Any) for f in fields}, required


def read_frame(raw: Any, message_class: type[Message] = Message) -> tuple[Message | None, str]:
    """The message of one websocket frame, or (None, why it is junk)."""
    if not isinstance(raw, bytes):
        return None, f"a text frame ({len(raw)} characters), not a binary one"
    try:
        mapping = msgspec.msgpack.decode(raw)
    except msgspec.DecodeError as err:
        return None, f"{len(raw)} bytes that are not MessagePack ({err})"
    if not isinstance(mapping, dict):
        return None, f"a MessagePack {type(mapping).__name__}, not a map"
    name = mapping.get("type")
    known = message_class._subclass_from_type_string()
    if not isinstance(name, str) or name not in known:
        return None, "a map without a message type" if name is None else f"unknown message type {name!r:.{SHOWN}}"
    fields, required = _fields(known[name])
    body = {k: v for k, v in mapping.items() if k != "type"}
    missing, unknown = sorted(required - body.keys()), sorted(str(k) for k in body.keys() - fields.keys())
    if missing or unknown:
        return None, (f"a {name} with missing fields {missing}" if missing else
                      f"a {name} with unknown fields {unknown}")
    wrong = [k for k, v in body.items() if not _fits(v, fields[k])]
    if wrong:
        return None, f"a {name} whose {', '.join(wrong)} {'is' if len(wrong) == 1 else 'are'} of the wrong type"
    try:
        return message_class.deserialize(raw), ""
    except Exception as err:  # whatever else viser's reader refuses: one line, not a traceback
        return None, f"a {name} viser cannot read ({type(err).__name__}: {str(err):.{SHOWN}})"


async def _checked_consumer(websocket: Any, handle_message: Callable[[Message], None],
                            message_class: type[Message]) -> None:
    """viser's consumer loop, junk dropped with one line each (replaces _message_consumer)."""
    while True:
        try:
            raw = await websocket.recv()
        except websockets.exceptions.ConnectionClosedError as err:
            if err.sent is not None and err.sent.code == 1009:  # websockets refused an oversized frame
                dropped(_peer(websocket), "a frame over the size limit (the connection is closed)")
            raise
        message, why = read_frame(raw, message_class)
        if message is None:
            dropped(_peer(websocket), why)
            continue
        handle_message(message)


def _guarded(handle: Callable[..., Any]) -> Callable[..., Any]:
    """A message handler whose failure is one log line, not a task traceback."""
    @functools.wraps(handle)
    async def guarded(self: Any, client_id: Any, message: Any) -> None:
        try:
            await handle(self, client_id, message)
        except Exception as err:
            why = f"{type(err).__name__}: {str(err):.{SHOWN}}" if str(err) else type(err).__name__
            dropped(f"client {client_id}", f"a {type(message).__name__} its handler refused ({why})")
    guarded.explore_viz_guarded = True  # type: ignore[attr-defined]
    return guarded


def on_every_disconnect(server: viser.ViserServer, callback: Callable[[], None]) -> bool:
    """`callback()` on the event loop each time a websocket connection ends, a tab's or not
    (viser's public on_client_disconnect fires only for tabs that sent their camera). False,
    and nothing registered, on a viser other than the pinned one."""
    ws = server._websock_server
    if viser.__version__ != PINNED_VISER:
        return False
    ws.on_client_disconnect(lambda connection: callback())
    return True


def install() -> bool:
    """Put the checks into viser (once; every server of this process). False, and viser left as
    it is, on a viser other than the pinned one."""
    if viser.__version__ != PINNED_VISER:
        return False
    viser_infra._message_consumer = _checked_consumer
    handler = viser_infra.WebsockMessageHandler
    if not getattr(handler._handle_incoming_message, "explore_viz_guarded", False):
        handler._handle_incoming_message = _guarded(handler._handle_incoming_message)
    return True
