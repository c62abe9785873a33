"""Arrow columns for ``rr.send_columns``: a whole block's rows of one entity in one call.

The component descriptors and arrow types are the ones the SDK itself builds (looked up once
from a sample archetype), so the rows we send are exactly the SDK's; only the Python
conversion layer of ``rr.log`` (25-150 µs per entity and step) is skipped.

pa.array(numpy) shares the numpy memory, and rerun encodes a chunk later on its own thread:
every array handed over must be a fresh copy, never a view into a buffer that is reused (a block).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr


@functools.lru_cache(maxsize=None)
def spec(component: str) -> tuple[Any, pa.DataType]:
    """(descriptor, arrow type of one instance) of an archetype field such as "Points2D:positions"."""
    z2 = np.zeros((1, 2), np.float32)
    samples = {
        "SegmentationImage": lambda: rr.SegmentationImage.columns(buffer=np.zeros((1, 4), np.uint8)),
        "Points2D": lambda: rr.Points2D.columns(positions=z2),
        "Boxes2D": lambda: rr.Boxes2D.columns(centers=z2),
        "LineStrips2D": lambda: rr.LineStrips2D.columns(strips=[np.zeros((2, 2), np.float32)], colors=[[0, 0, 0]]),
        "Arrows2D": lambda: rr.Arrows2D.columns(origins=z2, vectors=z2),
        "Scalars": lambda: rr.Scalars.columns(scalars=np.zeros((1, 1))),
        "TextLog": lambda: rr.TextLog.columns(text=["x"], level=["INFO"]),
    }
    for col in samples[component.split(":")[0]]():
        d = col.component_descriptor()
        if d.component == component:
            return d, col.component_batch.as_arrow_array().type
    raise KeyError(component)


class _Instances:
    """A ready arrow array of component instances (rerun's ``ComponentBatchLike``)."""

    __slots__ = ("array",)

    def __init__(self, array: pa.Array) -> None:
        self.array = array

    def as_arrow_array(self) -> pa.Array:
        return self.array


def offsets(lengths: np.ndarray) -> np.ndarray:
    out = np.zeros(len(lengths) + 1, np.int32)
    np.cumsum(lengths, out=out[1:])
    return out


def column(component: str, values: pa.Array, lengths: np.ndarray | None, n_rows: int) -> rr.ComponentColumn:
    """A component column: row r holds ``lengths[r]`` instances of ``values`` (1 each when None)."""
    offs = np.arange(n_rows + 1, dtype=np.int32) if lengths is None else offsets(lengths)
    return rr.ComponentColumn(spec(component)[0], _Instances(values), offsets=offs)


def time_columns(steps: np.ndarray, sims: np.ndarray | None) -> list[rr.TimeColumn]:
    """The ``step`` timeline (and ``sim_time`` in seconds, when given) of a column's rows."""
    out = [rr.TimeColumn("step", sequence=np.array(steps, np.int64, copy=True))]
    if sims is not None:
        ns = np.round(np.asarray(sims, np.float64) * 1e9).astype(np.int64).astype("timedelta64[ns]")
        out.append(rr.TimeColumn("sim_time", duration=ns))
    return out


def fsl2(flat: np.ndarray, dtype: pa.DataType) -> pa.Array:
    values = pa.array(np.array(flat, np.float32, copy=True).reshape(-1), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(values, type=dtype)


def vec2(component: str, flat: np.ndarray) -> pa.Array:
    """2-D points ``[M, 2]`` as instances of ``component``."""
    return fsl2(flat, spec(component)[1])


def strips(component: str, points: np.ndarray, strip_lengths: np.ndarray) -> pa.Array:
    """Line strips: consecutive runs of ``points`` ``[M, 2]`` of ``strip_lengths`` points each."""
    dtype = spec(component)[1]
    return pa.ListArray.from_arrays(pa.array(offsets(strip_lengths)), fsl2(points, dtype.value_type), type=dtype)


def packed_colors(rgb: np.ndarray) -> pa.Array:
    """uint8 [M, 3|4] -> rerun's packed 0xRRGGBBAA uint32."""
    c = np.asarray(rgb, np.uint32).reshape(-1, rgb.shape[-1] if len(rgb) else 3)
    a = c[:, 3] if c.shape[1] == 4 else np.full(len(c), 255, np.uint32)
    return pa.array((c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | a, type=pa.uint32())


def ragged(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + l)`` for every (s, l), vectorized."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(lengths)
    return np.arange(total) - np.repeat(ends - lengths, lengths) + np.repeat(starts, lengths)
