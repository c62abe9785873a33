"""ROS map_server maps (``map.yaml`` beside a PGM / PNG / BMP image), in and out.

Reading follows map_server's rules (Nav2 ``map_io``): ``image`` is relative to the YAML;
``resolution`` is metres per pixel; ``origin`` ``[x, y, yaw]`` places the lower-left pixel (read
and checked; the arena's frame starts at that corner); a pixel's shade x (colour channels
averaged, alpha ignored) gives p = (255 - x) / 255, or x / 255 with ``negate: 1``;

* ``mode: trinary`` (the default): p > ``occupied_thresh`` occupied, p < ``free_thresh`` free,
  else unknown;
* ``mode: scale``: the same, but between the thresholds the occupancy 99·(p − free) / (occ − free)
  is kept; a pixel counts as occupied from 50 up;
* ``mode: raw`` is refused (its values are the pixels themselves, not an occupancy rule).

Image row 0 is the top of the map. Resampling to the env's cell (0.5 m): every pixel falls in
the cell holding its centre, and a cell is **occupied when at least half of its pixels are
occupied or unknown** (unknown is outside the mapped area; a robot must not plan through it).
When cells are smaller than pixels, a cell takes the pixel under its centre. A map whose
width is not a whole number of cells is extended with unknown pixels. Our extension: an
optional ``starts: [[y, x], ...]`` (cells, row 0 at the bottom) and ``name``.

Writing: a trinary PGM (254 free, 0 occupied) named like the YAML, and the YAML with
``resolution`` = the cell size, ``origin [0, 0, 0]``, ``negate 0``, the thresholds map_saver
writes, and the starts. This module only converts; :mod:`explore_viz.env.arena` validates.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image, UnidentifiedImageError

from explore_viz.fileio import read_bounded

MAP_SUFFIXES = (".yaml", ".yml")
MAX_YAML_BYTES = 1 << 20
MAX_IMAGE_BYTES = 256 << 20  # a 16384 px square 8-bit PGM is 256 MiB
MAX_IMAGE_SIDE = 16384  # px; Pillow reads the size from the header before decoding anything
FREE_PGM, OCCUPIED_PGM = 254, 0  # map_saver's trinary codes (205 is unknown)
OCCUPIED_THRESH, FREE_THRESH = 0.65, 0.196  # what map_saver writes
MODES = ("trinary", "scale")

# pixel classes after the threshold rule
PIXEL_FREE, PIXEL_OCCUPIED, PIXEL_UNKNOWN = 0, 1, 2


def is_map_yaml(path: str | os.PathLike) -> bool:
    return Path(path).suffix.lower() in MAP_SUFFIXES


def _number(d: dict, key: str, source: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise ValueError(f"{source}: lacks '{key}'")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{source}: '{key}' must be a number, got {v!r}")
    return float(v)


def read_map_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """The YAML's keys, checked (``yaml.safe_load``: a ``!!python`` tag is refused, nothing runs)."""
    p = Path(path)
    # bounded, and a FIFO or a device is refused without reading (fileio.read_bounded)
    data = read_bounded(p, "map YAML", MAX_YAML_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a text file") from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = " ".join(str(getattr(e, "problem", None) or e).split())
        raise ValueError(f"{p}: not a map YAML ({where}{problem})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{p}: expected a map YAML with 'image' and 'resolution'")
    image = d.get("image")
    if not isinstance(image, str) or not image.strip():
        raise ValueError(f"{p}: lacks 'image' (the map picture, relative to the YAML)")
    resolution = _number(d, "resolution", str(p))
    if resolution <= 0:
        raise ValueError(f"{p}: 'resolution' must be positive (metres per pixel), got {d['resolution']!r}")
    origin = d.get("origin", [0.0, 0.0, 0.0])
    if (not isinstance(origin, list) or len(origin) != 3
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in origin)):
        raise ValueError(f"{p}: 'origin' must be [x, y, yaw], three numbers, got {origin!r}")
    negate = d.get("negate", 0)
    if negate not in (0, 1) or (isinstance(negate, float)):
        raise ValueError(f"{p}: 'negate' must be 0 or 1, got {negate!r}")
    occ = _number(d, "occupied_thresh", str(p), OCCUPIED_THRESH)
    free = _number(d, "free_thresh", str(p), FREE_THRESH)
    if not 0.0 <= free < occ <= 1.0:
        raise ValueError(f"{p}: need 0 <= free_thresh < occupied_thresh <= 1, got {free} and {occ}")
    mode = d.get("mode", "trinary")
    if mode == "raw":
        raise ValueError(f"{p}: mode 'raw' is not supported (its pixels are values, not occupancy): "
                         "use trinary or scale")
    if mode not in MODES:
        raise ValueError(f"{p}: 'mode' must be trinary or scale, got {mode!r}")
    name = d.get("name", p.stem)
    if not isinstance(name, str):
        raise ValueError(f"{p}: 'name' must be a string")
    starts = d.get("starts")
    if starts is not None and not isinstance(starts, list):
        raise ValueError(f"{p}: 'starts' must be a list of [y, x] cells")
    return {"image": (p.parent / image).resolve() if not Path(image).is_absolute() else Path(image),
            "resolution": resolution, "origin": [float(v) for v in origin], "negate": int(negate),
            "occupied_thresh": occ, "free_thresh": free, "mode": mode, "name": name, "starts": starts}


