"""Map images for the browser: palette PNGs, upscaled with np.repeat so cells stay crisp.

viser encodes images through imageio (no OpenCV here), ~1.8 ms for a 200x200 RGB map; a
palette PNG through Pillow at compress level 1 takes ~0.25 ms, which is what lets twelve
maps update 30+ times a second. `set_png` hands the bytes to a viser image handle.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
from PIL import Image

# Cell classes in every map: 0 free, 1 occupied, 2 unknown (DESIGN.md); index 3 = marker.
MAP_COLORS = np.array([[238, 240, 244], [52, 56, 68], [150, 156, 172]], dtype=np.uint8)
# Transmission map values: 0 outside own comm square, 1 inside, 2 linked agents, 3 own cell.
TX_COLORS = np.array([[44, 48, 58], [118, 168, 222], [250, 204, 64], [232, 80, 80]], dtype=np.uint8)
AGENT_COLORS = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
    [148, 103, 189], [140, 86, 75], [227, 119, 194], [23, 190, 207],
], dtype=np.uint8)
MERGE_COLOR = (255, 215, 0)

MAP_LABELS = ("agent-specific", "collaborative", "transmission")


def agent_color(i: int) -> tuple[int, int, int]:
    c = AGENT_COLORS[i % len(AGENT_COLORS)]
    return int(c[0]), int(c[1]), int(c[2])


def upscale(index: np.ndarray, scale: int) -> np.ndarray:
    return np.repeat(np.repeat(index, scale, axis=0), scale, axis=1)


def palette_png(index: np.ndarray, palette: np.ndarray, scale: int = 4) -> bytes:
    """uint8 class image [h, w] -> PNG bytes (8-bit palette), each cell `scale` px wide."""
    big = np.ascontiguousarray(upscale(np.asarray(index, np.uint8), scale))
    img = Image.frombytes("P", (big.shape[1], big.shape[0]), big.tobytes())
    pal = np.zeros((256, 3), dtype=np.uint8)
    pal[: len(palette)] = palette
    img.putpalette(pal.ravel().tolist())
    buf = io.BytesIO()
    img.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes -> uint8 RGB [h, w, 3] (tests and checks)."""
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def map_image(map_: np.ndarray, own: tuple[int, int] | None, color: tuple[int, int, int],
              transmission: bool = False, scale: int = 4) -> bytes:
    """One agent map as shown in its GUI folder: +y up (flipped), own cell in agent colour."""
    idx = np.asarray(map_, dtype=np.uint8).copy()
    if transmission:
        pal = TX_COLORS
    else:
        pal = np.vstack([MAP_COLORS, np.array(color, dtype=np.uint8)[None]])
        if own is not None:
            idx[own[0], own[1]] = 3
    return palette_png(np.flipud(idx), pal, scale)


def set_png(handle: Any, png: bytes, shape: tuple[int, int] | None = None) -> None:
    """Give a viser GUI/scene image handle pre-encoded PNG bytes (skips its RGB re-encode).

    Falls back to the public `.image` setter if the handle's layout ever changes.
    """
    if hasattr(handle, "_impl") and hasattr(handle._impl, "props") and hasattr(handle._impl.props, "_data"):
        if getattr(handle._impl.props, "_format", "png") != "png":
            handle._format = "png"
        handle._data = png  # viser skips the message when the bytes are unchanged
        return
    handle.image = decode_png(png)
