"""A block: the captured state of up to ``cap`` steps, in private or shared memory.

The recording process writes steps into a block (``_capture``); the writer turns a full block
into rows (``_writer``), in this process or in the writer process, which attaches the same
shared-memory segment by name: the steps cross the process boundary without a copy.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

ALIGN = 64  # bytes: every array of a block starts on a cache line

SHM_ROOM_NEEDED = 64 * 2**20  # bytes free in /dev/shm to use a writer process by default
# (three 50x50, 4-agent blocks of 256 steps take 23 MiB; containers often have only 64 MiB, and a
# write to shared memory beyond what is free kills the process with SIGBUS)


def shared_memory_room() -> int:
    """Bytes free where POSIX shared memory lives (Linux /dev/shm); 0 when unknown."""
    try:
        st = os.statvfs("/dev/shm")
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize


def block_layout(cap: int, n_agents: int, n: int, beams: int) -> list[tuple[str, tuple[int, ...], Any]]:
    """The numeric arrays of a block: what the capture writes per step, nothing derived."""
    N = n_agents
    return [
        # step-major [step, agent*3 + kind, cell], in the env's [y, x] order (flipped when sent): a
        # step's maps are one contiguous copy of the core's (~1 µs less per step than entity-major)
        ("maps", (cap, N * 3, n * n), np.uint8),
        ("scans", (cap, N, max(beams, 1)), np.float32),
        ("raw", (cap, N, 3), np.float32),  # (y, x, 0) cells or (x, y, yaw) metres
        ("est", (cap, N, 3), np.float32),  # the robots' own pose estimates (x, y, yaw) metres, where they localize
        ("links", (cap, N, N), np.bool_),
        ("merged", (cap, N, N), np.bool_),  # [k, j]: k received j's map this step
        ("failed", (cap, N, N), np.bool_),  # links in range that failed this step (EnvConfig.comm_loss)
        ("in_flight", (cap,), np.int64),  # messages sent, not landed yet (EnvConfig.comm_latency)
        ("collided", (cap, N), np.bool_),
        ("net", (cap, N), np.int64),
        ("gain", (cap, N), np.int64),
        ("action", (cap, N), np.int64),
        ("cov", (cap, N), np.float64),
        ("rew", (cap, N), np.float64),  # NaN: no reward (reset rows)
        ("team", (cap,), np.float64),
        ("dsh", (cap,), np.float64),
        ("step", (cap,), np.int64),
        ("env_step", (cap,), np.int64),
        ("sim", (cap,), np.float64),
        ("force", (cap,), np.bool_),  # an episode's first row: log everything
        ("busy", (1,), np.uint8),  # handed to the writer process, not written yet (ProcessSink.wait_free)
        ("waiting", (1,), np.uint8),  # the recording process waits for it: the writer says when it is free
    ]


class Block:
    """The raw state of up to ``cap`` steps. Its arrays live in one buffer: private memory, or a
    named shared-memory segment when the writer runs in its own process (``shm_name``: attach).
    ``end`` (how the episode ended, at its last row) and ``notes`` (extra event lines) are
    plain lists: rare, they travel with the hand-off message."""

    def __init__(self, cap: int, n_agents: int, n: int, beams: int, *, shared: bool = False,
                 shm_name: str | None = None) -> None:
        self.key = (cap, n_agents, n, beams)
        self.cap, self.count = cap, 0
        layout, starts, size = block_layout(cap, n_agents, n, beams), [], 0
        for _, shape, dtype in layout:
            starts.append(size)
            size += -(-int(np.prod(shape)) * np.dtype(dtype).itemsize // ALIGN) * ALIGN
        self.shm: Any = None
        if shm_name is not None or shared:
            from multiprocessing import resource_tracker, shared_memory

            if shm_name is None:
                self.shm = shared_memory.SharedMemory(create=True, size=max(size, 1))
            else:
                self.shm = shared_memory.SharedMemory(name=shm_name)
                # the creator owns (and unlinks) it; Python < 3.13 would unlink it at our exit
                resource_tracker.unregister(self.shm._name, "shared_memory")
            buf: Any = self.shm.buf
        else:
            buf = np.zeros(max(size, 1), np.uint8)
        for (name, shape, dtype), off in zip(layout, starts):
            setattr(self, name, np.ndarray(shape, dtype, buffer=buf, offset=off))
        nn = n * n
        self.word = next(w for w in (np.uint64, np.uint32, np.uint16, np.uint8) if nn % np.dtype(w).itemsize == 0)
        self.end: list[str | None] = [None] * cap
        self.notes: list[list[tuple[str, str]]] = [[] for _ in range(cap)]
        # (row, step, env step, core info arrays, rewards) of rows captured by reference, not yet in the
        # arrays (Recorder's fast capture; _capture.settle)
        self.pending: list[tuple[int, int, int, tuple[np.ndarray, ...], tuple[float, ...] | None]] = []
        self._row_views: list[tuple[np.ndarray, ...]] | None = None

    def row_views(self, i: int) -> tuple[np.ndarray, ...]:
        """Row i's maps ``[N*3, n*n]``, positions ``[N, 2]``, links and failed links ``[N, N]``
        (views, made once)."""
        if self._row_views is None:
            self._row_views = [(self.maps[r], self.raw[r, :, :2], self.links[r], self.failed[r])
                               for r in range(self.cap)]
        return self._row_views[i]

    def clear_events(self, count: int) -> None:
        """After a hand-off: the first ``count`` rows' ends and notes are taken (sent or written)."""
        self.end[:count] = [None] * count
        for notes in self.notes[:count]:
            if notes:
                notes.clear()

    @property
    def name(self) -> str:
        return "" if self.shm is None else self.shm.name

    def release(self, unlink: bool) -> None:
        if self.shm is None:
            return
        self._row_views = None
        for name, _, _ in block_layout(*self.key):
            setattr(self, name, None)  # drop the views before the segment closes
        self.shm.close()
        if unlink:
            self.shm.unlink()
        self.shm = None


def release_blocks(blocks: dict[Any, list[Block]]) -> None:
    for group in blocks.values():
        for blk in group:
            blk.release(unlink=True)
    blocks.clear()
