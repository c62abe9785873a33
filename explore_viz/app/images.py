"""Map images for the browser: palette PNGs that keep every cell crisp.

viser encodes images through imageio (no OpenCV here), ~1.8 ms for a 200x200 RGB map; a
palette PNG through Pillow at compress level 1 takes ~0.25 ms (200x200) or ~0.05 ms (50x50).
- 3-D textures are filtered linearly by viser, so the ground overlay is upscaled with np.repeat
  and handed to a viser image handle (`viser_png.set_png`).
- The GUI panel maps are 1 px per cell and scaled up by the browser with
  ``image-rendering: pixelated`` (`map_strip_html`): an agent's three maps go out as one HTML
  block. Measured in headless Chromium here: twelve viser image components cost ~1.5 ms of the
  page's main thread per image update (blob URL, two decodes, two React renders), ~18 ms a
  step; the four HTML blocks cost almost nothing next to that.
"""

from __future__ import annotations

import base64
import html
import io

import numpy as np
from PIL import Image

from explore_viz.palette import MAP_COLORS, TX_COLORS

MAP_LABELS = ("agent-specific", "collaborative", "transmission")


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


def map_strip_html(pngs: list[bytes], labels: tuple[str, ...], key: str,
                   own: tuple[int, int, int] | None = None, color: tuple[int, int, int] = (0, 0, 0)) -> str:
    """One agent's maps side by side, each a labelled 1-px-per-cell PNG the browser scales up
    without smoothing. ``data-map="{key}/{label}"`` names each image (tests, the benchmark).
    ``own`` = (y, x, n): a ring in ``color`` around that cell of the n x n maps (+y up), drawn by
    CSS on top of the image, so a one-cell agent stays easy to find without hiding any cell."""
    ring = ""
    if own is not None:
        y, x, n = own
        r, g, b = (int(c) for c in color)
        size = 100.0 * 5 / n  # five cells wide, centred on the agent's cell
        left, top = 100.0 * (x + 0.5) / n - size / 2, 100.0 * (n - 1 - y + 0.5) / n - size / 2
        ring = (f'<span data-own="{html.escape(key, quote=True)}" style="position:absolute;left:{left:.3f}%;top:{top:.3f}%;'
                f'width:{size:.3f}%;height:{size:.3f}%;box-sizing:border-box;border:2px solid rgb({r},{g},{b});'
                f'border-radius:50%;pointer-events:none"></span>')
    cells = []
    for png, label in zip(pngs, labels):
        name = html.escape(f"{key}/{label}", quote=True)
        src = base64.b64encode(png).decode("ascii")
        cells.append(f'<figure style="margin:0;flex:1 1 0;min-width:0"><div style="position:relative;overflow:hidden">'
                     f'<img data-map="{name}" alt="{html.escape(label)}" src="data:image/png;base64,{src}" '
                     f'style="width:100%;display:block;image-rendering:pixelated">{ring}</div>'
                     f'<figcaption style="font-size:0.75em;text-align:center">{html.escape(label)}</figcaption></figure>')
    return f'<div style="display:flex;gap:0.35em;padding:0 0.6em 0.4em">{"".join(cells)}</div>'
