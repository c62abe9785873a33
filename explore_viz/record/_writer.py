"""The writer: everything that talks to rerun -- the stream and its sink, the blueprint, the
per-episode constants, and the turning of a block of captured steps into rows.

Runs in the recording process (memory recordings, ``background=False``) or in the writer
process (``python -m explore_viz.record.worker``). Each entity gets one ``rr.send_columns``
call per block: all its changed rows at once (see :mod:`explore_viz.record._arrow`).
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import rerun as rr

from explore_viz.record.blueprint import build_blueprint
from explore_viz.record._arrow import time_columns
from explore_viz.record._block import Block
from explore_viz.record._episode import Episode, EpisodeMeta, episode_constants, map_context, transmission_context
from explore_viz.record._files import merge_rrd
from explore_viz.record._comm_rows import comm_rows
from explore_viz.record._scene_rows import agent_rows, network_rows, robot_rows, scene_positions
from explore_viz.record._state_rows import event_rows, jaccard_of_rows, map_rows, scalar_rows
from explore_viz.record import style

FLUSH_TIMEOUT_S = 300.0  # far above any flush of a working sink (one block, or the footer)
FLUSH_SLICE_S = 2.0  # a flush waits in slices: between two, a full disk is noticed (rerun's sink may just wait)
DISK_FULL_BYTES = 1 << 20  # free space under which a stalled flush is a full disk


class Writer:
    """A rerun stream to a file (``path``) or to memory (``path=None``, see ``drain``)."""

    def __init__(self, path: str | None, app_id: str, name: str | None, recording_id: str,
                 entity_prefix: str = "") -> None:
        self.path = path
        self.name = name
        self.prefix = entity_prefix  # put before every entity path ("" or "/runs/<name>")
        self._rec = rr.RecordingStream(app_id, recording_id=recording_id)
        self._rec.set_log_time_enabled(False)  # only our timelines: step (and sim_time)
        self._memory: Any = None
        self._pieces: list[bytes] = []
        self._attached = False
        self._blueprint_key: tuple[Any, ...] | None = None
        self._constants_key: tuple[Any, ...] | None = None
        self._ep: Episode | None = None
        self._episodes = 0
        self._sent: list[Any] = []  # columns handed to rerun since the last block (see _send)

    # --- sinks

    def _attach(self, agents: list[str], n: int, scans: bool, comm: bool = False) -> None:
        """Attach the sink at the first episode, with a default blueprint for these agents."""
        key = (tuple(agents), n, scans, comm)
        bp = build_blueprint(agents, n, scans=scans, comm=comm, prefix=self.prefix) if key != self._blueprint_key else None
        if not self._attached:
            if self.path is None:
                self._memory = self._rec.memory_recording()
                self._rec.send_blueprint(bp, make_active=True, make_default=True)
            else:
                self._rec.save(self.path, default_blueprint=bp)
            if self.name:
                self._rec.send_recording_name(self.name)
            ctx = map_context()
            self._rec.log(self.prefix + "/arena", ctx, static=True)
            self._rec.log(self.prefix + "/agents", ctx, static=True)
            self._attached = True
        elif bp is not None:  # agents or size changed between episodes
            self._rec.send_blueprint(bp, make_active=True, make_default=True)
        self._blueprint_key = key

    def _take_piece(self) -> None:
        piece = self._memory.drain_as_bytes()
        if piece:
            self._pieces.append(piece)

    def sync(self) -> None:
        """Wait until rerun has written everything sent so far to its sink. A sink that failed
        (a full disk) raises RuntimeError here; the bound keeps a stuck one from hanging."""
        if self._attached:
            deadline = time.monotonic() + FLUSH_TIMEOUT_S
            while True:
                started = time.monotonic()
                try:
                    self._rec.flush(timeout_sec=FLUSH_SLICE_S)
                    break
                except Exception as e:  # rerun raises a plain exception for a timeout and a failed sink alike
                    if self.path is not None and _free_bytes(self.path) < DISK_FULL_BYTES:
                        raise RuntimeError(f"the disk is full ({str(e).splitlines()[0] if str(e) else e!r})") from None
                    timed_out = time.monotonic() - started >= 0.9 * FLUSH_SLICE_S
                    if not timed_out or time.monotonic() >= deadline:
                        raise
        self._sent.clear()

    def close(self) -> None:
        try:
            self.sync()
        finally:
            if self._attached:
                if self._memory is not None:
                    self._take_piece()
                self._rec.disconnect()

    def drain(self, closed: bool) -> bytes:
        """Memory recordings: the whole recording so far as one complete ``.rrd``."""
        if not closed and self._memory is not None:
            self._take_piece()
        if not self._pieces:
            return b""
        if len(self._pieces) > 1:
            self._pieces = [merge_rrd(self._pieces)]
        return self._pieces[0]

    # --- episodes

    def reset(self, meta: EpisodeMeta) -> None:
        """Start an episode: attach (first time), per-episode constants, the ground truth.
        Logged at the episode's first step, not static, so a recording of several episodes keeps
        each one's arena and agent set."""
        self._attach(meta.agents, meta.n, meta.has_scans, meta.lossy or meta.latency > 0)
        self._episodes += 1
        self._ep = Episode(meta=meta, seed_trail=meta.seed_trail)
        rec = self._rec
        rec.reset_time()
        rec.set_time("step", sequence=meta.t0)
        if meta.has_sim_time:
            rec.set_time("sim_time", duration=float(meta.sim_time))
        rec.log(self.prefix + "/arena/ground_truth", rr.SegmentationImage(np.ascontiguousarray(meta.arena[::-1]),
                                                            draw_order=style.DRAW_GROUND_TRUTH))
        key = (tuple(meta.agents), meta.n, meta.detection_pad, meta.comm_pad, meta.has_scans, meta.has_poses,
               meta.lossy, meta.latency, meta.has_estimate)
        if key != self._constants_key:  # unchanged since the last episode: still in effect (latest-at)
            for path, arch in episode_constants(*key):
                rec.log(self.prefix + path, arch)
            self._constants_key = key
        if self._episodes == 1:
            tctx = transmission_context()
            for a in meta.agents:
                rec.log(f"{self.prefix}/agents/{a}/transmission", tctx, static=True)
        rec.reset_time()

    # --- rows

    def rows(self, blk: Block) -> None:
        """Send the block's ``blk.count`` captured steps as rows: one call per entity, each with
        the rows where its value changed."""
        ep = self._ep
        c = blk.count
        if ep is None or c == 0:
            return
        self._sent.clear()  # the previous block's columns: encoded by now (the GIL is ours anyway)
        steps = blk.step[:c].copy()
        sims = blk.sim[:c].copy() if ep.meta.has_sim_time else None

        def send(path: str, rows: np.ndarray, columns: list[Any]) -> None:
            indexes = time_columns(steps[rows], None if sims is None else sims[rows])
            rr.send_columns(self.prefix + path, indexes=indexes, columns=columns, recording=self._rec, strict=True)
            # Held until the next block: releasing numpy-backed arrow memory takes the GIL, and if
            # rerun's file thread dropped the last reference it would wait for the GIL of the thread
            # building rows, many times a block (profiled in-process: ~20 % of the recording's CPU).
            self._sent.append((indexes, columns))

        changed = map_rows(ep, blk, c, send)
        jac = jaccard_of_rows(ep, blk, c, changed)
        pos, yaw = scene_positions(ep, blk, c)
        moved = agent_rows(ep, blk, c, pos, send)
        network_rows(ep, blk, c, pos, moved, send)
        if yaw is not None:
            robot_rows(ep, blk, c, pos, yaw, send)
        scalar_rows(blk, c, jac, send)
        comm_rows(ep, blk, c, pos, moved, send)  # before event_rows: it counts the links lost
        event_rows(ep, blk, c, jac, send)


def _free_bytes(path: str) -> int:
    """Free bytes on the file system of ``path`` (its folder); a large number when unknown."""
    try:
        st = os.statvfs(os.path.dirname(os.path.abspath(path)) or ".")
    except OSError:
        return 1 << 62
    return st.f_bavail * st.f_frsize
