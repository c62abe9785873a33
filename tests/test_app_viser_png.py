"""The adapter that puts pre-encoded PNGs into viser image handles (viser's private fields)."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from explore_viz.app import viser_png
from explore_viz.app.images import decode_png, palette_png
from explore_viz.palette import MAP_COLORS


def test_viser_is_the_version_the_adapter_was_checked_against() -> None:
    assert viser.__version__ == viser_png.PINNED_VISER, (
        f"viser {viser.__version__}: check explore_viz/app/viser_png.py against its image handle, "
        "then update PINNED_VISER")


@pytest.fixture
def image_handle():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server.scene.add_image("/img", np.zeros((2, 2, 3), np.uint8), 1.0, 1.0, format="png")
    finally:
        server.stop()


def _classes() -> np.ndarray:
    idx = np.full((5, 5), 2, np.uint8)
    idx[0, :] = 1
    idx[2, 2] = 0
    return idx


def test_set_png_hands_over_the_bytes_unchanged(image_handle) -> None:
    png = palette_png(_classes(), MAP_COLORS, scale=2)
    viser_png.set_png(image_handle, png)
    assert viser_png.png_of(image_handle) == png  # no re-encode
    assert image_handle._impl.props._format == "png"


def test_other_viser_versions_use_the_public_setter(image_handle, monkeypatch) -> None:
    monkeypatch.setattr(viser, "__version__", "99.0.0")
    png = palette_png(_classes(), MAP_COLORS, scale=2)
    viser_png.set_png(image_handle, png)
    assert np.array_equal(image_handle.image, decode_png(png))  # set through `.image`
    assert np.array_equal(decode_png(viser_png.png_of(image_handle)), decode_png(png))
