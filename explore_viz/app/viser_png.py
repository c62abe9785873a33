"""The one place that touches viser's private image fields (pinned: viser 1.1.1).

The ground overlay changes with every drawn step. viser's public ``handle.image = rgb`` re-encodes
the RGB array through imageio (~3.3 ms for the 400x400 overlay here); our palette PNG takes
~0.6 ms. So the already-encoded PNG is put straight into the handle's ``_data`` / ``_format``
(viser sends the message when they change). tests/test_app_viser_png.py pins the version: a new
viser must be checked against this module, and until then the public setter is the fallback.
"""

from __future__ import annotations

from typing import Any

import viser

from explore_viz.app.images import decode_png

PINNED_VISER = "1.1.1"


def _fast_path(handle: Any) -> bool:
    props = getattr(getattr(handle, "_impl", None), "props", None)
    return viser.__version__ == PINNED_VISER and hasattr(props, "_data") and hasattr(props, "_format")


def set_png(handle: Any, png: bytes) -> None:
    """Show PNG bytes in a viser scene image handle (the public setter on any other viser)."""
    if _fast_path(handle):
        if handle._impl.props._format != "png":
            handle._format = "png"
        handle._data = png  # viser skips the message when the bytes are unchanged
        return
    handle.image = decode_png(png)


def png_of(handle: Any) -> bytes:
    """The encoded image a scene image handle holds (what the browser gets)."""
    return bytes(handle._impl.props._data)
