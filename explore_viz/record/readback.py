"""Read a recording back with rerun's own reader (tests, scripts): rows per entity, latest-at
lookups and map decoding. Not used while recording."""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

_CONTROL = {"rerun.controls.RowId", "log_time", "log_tick"}


@dataclass
class EntityRows:
    """The rows of one entity: ``steps[i]`` (None for static rows) and ``values[i]`` mapping
    component names ("SegmentationImage:buffer", ...) to that row's instances (a list)."""

    steps: list[int | None] = field(default_factory=list)
    sim_time: list[float | None] = field(default_factory=list)
    values: list[dict[str, list[Any]]] = field(default_factory=list)

    def latest_at(self, step: int, component: str) -> list[Any] | None:
        """The component's instances as of ``step`` (latest row at or before it; static wins)."""
        best: tuple[int, int] | None = None
        for i, (s, v) in enumerate(zip(self.steps, self.values)):
            if component not in v:
                continue
            if s is None:
                return v[component]
            if s <= step and (best is None or s >= best[0]):
                best = (s, i)
        return None if best is None else self.values[best[1]][component]

    def rows_with(self, component: str) -> list[tuple[int | None, list[Any]]]:
        return [(s, v[component]) for s, v in zip(self.steps, self.values) if component in v]


def _instances(cell: Any) -> list[Any]:
    """One row's list of instances as Python values (numeric lists as numpy arrays)."""
    if not cell.is_valid:
        return []
    arr = cell.values
    out = []
    for k in range(len(arr)):
        x = arr[k]
        if hasattr(x, "values") and x.values is not None and hasattr(x.values, "to_numpy"):
            inner = x.values
            try:
                out.append(inner.to_numpy(zero_copy_only=False))
            except Exception:  # nested lists (line strips): fall back to Python lists
                out.append(x.as_py())
        else:
            out.append(x.as_py())
    return out


def read_recording(path: str | os.PathLike[str]) -> dict[str, EntityRows]:
    """Every entity of the first recording store in ``path``, rows in file order."""
    from rerun.chunk import RrdReader

    out: dict[str, EntityRows] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a still-open (footerless) file warns; it reads fine
        chunks = RrdReader(str(path)).stream().to_chunks()
    for chunk in chunks:
        rb = chunk.to_record_batch()
        ent = out.setdefault(chunk.entity_path, EntityRows())
        names = rb.schema.names
        comps = [c for c in names if c not in _CONTROL and c not in ("step", "sim_time")]
        step_col = rb.column("step").to_pylist() if "step" in names else None
        sim_col = rb.column("sim_time").to_pylist() if "sim_time" in names else None
        cols = {c: rb.column(c) for c in comps}
        for r in range(rb.num_rows):
            ent.steps.append(None if step_col is None else step_col[r])
            sim = None if sim_col is None or sim_col[r] is None else sim_col[r].total_seconds()
            ent.sim_time.append(sim)
            ent.values.append({c: _instances(col[r]) for c, col in cols.items() if col[r].is_valid})
    return out


def decode_map(buffer: np.ndarray, n: int) -> np.ndarray:
    """A logged (flipped) map image buffer back to the env's ``[y, x]`` array (row 0 = y 0)."""
    return np.flipud(np.asarray(buffer, np.uint8).reshape(n, n))


def scene_to_cell(uv: np.ndarray, n: int) -> np.ndarray:
    """Inverse of ``style.cell_to_scene`` for cell centres: (u, v) -> (y, x) ints."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    return np.stack([np.rint(n - uv[:, 1] - 0.5), np.rint(uv[:, 0] - 0.5)], axis=1).astype(np.int64)