def read_shades(image: Path, source: str) -> np.ndarray:
    """``uint8[H, W]`` shades of the map image (row 0 = top), colour channels averaged."""
    if not os.path.lexists(image):
        raise ValueError(f"{source}: image {image} does not exist")
    try:
        content = io.BytesIO(read_bounded(image, "map image", MAX_IMAGE_BYTES))
    except ValueError as e:
        raise ValueError(f"{source}: image {e}") from None
    try:
        with Image.open(content) as im:
            w, h = im.size  # from the header: nothing decoded yet
            if max(w, h) > MAX_IMAGE_SIDE:
                raise ValueError(f"{source}: image {image.name} is {w}x{h} px, more than "
                                 f"{MAX_IMAGE_SIDE} px a side")
            if im.mode in ("L", "I", "I;16", "F"):
                a = np.asarray(im.convert("L"), dtype=np.float64)
            else:
                a = np.asarray(im.convert("RGB"), dtype=np.float64).mean(axis=2)
    except FileNotFoundError:
        raise ValueError(f"{source}: image {image} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"{source}: image {image} is a folder") from None
    except (UnidentifiedImageError, Image.DecompressionBombError):
        raise ValueError(f"{source}: image {image.name} is not an image Pillow can read "
                         f"(or larger than {MAX_IMAGE_SIDE} px a side)") from None
    except (OSError, SyntaxError) as e:  # truncated or corrupt data
        raise ValueError(f"{source}: image {image.name} cannot be read ({e})") from None
    if a.size == 0:
        raise ValueError(f"{source}: image {image.name} is empty")
    return np.rint(a).astype(np.uint8)


def classify(shades: np.ndarray, negate: int, occupied_thresh: float, free_thresh: float,
             mode: str) -> np.ndarray:
    """Pixel classes (PIXEL_FREE / PIXEL_OCCUPIED / PIXEL_UNKNOWN) by map_server's rule."""
    x = shades.astype(np.float64)
    p = x / 255.0 if negate else (255.0 - x) / 255.0
    out = np.full(x.shape, PIXEL_UNKNOWN, dtype=np.uint8)
    out[p > occupied_thresh] = PIXEL_OCCUPIED
    out[p < free_thresh] = PIXEL_FREE
    if mode == "scale":
        between = out == PIXEL_UNKNOWN
        value = np.rint(99.0 * (p - free_thresh) / (occupied_thresh - free_thresh))
        out[between] = np.where(value[between] >= 50, PIXEL_OCCUPIED, PIXEL_FREE)
    return out


def resample(classes: np.ndarray, resolution: float, cell_size: float) -> np.ndarray:
    """``uint8[ny, nx]`` cells (row 0 at the bottom) from pixel classes (row 0 at the top)."""
    blocked = np.flipud(classes != PIXEL_FREE)  # occupied or unknown; row 0 now the bottom
    h, w = blocked.shape
    ny = max(1, math.ceil(h * resolution / cell_size - 1e-9))
    nx = max(1, math.ceil(w * resolution / cell_size - 1e-9))
    if resolution > cell_size:  # cells smaller than pixels: the pixel under each cell centre
        ys = np.minimum(((np.arange(ny) + 0.5) * cell_size / resolution).astype(int), h - 1)
        xs = np.minimum(((np.arange(nx) + 0.5) * cell_size / resolution).astype(int), w - 1)
        inside = (((np.arange(ny) + 0.5) * cell_size < h * resolution)[:, None]
                  & ((np.arange(nx) + 0.5) * cell_size < w * resolution)[None, :])
        return np.where(inside, blocked[np.ix_(ys, xs)], True).astype(np.uint8)
    # Extend with unknown pixels so every cell is fully covered, then count per cell.
    hp = max(h, math.ceil(ny * cell_size / resolution - 1e-9))
    wp = max(w, math.ceil(nx * cell_size / resolution - 1e-9))
    full = np.ones((hp, wp), dtype=bool)
    full[:h, :w] = blocked
    cy = np.minimum(((np.arange(hp) + 0.5) * resolution / cell_size).astype(int), ny - 1)
    cx = np.minimum(((np.arange(wp) + 0.5) * resolution / cell_size).astype(int), nx - 1)
    index = (cy[:, None] * nx + cx[None, :]).ravel()
    total = np.bincount(index, minlength=ny * nx)
    hits = np.bincount(index, weights=full.ravel().astype(np.float64), minlength=ny * nx)
    return (2 * hits >= total).reshape(ny, nx).astype(np.uint8)


def pad_square(grid: np.ndarray) -> np.ndarray:
    """A non-square grid padded with occupied cells on the top (rows) or the right (columns),
    so the map's lower-left corner stays cell (0, 0)."""
    ny, nx = grid.shape
    n = max(ny, nx)
    out = np.ones((n, n), dtype=np.uint8)
    out[:ny, :nx] = grid
    return out


def map_grid(path: str | os.PathLike, cell_size: float = 0.5) -> tuple[np.ndarray, dict[str, Any]]:
    """The map as a square ``uint8[n, n]`` (1 blocked, row 0 at the bottom) at ``cell_size``,
    and its checked YAML keys; ``ValueError`` (one line naming the file) on any problem.
    Not yet made connected nor validated (:func:`explore_viz.env.arena.load_arena` does)."""
    meta = read_map_yaml(path)
    shades = read_shades(meta["image"], str(Path(path)))
    classes = classify(shades, meta["negate"], meta["occupied_thresh"], meta["free_thresh"], meta["mode"])
    return pad_square(resample(classes, meta["resolution"], cell_size)), meta


def map_files(grid: np.ndarray, cell_size: float, name: str, starts: list[tuple[int, int]] | None,
              image_name: str) -> tuple[str, bytes]:
    """(YAML text, binary PGM bytes) of a map_server pair for ``grid`` (1 occupied, row 0 bottom)."""
    pixels = np.where(np.flipud(np.asarray(grid)) != 0, OCCUPIED_PGM, FREE_PGM).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="PPM")  # uint8 [H, W] is mode L -> binary P5 (PGM)
    d: dict[str, Any] = {"image": image_name, "mode": "trinary", "resolution": float(cell_size),
                         "origin": [0.0, 0.0, 0.0], "negate": 0, "occupied_thresh": OCCUPIED_THRESH,
                         "free_thresh": FREE_THRESH, "name": name}
    if starts:
        d["starts"] = [[int(y), int(x)] for y, x in starts]
    return yaml.safe_dump(d, sort_keys=False, default_flow_style=None), buf.getvalue()


def image_path_for(path: str | os.PathLike) -> Path:
    """Where save writes the image of map YAML ``path``: beside it, same stem, ``.pgm``."""
    p = Path(path)
    return p.with_name(p.stem + ".pgm")
