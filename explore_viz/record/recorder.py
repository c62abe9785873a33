"""`Recorder`: stream exploration runs (grid world and TurtleBot3 world) to rerun `.rrd` files.

See the package docstring (explore_viz/record/__init__.py) for entity paths and timelines.

Why it is built this way (profiled at paper defaults, where an env step costs ~50 µs):
- ``rr.log`` costs 25-150 µs per entity and ``rr.send_columns`` 150-300 µs per call, mostly in
  the SDK's Python conversion layer; ~25 entities per step that way cost ~10x the env step.
- So ``log_step`` only keeps the step's state: the env's info arrays and rewards by reference
  (fresh objects every step), written into a preallocated block all at once at the hand-off
  (``_settle``). At a flush (every ``flush_steps`` steps or ``flush_seconds`` s, and at
  ``close``/``drain_bytes``/the next ``log_reset``) the block goes to the writer (``_Writer``),
  which turns the buffered steps into rows vectorized and sends each entity as one arrow chunk
  straight to the rerun binding, with the component descriptors and arrow types the SDK itself
  produces (looked up once).
- For file recordings the writer runs in a process of its own (``explore_viz.record.worker``),
  kept to one CPU, reading the blocks from shared memory (two blocks: one filling while the
  other is written; a flag in each says when the writer is done, since every socket call costs
  ~50-100 µs between steps on a 2-core VM). For the grid env it also *replays* the logged actions on a copy of the
  env's state (``_Replica``: the env's own compiled step rules) to get maps, positions and links,
  so the recording process copies no maps: copying ~30 KB per step between env steps cost ~4 µs,
  the replay ~5 µs of the writer's time. The replica also gives what the env's infos would
  (coverage, D_shared, networks, collisions, exchanges, gains), so only actions and rewards are
  kept per step; the last replayed step of each hand-off is checked against the coverage and
  D_shared the env reported. A step the recorder did not see ends the replay for that episode
  (maps are copied again); a state changed behind its back is a one-line error.
- The writer holds the arrays it handed to rerun until the next block: released by rerun's file
  thread, numpy-backed memory would take the GIL from the thread building rows, many times a block.
- Only what changed becomes a row: a map when one of its cells changed (whole-word compare),
  positions / squares / trajectories when an agent moved, network lines when a link or a
  position changed, merge lines when merges start or stop; per-episode constants (colours,
  sizes, image formats, series names) only when they differ from the previous episode's.
"""

from __future__ import annotations

import atexit
import functools
import os
import subprocess
import tempfile
import threading
import time
import uuid
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun_bindings

from explore_viz.env.grid import ACTION_NAMES, UNKNOWN, network_ids
from explore_viz.env.metrics import reaches_target
from explore_viz.errors import UserError
from explore_viz.record import style
from explore_viz.record.blueprint import build_blueprint

APP_ID = "explore-viz"
TRAJECTORY_BLOCK = 32  # moves per frozen trajectory block (see _trajectory_rows)
SCAN_RANGE_MAX = 3.5  # m, LDS-01: beams at or beyond this hit nothing


def check_writable(path: str | os.PathLike[str]) -> Path:
    """Raise UserError (one line) unless a recording can be written at ``path``.

    Checks the suffix, that the folder exists, and that a file can be created in it (by creating
    and removing a temp file: permission bits alone lie for root and on some mounts).
    """
    p = Path(path).expanduser()
    if p.suffix != ".rrd":
        raise UserError(f"recording path {str(p)!r} must end in .rrd")
    if p.is_dir():
        raise UserError(f"recording path {str(p)!r} is a folder")
    parent = p.parent
    if not parent.is_dir():
        raise UserError(f"cannot write recording {str(p)!r}: folder {str(parent)!r} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=".explore-viz-", suffix=".tmp")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise UserError(f"cannot write recording {str(p)!r}: folder {str(parent)!r} is not writable "
                        f"({e.strerror or e})") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise UserError(f"cannot write recording {str(p)!r}: the file is read-only")
    return p


# ------------------------------------------------------------------------------ arrow columns

@functools.lru_cache(maxsize=None)
def _spec(component: str) -> tuple[Any, pa.DataType]:
    """(descriptor, arrow type of one instance) of an archetype field such as "Points2D:positions",
    taken from what the SDK itself builds, so the rows we send are exactly the SDK's."""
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


def _offsets(lengths: np.ndarray) -> pa.Array:
    out = np.zeros(len(lengths) + 1, np.int32)
    np.cumsum(lengths, out=out[1:])
    return pa.array(out)


def _rows(values: pa.Array, lengths: np.ndarray | None, n_rows: int) -> pa.Array:
    """A component column: row r holds ``lengths[r]`` instances (1 each when None)."""
    offs = pa.array(np.arange(n_rows + 1, dtype=np.int32)) if lengths is None else _offsets(lengths)
    return pa.ListArray.from_arrays(offs, values)


# pa.array(numpy) shares the numpy memory, and rerun encodes a chunk later on its own thread:
# every array handed over must be a fresh copy, never a view into a buffer we reuse (the block).


def _fsl2(flat: np.ndarray, dtype: pa.DataType) -> pa.Array:
    values = pa.array(np.array(flat, np.float32, copy=True).reshape(-1), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(values, type=dtype)


def _vec2(component: str, flat: np.ndarray) -> pa.Array:
    return _fsl2(flat, _spec(component)[1])


def _strips(component: str, points: np.ndarray, strip_lengths: np.ndarray) -> pa.Array:
    dtype = _spec(component)[1]
    return pa.ListArray.from_arrays(_offsets(strip_lengths), _fsl2(points, dtype.value_type), type=dtype)


def _packed_colors(rgb: np.ndarray) -> pa.Array:
    """uint8 [M, 3|4] -> rerun's packed 0xRRGGBBAA uint32."""
    c = np.asarray(rgb, np.uint32).reshape(-1, rgb.shape[-1] if len(rgb) else 3)
    a = c[:, 3] if c.shape[1] == 4 else np.full(len(c), 255, np.uint32)
    return pa.array((c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | a, type=pa.uint32())


def _ragged(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + l)`` for every (s, l), vectorized."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    ends = np.cumsum(lengths)
    return np.arange(total) - np.repeat(ends - lengths, lengths) + np.repeat(starts, lengths)


def batched_mean_jaccard(specific_maps: np.ndarray) -> np.ndarray:
    """``float64[R]``: ``metrics.mean_jaccard`` of each of R stacks of agent-specific maps
    ``[R, N, n, n]`` or ``[R, N, n*n]`` (same definition, exact integer counts via packed bits)."""
    r, n_agents = specific_maps.shape[:2]
    if n_agents < 2:
        return np.zeros(r)
    return _mean_jaccard_bits(np.packbits(specific_maps.reshape(r, n_agents, -1) != UNKNOWN, axis=-1))


def _mean_jaccard_bits(bits: np.ndarray) -> np.ndarray:
    """``batched_mean_jaccard`` from the known cells as packed bits ``uint8[R, N, B]``."""
    n_agents = bits.shape[1]
    sizes = np.bitwise_count(bits).sum(axis=-1, dtype=np.int64)
    iu0, iu1 = np.triu_indices(n_agents, k=1)
    inter = np.bitwise_count(bits[:, iu0] & bits[:, iu1]).sum(axis=-1, dtype=np.int64)  # [R, P]
    union = sizes[:, iu0] + sizes[:, iu1] - inter
    j = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    return j.mean(axis=1)


# ------------------------------------------------------------------------------ buffers

_ALIGN = 64


def _block_layout(cap: int, n_agents: int, n: int, beams: int) -> list[tuple[str, tuple[int, ...], Any]]:
    """The numeric arrays of a block: what ``_capture`` writes per step, nothing derived."""
    N = n_agents
    return [
        # entity-major [agent*3 + kind, step, cell], in the env's [y, x] order (flipped when sent):
        # an entity's rows are contiguous in time, compared as whole words at flush
        ("maps", (N * 3, cap, n * n), np.uint8),
        ("scans", (cap, N, max(beams, 1)), np.float32),
        ("raw", (cap, N, 3), np.float32),  # (y, x, 0) cells or (x, y, yaw) metres
        ("links", (cap, N, N), np.bool_),
        ("merged", (cap, N, N), np.bool_),  # [k, j]: k received j's map this step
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
        ("replay", (cap,), np.bool_),  # maps, positions, links: the writer replays the action (see _Replica)
        ("busy", (1,), np.uint8),  # handed to the writer process, not written yet (_ProcessSink.wait_free)
        ("waiting", (1,), np.uint8),  # the recording process waits for it: the writer says when it is free
    ]


class _Block:
    """The raw state of up to ``cap`` steps, captured by ``Recorder._capture`` and turned into
    rows by ``_Writer.rows``. Its arrays live in one buffer: private memory, or a named
    shared-memory segment when the writer runs in its own process (``shm_name``: attach)."""

    def __init__(self, cap: int, n_agents: int, n: int, beams: int, *, shared: bool = False,
                 shm_name: str | None = None) -> None:
        self.key = (cap, n_agents, n, beams)
        self.cap, self.count = cap, 0
        layout, offsets, size = _block_layout(cap, n_agents, n, beams), [], 0
        for _, shape, dtype in layout:
            offsets.append(size)
            size += -(-int(np.prod(shape)) * np.dtype(dtype).itemsize // _ALIGN) * _ALIGN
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
        for (name, shape, dtype), off in zip(layout, offsets):
            setattr(self, name, np.ndarray(shape, dtype, buffer=buf, offset=off))
        nn = n * n
        self.word = next(w for w in (np.uint64, np.uint32, np.uint16, np.uint8) if nn % np.dtype(w).itemsize == 0)
        self.end: list[str | None] = [None] * cap
        self.notes: list[list[tuple[str, str]]] = [[] for _ in range(cap)]
        # (row, step, env step, core info, rewards, replay) of rows captured by reference, not yet in
        # the arrays (Recorder._capture_fast / _settle)
        self.pending: list[tuple[int, int, int, dict[str, Any], list[float] | None, bool]] = []
        self._row_views: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def row_views(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row i's maps ``[N*3, n*n]``, positions ``[N, 2]`` and links ``[N, N]`` (views, made once)."""
        if self._row_views is None:
            self._row_views = [(self.maps[:, r], self.raw[r, :, :2], self.links[r]) for r in range(self.cap)]
        return self._row_views[i]

    @property
    def name(self) -> str:
        return "" if self.shm is None else self.shm.name

    def release(self, unlink: bool) -> None:
        if self.shm is None:
            return
        self._row_views = None
        for name, _, _ in _block_layout(*self.key):
            setattr(self, name, None)  # drop the views before the segment closes
        self.shm.close()
        if unlink:
            self.shm.unlink()
        self.shm = None


@dataclass
class _EpisodeMeta:
    """What the writer needs to start an episode (sent to the writer process: plain data)."""

    agents: list[str]
    n: int
    cell_size: float
    t0: int  # the episode's first logged step
    has_sim_time: bool
    has_scans: bool
    has_poses: bool
    arena: np.ndarray
    sim_time: float
    detection_pad: int
    comm_pad: int
    seed_trail: list[np.ndarray] | None  # path before the recording started (scene points)
    replica: "_Replica | None" = None  # the grid env's state at log_reset, when the writer replays


@dataclass
class _Replica:
    """A copy of a grid env's whole state (batched core, B = 1) and its step parameters, so the
    writer process can step it through the captured actions (``kernels.replay_steps``: the same
    compiled rules as the env) and read maps, positions and links off it, instead of the
    recording process copying ~30 KB of maps per step. Every replayed step is checked against
    what the env itself reported (coverage, D_shared, collisions, exchanges)."""

    state: dict[str, np.ndarray]  # arena, maps, positions, known, ... : the kernel's arrays, [1, ...]
    params: tuple[Any, ...]  # det_pad, comm_pad, case, e_max, r_rep, r_bou, r_col, r_ndi, r_exp, use_mask
    free_total: int
    n_terms: int

    _ARRAYS = ("arena", "maps", "positions", "known", "known_free", "prev_discovered", "d_since",
               "d_shared", "links", "reach", "action_masks")

    @classmethod
    def of(cls, core: Any) -> "_Replica":
        from explore_viz.env.core import REWARD_TERMS

        c = core.config
        return cls(state={k: np.array(getattr(core, k)[:1]) for k in cls._ARRAYS},
                   params=(c.detection_pad, c.comm_pad, c.study_case, float(c.e_max), c.r_rep, c.r_bou,
                           c.r_col, c.r_ndi, c.r_exp, c.use_action_mask),
                   free_total=int(core.free_total[0]), n_terms=len(REWARD_TERMS))

    @staticmethod
    def warm_up() -> None:
        """Load the compiled replay (numba's disk cache; ~0.5 s with its import) before the
        first block needs it, by replaying one step of a default env."""
        from explore_viz.env.config import EnvConfig
        from explore_viz.env.core import BatchedExplorationEnv

        core = BatchedExplorationEnv(EnvConfig(), num_envs=1)
        core.reset(seed=0)
        blk = _Block(2, core.n_agents, core.n, 0)
        blk.action[:1] = 8  # stay
        replica = _Replica.of(core)
        replica.free_total = -1  # the check fails harmlessly: only the compiled code matters here
        try:
            replica.replay(blk, slice(0, 1))
        except RuntimeError:
            pass

    def replay(self, blk: "_Block", rows: slice) -> None:
        """Step through ``blk.action[rows]``, writing into those rows what the recording process
        did not capture (maps, positions, links, networks, collisions, exchanges, gains, team and
        per-agent coverage, D_shared). Raise if the last replayed step's coverage or D_shared
        differs from the env's (a state that went astray stays astray: these counts only grow
        with what the maps know)."""
        from explore_viz.env.core import coverage_of, network_of, team_coverage_of
        from explore_viz.env.kernels import replay_steps

        s = self.state
        count = rows.stop - rows.start
        n_agents = s["positions"].shape[1]
        known_free = np.empty((count, n_agents), np.int64)
        d_shared = np.empty(count, np.int64)
        reach = np.empty((count, n_agents, n_agents), np.bool_)
        replay_steps(s["arena"], s["maps"], s["positions"], np.ascontiguousarray(blk.action[rows]), s["known"],
                     s["known_free"], s["prev_discovered"], s["d_since"], s["d_shared"], s["links"], s["reach"],
                     s["action_masks"], *self.params, self.n_terms, blk.maps[:, rows], blk.raw[rows],
                     blk.links[rows], reach, known_free, d_shared, blk.collided[rows], blk.merged[rows],
                     blk.gain[rows])
        coverage = coverage_of(known_free, self.free_total)
        last = rows.stop - 1  # the env's own figures, kept for the last replayed row (Recorder._settle)
        if not (np.array_equal(coverage[-1], blk.cov[last]) and d_shared[-1] == blk.dsh[last]):
            raise RuntimeError(f"replaying steps up to {int(blk.env_step[last])} gave another state than the "
                               "env's (was the env changed between steps without log_reset?)")
        blk.cov[rows] = coverage
        blk.dsh[rows] = d_shared
        blk.net[rows] = network_of(reach)
        blk.team[rows] = team_coverage_of(blk.cov[rows])


@dataclass
class _Episode:
    """Per-episode state the writer keeps across flushes to log only what changed."""

    meta: _EpisodeMeta
    maps: np.ndarray | None = None  # words of the last captured maps [N*3, W]
    pos: np.ndarray | None = None  # last logged scene positions
    links: np.ndarray | None = None
    net: np.ndarray | None = None
    merging: bool = False
    jaccard: float = 0.0
    # trajectories: trail[k, :trail_len[k]] are agent k's scene points (a new one per move);
    # recent rows show trail[k, frozen[k]:]; the frozen entity holds trail[k, :frozen[k] + 1].
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2), np.float32))
    trail_len: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    frozen: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    seed_trail: list[np.ndarray] | None = None
    collisions: int = 0
    merges: int = 0


# ------------------------------------------------------------------------------ the writer

class _Writer:
    """Everything that talks to rerun: the stream and its sink, blueprint, per-episode constants,
    and the flush that turns a block of captured steps into arrow chunks. Runs in the recording
    process (memory recordings) or in a writer process of its own (file recordings)."""

    def __init__(self, path: str | None, app_id: str, name: str | None, recording_id: str) -> None:
        self.path = path
        self.name = name
        self._rec = rr.RecordingStream(app_id, recording_id=recording_id)
        self._rec.set_log_time_enabled(False)  # only our timelines: step (and sim_time)
        self._native = self._rec.to_native()
        self._memory: Any = None
        self._pieces: list[bytes] = []
        self._attached = False
        self._blueprint_key: tuple[Any, ...] | None = None
        self._constants_key: tuple[Any, ...] | None = None
        self._ep: _Episode | None = None
        self._episodes = 0
        self._sent: list[Any] = []  # arrays handed to rerun since the last block (see _send)

    # --- sinks

    def _attach(self, agents: list[str], n: int, scans: bool) -> None:
        """Attach the sink at the first episode, with a default blueprint for these agents."""
        key = (tuple(agents), n, scans)
        bp = build_blueprint(agents, n, scans=scans) if key != self._blueprint_key else None
        if not self._attached:
            if self.path is None:
                self._memory = self._rec.memory_recording()
                self._rec.send_blueprint(bp, make_active=True, make_default=True)
            else:
                self._rec.save(self.path, default_blueprint=bp)
            if self.name:
                self._rec.send_recording_name(self.name)
            ctx = _map_context()
            self._rec.log("/arena", ctx, static=True)
            self._rec.log("/agents", ctx, static=True)
            self._attached = True
        elif bp is not None:  # agents or size changed between episodes
            self._rec.send_blueprint(bp, make_active=True, make_default=True)
        self._blueprint_key = key

    def _take_piece(self) -> None:
        piece = self._memory.drain_as_bytes()
        if piece:
            self._pieces.append(piece)

    def sync(self) -> None:
        """Wait until rerun has written everything sent so far to its sink."""
        if self._attached:
            self._rec.flush()
        self._sent.clear()

    def close(self) -> None:
        self.sync()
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
            self._pieces = [_merge_rrd(self._pieces)]
        return self._pieces[0]

    # --- per-episode constants

    def reset(self, meta: _EpisodeMeta) -> None:
        """Start an episode: attach (first time), per-episode constants, the ground truth.
        Logged at the episode's first step, not static, so a recording of several episodes keeps
        each one's arena and agent set."""
        self._attach(meta.agents, meta.n, meta.has_scans)
        self._episodes += 1
        self._ep = _Episode(meta=meta, seed_trail=meta.seed_trail)
        rec = self._rec
        rec.reset_time()
        rec.set_time("step", sequence=meta.t0)
        if meta.has_sim_time:
            rec.set_time("sim_time", duration=float(meta.sim_time))
        rec.log("/arena/ground_truth", rr.SegmentationImage(np.ascontiguousarray(meta.arena[::-1]),
                                                            draw_order=style.DRAW_GROUND_TRUTH))
        key = (tuple(meta.agents), meta.n, meta.detection_pad, meta.comm_pad, meta.has_scans, meta.has_poses)
        if key != self._constants_key:  # unchanged since the last episode: still in effect (latest-at)
            for path, arch in _episode_constants(*key):
                rec.log(path, arch)
            self._constants_key = key
        if self._episodes == 1:
            tctx = _transmission_context()
            for a in meta.agents:
                rec.log(f"/agents/{a}/transmission", tctx, static=True)
        rec.reset_time()

    # --- flush

    def _send(self, path: str, steps: np.ndarray, sims: np.ndarray | None, comps: dict[str, pa.Array]) -> None:
        timelines: dict[str, pa.Array] = {"step": pa.array(steps, pa.int64())}
        if sims is not None:
            timelines["sim_time"] = pa.array(np.round(sims * 1e9).astype(np.int64), pa.int64()).cast(pa.duration("ns"))
        rerun_bindings.send_arrow_chunk(path, timelines=timelines,
                                        components={_spec(c)[0]: arr for c, arr in comps.items()},
                                        recording=self._native)
        # Held until the next block: releasing numpy-backed arrow memory takes the GIL, and if
        # rerun's file thread dropped the last reference it would wait for the GIL of the thread
        # building rows, many times a block (profiled in-process: ~20 % of the recording's CPU).
        self._sent.append((timelines, comps))

    def rows(self, blk: _Block) -> None:
        """Send the block's ``blk.count`` captured steps as rows: one arrow chunk per entity.

        pa.array(numpy) shares memory and rerun may encode later on its own thread, so every
        array handed over is a fresh one, never a view into the (reused) block."""
        ep = self._ep
        c = blk.count
        if ep is None or c == 0:
            return
        m = ep.meta
        if m.replica is not None:
            replayed = np.flatnonzero(blk.replay[:c])
            if len(replayed):  # one run of rows, the episode's steps in order (Recorder.log_step)
                m.replica.replay(blk, slice(int(replayed[0]), int(replayed[-1]) + 1))
        self._sent.clear()  # the previous block's arrays: encoded by now (the GIL is ours anyway)
        steps = blk.step[:c].copy()
        sims = blk.sim[:c].copy() if m.has_sim_time else None
        force = blk.force[:c]
        agents, n, n_agents = m.agents, m.n, len(m.agents)
        raw = blk.raw[:c]
        if m.has_poses:
            pos = style.metres_to_scene(raw[:, :, :2], n, m.cell_size)
            yaw = raw[:, :, 2].copy()
        else:
            pos = style.cell_to_scene(raw[:, :, :2], n)
            yaw = None

        def send(path: str, rows: np.ndarray, comps: dict[str, pa.Array]) -> None:
            self._send(path, steps[rows], None if sims is None else sims[rows], comps)

        # --- maps: a row where a map changed (compared as whole words)
        words = blk.maps[:, :c].view(blk.word)  # [E, c, W]
        changed = np.empty((n_agents * 3, c), bool)
        changed[:, 0] = True if ep.maps is None else (words[:, 0] != ep.maps).any(axis=1)
        np.not_equal(words[:, 1:], words[:, :-1]).any(axis=2, out=changed[:, 1:])
        changed[:, force] = True
        ep.maps = words[:, c - 1].copy()
        nn = n * n
        for e in np.flatnonzero(changed.any(axis=1)):
            rows = np.flatnonzero(changed[e])
            k, ch = divmod(int(e), 3)
            img = blk.maps[e].reshape(blk.cap, n, n)[rows, ::-1]  # a fresh array, flipped: +y up
            buf = pa.ListArray.from_arrays(pa.array(np.arange(0, len(rows) * nn + 1, nn, dtype=np.int32)),
                                           pa.array(img.reshape(-1), pa.uint8()),
                                           type=_spec("SegmentationImage:buffer")[1])
            send(f"/agents/{agents[k]}/{style.MAP_KINDS[ch]}", rows, {"SegmentationImage:buffer": _rows(buf, None, len(rows))})

        # --- J: recomputed where a specific map changed, carried forward elsewhere
        spec_rows = np.flatnonzero(changed[0::3].any(axis=0))
        jac = np.full(c, np.nan)
        if len(spec_rows):
            # per agent: its rows are contiguous in the block (a strided take of all four is ~5x slower)
            bits = np.stack([np.packbits(blk.maps[3 * k, spec_rows] != UNKNOWN, axis=-1)
                             for k in range(n_agents)], axis=1)
            jac[spec_rows] = _mean_jaccard_bits(bits) if n_agents > 1 else 0.0
        last = np.where(np.isnan(jac), -1, np.arange(c))
        np.maximum.accumulate(last, out=last)
        jac = np.where(last >= 0, jac[np.maximum(last, 0)], ep.jaccard)
        ep.jaccard = float(jac[-1])

        # --- positions, squares, trajectories
        prevpos = np.concatenate([ep.pos[None] if ep.pos is not None else pos[:1] + 1.0, pos[:-1]])
        moved = (pos != prevpos).any(axis=2)
        moved[force] = True
        move_rows = np.flatnonzero(moved.any(axis=1))
        if len(move_rows):
            lengths = np.full(len(move_rows), n_agents)
            flat = pos[move_rows].reshape(-1, 2)
            send("/arena/agents", move_rows, {"Points2D:positions": _rows(_vec2("Points2D:positions", flat), lengths, len(move_rows))})
            centers = _rows(_vec2("Boxes2D:centers", flat), lengths, len(move_rows))
            send("/arena/detection", move_rows, {"Boxes2D:centers": centers})
            send("/arena/comm_range", move_rows, {"Boxes2D:centers": centers})
        self._trajectory_rows(ep, pos, moved, force, send)
        ep.pos = pos[-1].copy()

        # --- network links (coloured by network) and merges
        links, nets = blk.links[:c], blk.net[:c]
        prevl = np.concatenate([ep.links[None] if ep.links is not None else ~links[:1], links[:-1]])
        prevn = np.concatenate([ep.net[None] if ep.net is not None else nets[:1] - 1, nets[:-1]])
        net_change = moved.any(axis=1) | (links != prevl).any(axis=(1, 2)) | (nets != prevn).any(axis=1)
        ep.links, ep.net = links[-1].copy(), nets[-1].copy()
        iu0, iu1 = np.triu_indices(n_agents, k=1)
        link_rows = np.flatnonzero(net_change)
        if len(link_rows):
            pts, cnt, _ = _pair_segments(links[link_rows], pos[link_rows], iu0, iu1)
            colors = style.agent_colors(n_agents)[nets[link_rows][:, iu0][links[link_rows][:, iu0, iu1]]]
            send("/arena/links", link_rows, {
                "LineStrips2D:strips": _rows(_strips("LineStrips2D:strips", pts, np.full(len(pts) // 2, 2)), cnt, len(link_rows)),
                "LineStrips2D:colors": _rows(_packed_colors(colors), cnt, len(link_rows))})
        merged = blk.merged[:c] | blk.merged[:c].transpose(0, 2, 1)
        has_merge = merged.any(axis=(1, 2))
        prev_merge = np.concatenate([[ep.merging], has_merge[:-1]])
        merge_rows = np.flatnonzero(has_merge | prev_merge | force)
        if len(merge_rows):
            pts, cnt, _ = _pair_segments(merged[merge_rows], pos[merge_rows], iu0, iu1)
            send("/arena/merges", merge_rows, {
                "LineStrips2D:strips": _rows(_strips("LineStrips2D:strips", pts, np.full(len(pts) // 2, 2)), cnt, len(merge_rows))})
        ep.merging = bool(has_merge[-1])

        # --- TurtleBot3 extras: laser hits and headings
        if m.has_scans and yaw is not None:
            self._scan_rows(ep, blk, c, pos, yaw, send)
        if yaw is not None:
            vec = np.stack([np.cos(yaw), -np.sin(yaw)], axis=2) * 1.5  # scene v points down
            all_rows = np.arange(c)
            lengths = np.full(c, n_agents)
            send("/arena/robots", all_rows, {
                "Arrows2D:origins": _rows(_vec2("Arrows2D:origins", pos.reshape(-1, 2)), lengths, c),
                "Arrows2D:vectors": _rows(_vec2("Arrows2D:vectors", vec.reshape(-1, 2)), lengths, c)})

        # --- scalars
        all_rows = np.arange(c)

        def scalars(path: str, rows: np.ndarray, values: np.ndarray) -> None:
            values = np.array(values, np.float64, copy=True).reshape(len(rows), -1)
            send(path, rows, {"Scalars:scalars": _rows(pa.array(values.reshape(-1)), np.full(len(rows), values.shape[1]), len(rows))})
        scalars("/metrics/coverage", all_rows, blk.cov[:c])
        rew_rows = np.flatnonzero(~np.isnan(blk.rew[:c]).any(axis=1))
        if len(rew_rows):
            scalars("/metrics/reward", rew_rows, blk.rew[rew_rows])
        scalars("/metrics/team_coverage", all_rows, blk.team[:c])
        scalars("/metrics/jaccard", all_rows, jac)
        scalars("/metrics/d_shared", all_rows, blk.dsh[:c])

        # --- text events
        self._event_rows(ep, blk, c, jac, send)

    def _trajectory_rows(self, ep: _Episode, pos: np.ndarray, moved: np.ndarray, force: np.ndarray, send: Any) -> None:
        """Trajectories cost O(1) per step instead of O(t): ``recent`` holds each agent's path
        since its frozen point (at most TRAJECTORY_BLOCK moves); when an agent's recent part
        reaches TRAJECTORY_BLOCK moves, every path so far is logged once into ``frozen``."""
        c, n_agents = moved.shape
        rows = np.flatnonzero(moved.any(axis=1))
        if not len(rows):
            return
        first = 0
        if force[0]:  # an episode's reset row (always row 0: log_reset flushes first) starts the trail
            seed = ep.seed_trail or [pos[0, k: k + 1] for k in range(n_agents)]
            ep.seed_trail = None
            width = max(256, 2 * c + max(len(x) for x in seed))
            ep.trail = np.zeros((n_agents, width, 2), np.float32)
            for k, x in enumerate(seed):
                ep.trail[k, : len(x)] = x
            ep.trail_len = np.array([len(x) for x in seed], np.int64)
            ep.frozen = ep.trail_len - 1  # the path so far is frozen (empty for a fresh episode)
            first = 1
        add = moved.copy()
        add[:first] = False
        need = int(ep.trail_len.max()) + int(add.sum(axis=0).max()) + 1
        if ep.trail.shape[1] < need:
            grown = np.zeros((n_agents, max(need, 2 * ep.trail.shape[1]), 2), np.float32)
            grown[:, : ep.trail.shape[1]] = ep.trail
            ep.trail = grown
        for k in range(n_agents):  # append every new point at once, per agent
            new = pos[add[:, k], k]
            ep.trail[k, ep.trail_len[k]: ep.trail_len[k] + len(new)] = new
        lens = ep.trail_len[None, :] + np.cumsum(add, axis=0)  # [c, N] after each row
        # freezing is sequential (it resets the recent part): jump from one freeze to the next
        frozen = ep.frozen.copy()
        starts = np.empty((c, n_agents), np.int64)
        starts[:first] = frozen
        fro_rows: list[int] = []
        i = first
        while i < c:
            over = ((lens[i:] - 1 - frozen).max(axis=1) >= TRAJECTORY_BLOCK).nonzero()[0]
            j = c if not len(over) else i + int(over[0])
            starts[i:j] = frozen
            if j == c:
                break
            frozen = lens[j] - 1
            starts[j] = frozen
            fro_rows.append(j)
            i = j + 1
        ep.trail_len, ep.frozen = lens[-1].copy(), frozen.copy()
        width = ep.trail.shape[1]
        flat_trail = ep.trail.reshape(-1, 2)
        base = (np.arange(n_agents) * width)[None, :]

        def strips(st: np.ndarray, ln: np.ndarray) -> tuple[pa.Array, np.ndarray]:
            idx = _ragged((st + base).reshape(-1), ln.reshape(-1))
            return _strips("LineStrips2D:strips", flat_trail[idx], ln.reshape(-1)), np.full(len(st), n_agents)

        s, cnt = strips(starts[rows], lens[rows] - starts[rows])
        send("/arena/trajectories/recent", rows, {"LineStrips2D:strips": _rows(s, cnt, len(rows))})
        if fro_rows:
            fr = np.array(fro_rows)
            s, cnt = strips(np.zeros((len(fr), n_agents), np.int64), lens[fr])
            send("/arena/trajectories/frozen", fr, {"LineStrips2D:strips": _rows(s, cnt, len(fr))})
        if first and 0 not in fro_rows:  # an episode starts with its path so far (fresh: none) frozen
            r0 = np.array([0])
            ln = np.where(lens[0] > 1, lens[0], 0)
            s, cnt = strips(np.zeros((1, n_agents), np.int64), ln[None, :])
            send("/arena/trajectories/frozen", r0, {"LineStrips2D:strips": _rows(s, cnt, 1)})

    def _scan_rows(self, ep: _Episode, blk: _Block, c: int, pos: np.ndarray, yaw: np.ndarray, send: Any) -> None:
        m = ep.meta
        beams = blk.scans.shape[2]
        ang0 = np.deg2rad(np.arange(beams, dtype=np.float32) * (360.0 / beams))
        xy_scene_rows = np.arange(c)
        for k, a in enumerate(m.agents):
            r = blk.scans[:c, k]
            hit = np.isfinite(r) & (r > 0) & (r < SCAN_RANGE_MAX)
            # robot position back in metres from its scene coords
            px = pos[:, k, 0] * m.cell_size
            py = (m.n - pos[:, k, 1]) * m.cell_size
            ang = yaw[:, k, None] + ang0[None, :]
            rr_ = np.where(hit, r, 0.0)
            x = px[:, None] + rr_ * np.cos(ang)
            y = py[:, None] + rr_ * np.sin(ang)
            pts = style.metres_to_scene(np.stack([x[hit], y[hit]], axis=1), m.n, m.cell_size)
            send(f"/arena/scans/{a}", xy_scene_rows, {
                "Points2D:positions": _rows(_vec2("Points2D:positions", pts), hit.sum(axis=1), c)})

    def _event_rows(self, ep: _Episode, blk: _Block, c: int, jac: np.ndarray, send: Any) -> None:
        agents = ep.meta.agents
        texts: list[str] = []
        levels: list[str] = []
        rows: list[int] = []
        event = blk.merged[:c].any(axis=(1, 2)) | blk.collided[:c].any(axis=1)
        for i in range(c):
            if not (event[i] or blk.notes[i] or blk.end[i]):
                continue
            env_step = int(blk.env_step[i])
            for text, level in blk.notes[i]:
                rows.append(i), texts.append(text), levels.append(level)
            merged = blk.merged[i] | blk.merged[i].T
            seen: set[int] = set()
            for k in range(len(agents)):
                if k in seen or not merged[k].any():
                    continue
                group = sorted({k, *np.flatnonzero(merged[k]).tolist()})
                seen.update(group)
                gains = ", ".join(f"{agents[g]} +{int(blk.gain[i, g])}" for g in group)
                total = int(blk.gain[i, group].sum())
                ep.merges += 1
                rows.append(i), levels.append("INFO")
                texts.append(f"step {env_step}: merge {' + '.join(agents[g] for g in group)} "
                             f"(network {int(blk.net[i, k])}): cells gained {gains} (total {total})")
            for k in np.flatnonzero(blk.collided[i]).tolist():
                ep.collisions += 1
                act = int(blk.action[i, k])
                what = ACTION_NAMES[act] if 0 <= act < len(ACTION_NAMES) else "move"
                rows.append(i), levels.append("WARN")
                texts.append(f"step {env_step}: collision {agents[k]}: move {what} failed")
            if blk.end[i]:
                reached = blk.end[i] == "terminated"
                rows.append(i), levels.append("INFO")
                texts.append(f"episode end at step {env_step}: {'target reached' if reached else 'truncated'}; "
                             f"team coverage {blk.team[i]:.3f}, J {jac[i]:.3f}, D_shared {int(blk.dsh[i])}, "
                             f"n_steps {env_step if reached else '-'}, merges {ep.merges}, collisions {ep.collisions}")
        if rows:
            r = np.asarray(rows)
            send("/events", r, {"TextLog:text": _rows(pa.array(texts, pa.utf8()), None, len(r)),
                                "TextLog:level": _rows(pa.array(levels, pa.utf8()), None, len(r))})


# ------------------------------------------------------------------------------ where the writer runs

class _InlineSink:
    """The writer in this process: a block is free again as soon as ``rows`` returns."""

    blocks_per_shape = 1
    shared = False
    replays = False  # replaying costs this process what copying would

    def __init__(self, writer: _Writer) -> None:
        self.writer = writer

    def new_block(self, blk: _Block) -> None:
        pass

    def reset(self, meta: _EpisodeMeta) -> None:
        self.writer.reset(meta)

    def rows(self, blk: _Block) -> None:
        self.writer.rows(blk)

    def wait_free(self, blk: _Block) -> None:
        pass

    def sync(self) -> None:
        self.writer.sync()

    def close(self) -> None:
        self.writer.close()


class _ProcessSink:
    """The writer in a process of its own (``python -m explore_viz.record.worker``), fed through
    a socket pair; the captured steps travel in shared-memory blocks (double-buffered: the
    recording process fills one while the writer turns the other into rows).

    The writer finishes the file (footer included) when told to close or when this process goes
    away (socket EOF), so a crash here loses only the steps not yet handed over."""

    blocks_per_shape = 2
    shared = True
    replays = True  # the writer process replays grid steps (_Replica): this process copies no maps

    def __init__(self, path: str, app_id: str, name: str | None, recording_id: str) -> None:
        import socket
        import sys
        from multiprocessing.connection import Connection

        ours, theirs = socket.socketpair()
        env = dict(os.environ)  # the package as imported here, installed or not
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(Path(__file__).resolve().parents[2]),
                                                        env.get("PYTHONPATH")) if p)
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "explore_viz.record.worker", str(theirs.fileno())],
                                          pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, close_fds=True,
                                          env=env)
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self._synced = 0
        self._error: str | None = None
        self._closed = False
        self._send(("open", path, app_id, name, recording_id))

    def _fail(self, what: str) -> RuntimeError:
        code = self._proc.poll()
        msg = self._error or f"the writer process {'exited with code ' + str(code) if code is not None else 'stopped answering'}"
        return RuntimeError(f"recording failed while {what}: {msg}")

    def _send(self, msg: tuple[Any, ...]) -> None:
        if self._error is not None:
            raise self._fail("sending")
        try:
            self._conn.send(msg)
        except OSError:
            raise self._fail("sending") from None

    def _receive(self) -> None:
        """Handle one reply (blocks until there is one)."""
        try:
            reply = self._conn.recv()
        except (EOFError, OSError):
            raise self._fail("waiting for the writer") from None
        kind = reply[0]
        if kind == "free":
            pass  # the block's busy flag already says so (see wait_free)
        elif kind == "synced":
            self._synced += 1
        elif kind == "error":
            self._error = reply[1]
            raise self._fail("writing")

    def new_block(self, blk: _Block) -> None:
        self._send(("block", blk.name, blk.key))

    def reset(self, meta: _EpisodeMeta) -> None:
        self._send(("reset", meta))

    def rows(self, blk: _Block) -> None:
        c = blk.count
        blk.busy[0] = 1
        # ends and notes are rare: only the rows that have one travel
        self._send(("rows", blk.name, c, {i: e for i, e in enumerate(blk.end[:c]) if e},
                    {i: x for i, x in enumerate(blk.notes[:c]) if x}))
        # an error is read when the block is needed again (wait_free): a poll here cost ~50 µs

    def wait_free(self, blk: _Block) -> None:
        """A block is free again when the writer has cleared its busy flag (shared memory): no
        reply to read per block -- a system call costs ~50-100 µs between steps on this 2-core
        VM. Waiting, the writer is asked to say so as well; the flags carry no ordering, so the
        wait also looks again every millisecond."""
        while blk.busy[0]:
            blk.waiting[0] = 1
            if not blk.busy[0]:
                break
            if self._conn.poll(0.001):
                self._receive()  # "free", or an error
            elif self._proc.poll() is not None:
                raise self._fail("waiting for the writer")
        blk.waiting[0] = 0

    def sync(self) -> None:
        target = self._synced + 1
        self._send(("sync",))
        while self._synced < target:
            self._receive()

    def close(self, timeout: float = 120.0) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._send(("close",))
            while True:
                try:
                    reply = self._conn.recv()
                except (EOFError, OSError):
                    break
                if reply[0] == "closed":
                    break
                if reply[0] == "error":
                    self._error = reply[1]
        finally:
            self._conn.close()
            try:
                self._proc.wait(timeout=timeout)
            except Exception:
                self._proc.kill()
        if self._error is not None:
            raise self._fail("closing")


SHM_ROOM_NEEDED = 64 * 2**20  # bytes free in /dev/shm to use a writer process by default
# (two 50x50, 4-agent blocks of 256 steps take 16 MiB; containers often have only 64 MiB, and a
# write to shared memory beyond what is free kills the process with SIGBUS)


def _shared_memory_room() -> int:
    """Bytes free where POSIX shared memory lives (Linux /dev/shm); 0 when unknown."""
    try:
        st = os.statvfs("/dev/shm")
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize


def _release_blocks(blocks: dict[Any, list[_Block]]) -> None:
    for group in blocks.values():
        for blk in group:
            blk.release(unlink=True)
    blocks.clear()


# Strong references: a recorder the caller dropped without close() still gets every step and its
# footer at interpreter exit (losing data to garbage collection would be worse than the memory).
_OPEN_RECORDERS: "set[Recorder]" = set()


@atexit.register
def _close_open_recorders() -> None:
    """A script that forgets ``close()`` still gets every step and a footer."""
    for rec in list(_OPEN_RECORDERS):
        try:
            rec.close()
        except Exception:
            pass


# ------------------------------------------------------------------------------ the recorder

class Recorder:
    """Stream a run to a rerun recording: ``.rrd`` file, or in memory (``path=None``).

    ``rec.log_reset(env, infos)`` after ``env.reset``; ``rec.log_step(env, actions, rewards,
    infos)`` after every ``env.step``; ``rec.close()`` at the end (or use it as a context
    manager). Works with ``ExplorationEnv`` and ``TurtleBotEnv`` (laser scans, robot poses and
    the ``sim_time`` timeline when the env has them). Several episodes can go into one
    recording: each ``log_reset`` continues the ``step`` timeline after the last step logged.

    A bad path raises :class:`UserError` here, before any run. ``log_step`` only copies the
    step's state into a buffer; every ``flush_steps`` steps or ``flush_seconds`` s (and at
    ``flush``/``close``/``drain_bytes``/the next ``log_reset``) the buffered steps go to the
    writer, which turns them into rows and streams them to the file. File recordings run the
    writer in a process of its own (``background=False`` keeps it in this one; so does a lack of
    free shared memory), so recording costs the stepping process little more than the copy. A crash loses at most the steps since
    the last flush; ``close`` (also run at interpreter exit) writes the footer. Thread-safe (one
    lock); every row carries explicit times, so any thread may call it.
    """

    def __init__(self, path: str | os.PathLike[str] | None, app_id: str = APP_ID, *,
                 name: str | None = None, flush_steps: int = 256, flush_seconds: float = 1.0,
                 background: bool | None = None) -> None:
        self.path: Path | None = None if path is None else check_writable(path)
        if flush_steps < 1:
            raise ValueError(f"flush_steps must be >= 1, got {flush_steps}")
        self.app_id = app_id
        self.name = name
        self.flush_steps = int(flush_steps)
        self.flush_seconds = float(flush_seconds)
        if background and self.path is None:
            raise ValueError("background=True needs a file path (memory recordings stay in this process)")
        if background is None:  # files: a writer process, when shared memory has room for its blocks
            background = self.path is not None and _shared_memory_room() >= SHM_ROOM_NEEDED
        self.background = bool(background)
        recording_id = str(uuid.uuid4())
        self._writer: _Writer | None = None
        if self.background:
            self._sink: Any = _ProcessSink(str(self.path), app_id, name, recording_id)
        else:
            self._writer = _Writer(None if self.path is None else str(self.path), app_id, name, recording_id)
            self._sink = _InlineSink(self._writer)
        self._lock = threading.RLock()
        self._last_flush = time.monotonic()
        self._blocks: dict[tuple[int, int, int, int], list[_Block]] = {}
        self._block: _Block | None = None
        self._agents: list[str] = []
        self._index: dict[str, int] = {}
        self._fast = False  # the env has a batched core with B = 1: capture straight from its arrays
        self._fast_core: Any = None
        self._replaying = False  # this episode's steps are replayed by the writer process
        self._replayed = 0  # the env step the writer's replica is at
        self._fast_views: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._done = False
        self._has_poses = self._has_scans = self._has_sim_time = False
        self._offset = 0
        self._next_step = 0
        self._episodes = 0
        self._closed = False
        self.steps_logged = 0
        _OPEN_RECORDERS.add(self)
        weakref.finalize(self, _release_blocks, self._blocks)  # shared memory never outlives it

    # ------------------------------------------------------------------------------ public API

    def log_reset(self, env: Any, infos: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        """Start an episode: per-episode constants, the ground-truth arena and the first maps."""
        with self._lock:
            self._check_open()
            self._hand_off()
            agents = _agent_names(env)
            cfg = env.config
            n = int(cfg.grid_size)
            scans = getattr(env, "scans", None)
            beams = len(next(iter(scans.values()))) if scans else 0
            self._agents, self._index = agents, {a: k for k, a in enumerate(agents)}
            self._has_poses = getattr(env, "robot_poses", None) is not None
            self._has_scans = scans is not None
            self._has_sim_time = getattr(env, "sim_time", None) is not None
            core = getattr(env, "core", None)
            self._fast = (not self._has_poses and not self._has_scans and getattr(core, "num_envs", 0) == 1
                          and hasattr(core, "last_info") and getattr(core, "maps", None) is not None
                          and core.maps.shape[1:] == (len(agents), 3, n, n))
            # the core updates these arrays in place (never rebinds them): views made once per episode
            self._fast_core = core if self._fast else None
            self._fast_views = ((core.maps[0].reshape(len(agents) * 3, n * n), core.positions[0], core.links[0])
                                if self._fast else None)
            self._use_block((self.flush_steps, len(agents), n, beams))
            # step == env.step_count where the timeline allows it (a recording started mid-episode
            # begins at that step); a later episode continues after the last logged step
            t_start = max(self._next_step, int(env.step_count))
            self._offset = t_start - int(env.step_count)
            seed_trail = None
            if not self._has_poses and int(env.step_count) > 0 and getattr(env, "trajectories", None):
                seed_trail = [_dedupe(style.cell_to_scene(np.asarray(env.trajectories[a], np.float32).reshape(-1, 2), n))
                              for a in agents]  # a recording started mid-episode keeps the path so far
            self._episodes += 1
            self._done = False
            self._replaying = self._fast and self._sink.replays
            self._replayed = int(env.step_count)
            self._sink.reset(_EpisodeMeta(
                agents=agents, n=n, cell_size=float(cfg.cell_size), t0=t_start, has_sim_time=self._has_sim_time,
                has_scans=self._has_scans, has_poses=self._has_poses, arena=np.array(env.arena, np.uint8),
                sim_time=float(env.sim_time) if self._has_sim_time else 0.0,
                detection_pad=int(cfg.detection_pad), comm_pad=int(cfg.comm_pad), seed_trail=seed_trail,
                replica=_Replica.of(core) if self._replaying else None))
            i = self._capture_reset_fast(env) if self._fast else self._capture_slow(env, None, None, infos, None)
            blk = self._block
            blk.force[i] = True
            what = (f"episode {self._episodes} start" if int(env.step_count) == 0 else
                    f"episode {self._episodes}: recording starts at step {int(env.step_count)}")
            blk.notes[i].append((f"{what}: {len(agents)} agents, {n}x{n} arena, "
                                 f"study case {getattr(cfg, 'study_case', '?')}", "INFO"))
            self._end_of_step()

    def log_step(self, env: Any, actions: Mapping[str, int] | None, rewards: Mapping[str, float] | None,
                 infos: Mapping[str, Mapping[str, Any]], *,
                 terminations: Mapping[str, bool] | None = None,
                 truncations: Mapping[str, bool] | None = None,
                 observations: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> None:
        """Log the state after one ``env.step`` (call once per step, after the step).

        ``terminations``/``truncations`` (as returned by ``env.step``) say when the episode
        ended; without them the end is inferred from coverage and ``max_steps``. ``observations``
        (the step's) save the generic path reading the maps back; an env with a batched core is
        read directly and needs neither.
        """
        with self._lock:
            if self._closed:
                raise RuntimeError("Recorder is closed")
            if self._block is None:
                raise RuntimeError("Recorder.log_step before log_reset")
            if self._fast and infos is not None and env.core is self._fast_core:
                i = self._capture_fast(env.core, rewards)
            else:
                self._replaying = False
                i = self._capture_slow(env, actions, rewards, infos, observations)
                self._block.force[i] = False
            if not self._done:
                how = _episode_over(env, terminations, truncations)
                if how is not None:
                    self._done = True
                    self._block.end[i] = how
            self.steps_logged += 1
            blk = self._block
            if blk.count >= blk.cap or time.monotonic() - self._last_flush >= self.flush_seconds:
                self._hand_off()

    def flush(self) -> None:
        """Send every buffered step and wait until it is written to the file / memory sink."""
        with self._lock:
            if not self._closed:
                self._hand_off()
                self._sink.sync()

    def close(self) -> None:
        """Flush, finalize the file (footer) and release the stream. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            _OPEN_RECORDERS.discard(self)
            try:
                self._hand_off()
            finally:
                try:
                    self._sink.close()
                finally:
                    _release_blocks(self._blocks)
                    self._block = None

    def drain_bytes(self) -> bytes:
        """The whole recording so far as ``.rrd`` bytes (for a browser download).

        Does not consume: a later call returns the longer recording. In memory mode the result
        is a complete file (footer included; several drains are merged with the bundled rerun
        CLI). For a file recording still open it is the file as streamed so far (no footer yet:
        the viewer opens it, ``rerun rrd verify`` wants the footer ``close`` writes).
        """
        with self._lock:
            if not self._closed:
                self.flush()
            if self.path is not None:
                return self.path.read_bytes() if self.path.exists() else b""
            assert self._writer is not None
            return self._writer.drain(self._closed)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def current_step(self) -> int:
        """The ``step`` value the next ``log_reset`` would start at."""
        return self._next_step

    # ------------------------------------------------------------------------------ buffers

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("Recorder is closed")

    def _use_block(self, key: tuple[int, int, int, int]) -> None:
        if self._block is not None and self._block.key == key:
            return
        blocks = self._blocks.get(key)
        if blocks is None:
            blocks = [_Block(*key, shared=self._sink.shared) for _ in range(self._sink.blocks_per_shape)]
            for blk in blocks:
                self._sink.new_block(blk)
            self._blocks[key] = blocks
        self._block = blocks[0]
        self._sink.wait_free(self._block)

    def _hand_off(self) -> None:
        """Give the buffered steps to the writer and continue in a free block."""
        self._last_flush = time.monotonic()
        blk = self._block
        if blk is None or blk.count == 0:
            return
        self._settle(blk)
        self._sink.rows(blk)
        blk.count = 0
        blocks = self._blocks[blk.key]
        nxt = blocks[(blocks.index(blk) + 1) % len(blocks)]
        self._sink.wait_free(nxt)
        self._block = nxt

    def _end_of_step(self) -> None:
        blk = self._block
        if blk.count >= blk.cap or time.monotonic() - self._last_flush >= self.flush_seconds:
            self._hand_off()

    # ------------------------------------------------------------------------------ capture

    def _row(self, env: Any) -> tuple[_Block, int, int, int]:
        blk = self._block
        if blk.count == blk.cap:
            self._hand_off()
            blk = self._block
        i = blk.count
        env_step = int(env.step_count)
        t = self._offset + env_step
        blk.count = i + 1
        self._next_step = t + 1
        blk.end[i] = None
        return blk, i, env_step, t

    def _capture_fast(self, core: Any, rewards: Mapping[str, float] | None) -> int:
        """One step of an env with a batched core (B = 1). The step's info arrays and rewards are
        fresh objects every step: kept by reference and written into the block all at once at
        the hand-off (``_settle``: a few array ops per block instead of a dozen per step). What
        the core updates in place -- maps, positions, links -- the writer process replays from
        the actions (``_Replica``); otherwise (writer in this process, or a step the replay
        cannot follow) it is copied here. Profiled: work here runs ~2x slower between env steps
        than in a loop of its own, and the maps copy alone was ~4 µs of a ~50 µs step."""
        blk = self._block
        if blk.count == blk.cap:
            self._hand_off()
            blk = self._block
        i = blk.count
        blk.count = i + 1
        info = core.last_info
        env_step = int(info["step"][0])
        replay = self._replaying and env_step == self._replayed + 1
        if replay:
            self._replayed = env_step
        else:
            self._replaying = False  # a step it did not see: copy from now on, this episode
            maps, positions, links = blk.row_views(i)
            src_maps, src_positions, src_links = self._fast_views
            np.copyto(maps, src_maps)
            np.copyto(positions, src_positions)
            np.copyto(links, src_links)
        t = self._offset + env_step
        self._next_step = t + 1
        blk.end[i] = None
        # the rewards dict is the caller's: its values now, in agent order
        blk.pending.append((i, t, env_step, info, None if rewards is None else [rewards[a] for a in self._agents],
                            replay))
        notes = blk.notes[i]
        if notes:
            notes.clear()
        return i

    def _capture_reset_fast(self, env: Any) -> int:
        """An episode's first row (or a recording's) straight from the batched core: what
        ``_capture_slow`` reads through the env's views, without its per-agent calls."""
        from explore_viz.env.core import network_of, team_coverage_of

        blk, i, env_step, t = self._row(env)
        core = self._fast_core
        for dst, src in zip(blk.row_views(i), self._fast_views):
            np.copyto(dst, src)
        coverage = core.coverage[0]
        blk.merged[i] = False
        blk.collided[i] = False
        blk.net[i] = network_of(core.reach[0])
        blk.gain[i] = 0
        blk.action[i] = -1
        blk.cov[i] = coverage
        blk.rew[i] = np.nan
        blk.team[i] = team_coverage_of(coverage)
        blk.dsh[i] = core.d_shared[0]
        blk.step[i] = t
        blk.env_step[i] = env_step
        blk.replay[i] = False
        blk.sim[i] = 0.0
        blk.notes[i] = []
        return i

    def _settle(self, blk: _Block) -> None:
        """Write the kept per-step infos of ``_capture_fast`` rows into the block."""
        pending = blk.pending
        if not pending:
            return
        first, count = pending[0][0], len(pending)
        rows: Any = slice(first, first + count)
        if pending[-1][0] != first + count - 1:  # not one run of rows (a reset row in between)
            rows = np.fromiter((p[0] for p in pending), np.int64, count)
        infos = [p[3] for p in pending]

        def stack(key: str) -> np.ndarray:
            return np.concatenate([info[key] for info in infos])  # each [1, ...]: B = 1

        copied = [r for r, p in enumerate(pending) if not p[5]]  # replayed rows get these from the replica
        if copied:
            whole = len(copied) == count
            at = rows if whole else np.asarray([pending[r][0] for r in copied])
            kept = infos if whole else [infos[r] for r in copied]
            for field, key in (("merged", "exchange"), ("collided", "collided"), ("net", "network"),
                               ("gain", "comm_gain"), ("team", "team_coverage"), ("cov", "coverage"),
                               ("dsh", "d_shared")):
                getattr(blk, field)[at] = np.concatenate([info[key] for info in kept])
        if len(copied) < count:  # what the replay is checked by: the env's figures at its last row
            r = count - len(copied) - 1  # replayed rows come first (a replay stops for the episode)
            blk.cov[pending[r][0]] = infos[r]["coverage"][0]
            blk.dsh[pending[r][0]] = infos[r]["d_shared"][0]
        blk.action[rows] = stack("actions")
        blk.force[rows] = False
        if not copied:  # all replayed: consecutive env steps, checked one by one in _capture_fast
            blk.replay[rows] = True
            blk.env_step[rows] = np.arange(pending[0][2], pending[0][2] + count)
            blk.step[rows] = np.arange(pending[0][1], pending[0][1] + count)
        else:
            blk.replay[rows] = [p[5] for p in pending]
            blk.step[rows] = np.fromiter((p[1] for p in pending), np.int64, count)
            blk.env_step[rows] = np.fromiter((p[2] for p in pending), np.int64, count)
        rewards = [p[4] for p in pending]
        if None in rewards:
            nan = [np.nan] * blk.rew.shape[1]
            rewards = [nan if r is None else r for r in rewards]
        blk.rew[rows] = rewards
        pending.clear()

    def _capture_slow(self, env: Any, actions: Mapping[str, int] | None, rewards: Mapping[str, float] | None,
                      infos: Mapping[str, Mapping[str, Any]] | None,
                      observations: Mapping[str, Mapping[str, np.ndarray]] | None) -> int:
        """One step of any env with the documented views (maps, positions or robot poses, links,
        coverage; TurtleBot3: scans, sim_time); ``infos`` None: reset row or recording start."""
        blk, i, env_step, t = self._row(env)
        agents = self._agents
        n = int(env.config.grid_size)
        maps = blk.maps[:, i].reshape(len(agents), 3, n, n)  # a view into the block
        if observations is not None:
            for k, a in enumerate(agents):
                maps[k] = observations[a]["observation"]
        else:
            for k, a in enumerate(agents):
                maps[k, 0] = env.agent_specific_map(a)
                maps[k, 1] = env.collaborative_map(a)
                maps[k, 2] = env.transmission_map(a)
        if self._has_poses:
            poses = env.robot_poses
            blk.raw[i] = [tuple(poses[a][:3]) for a in agents]
        else:
            p = env.positions
            blk.raw[i] = [(*p[a], 0.0) for a in agents]
        if self._has_scans:
            scans = env.scans
            for k, a in enumerate(agents):
                blk.scans[i, k] = scans[a]
        blk.links[i] = env.links
        blk.merged[i] = False
        if infos is not None:
            idx = self._index
            for k, a in enumerate(agents):
                inf = infos[a]
                blk.cov[i, k] = inf["coverage"]
                blk.net[i, k] = inf["network"]
                blk.gain[i, k] = inf.get("comm_gain", 0)
                blk.collided[i, k] = inf.get("collided", False)
                x = inf.get("action")
                blk.action[i, k] = -1 if x is None else x
                for b in inf.get("merged_with") or ():
                    blk.merged[i, k, idx[b]] = True
        else:
            blk.cov[i] = _coverages(env, agents)
            blk.net[i] = network_ids(np.asarray(env.links, bool))
            blk.gain[i] = 0
            blk.collided[i] = False
            blk.action[i] = [int(actions[a]) for a in agents] if actions is not None else -1
        blk.rew[i] = np.nan if rewards is None else [rewards[a] for a in agents]
        blk.team[i] = env.team_coverage
        blk.dsh[i] = env.d_shared
        blk.step[i] = t
        blk.env_step[i] = env_step
        blk.replay[i] = False
        blk.sim[i] = float(env.sim_time) if self._has_sim_time else 0.0
        robot = getattr(env, "collided_robot", None)
        blk.notes[i] = [] if robot is None else [(f"step {env_step}: {robot} in contact (robot collision)", "WARN")]
        return i


def _pair_segments(pairs: np.ndarray, pos: np.ndarray, iu0: np.ndarray, iu1: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For rows of symmetric pair matrices ``[R, N, N]``: the 2-point segments between the
    paired agents' positions ``[R, N, 2]`` (flat points), the segment count per row, and the
    (row, pair) indices."""
    sel = pairs[:, iu0, iu1]  # [R, P]
    r_idx, p_idx = np.nonzero(sel)
    a = pos[r_idx, iu0[p_idx]]
    b = pos[r_idx, iu1[p_idx]]
    pts = np.stack([a, b], axis=1).reshape(-1, 2)
    return pts, sel.sum(axis=1), np.stack([r_idx, p_idx], axis=1)


@functools.lru_cache(maxsize=1)
def _map_context() -> rr.AnnotationContext:
    return rr.AnnotationContext(list(style.MAP_CLASSES))


@functools.lru_cache(maxsize=1)
def _transmission_context() -> rr.AnnotationContext:
    return rr.AnnotationContext(list(style.TRANSMISSION_CLASSES))


@functools.lru_cache(maxsize=8)
def _episode_constants(agents: tuple[str, ...], n: int, dpad: int, cpad: int, scans: bool, poses: bool
                       ) -> list[tuple[str, Any]]:
    """(path, archetype) pairs logged at every episode start; built once per episode shape."""
    n_agents = len(agents)
    colors = style.agent_colors(n_agents)
    fmt = rr.components.ImageFormat(width=n, height=n, channel_datatype="U8")
    out: list[tuple[str, Any]] = []
    for a in agents:
        for kind in style.MAP_KINDS:
            out.append((f"/agents/{a}/{kind}", rr.SegmentationImage.from_fields(format=fmt, draw_order=0.0)))
    out += [
        ("/arena/agents", rr.Points2D.from_fields(colors=colors, radii=0.45, labels=list(agents), show_labels=False,
                                                  draw_order=style.DRAW_AGENTS)),
        ("/arena/detection", rr.Boxes2D.from_fields(half_sizes=np.full((n_agents, 2), dpad + 0.5, np.float32),
                                                    colors=style.agent_colors(n_agents, 220), radii=0.08,
                                                    draw_order=style.DRAW_DETECTION)),
        ("/arena/comm_range", rr.Boxes2D.from_fields(half_sizes=np.full((n_agents, 2), cpad + 0.5, np.float32),
                                                     colors=style.agent_colors(n_agents, 110), radii=0.05,
                                                     draw_order=style.DRAW_COMM)),
        ("/arena/trajectories/frozen", rr.LineStrips2D.from_fields(colors=style.agent_colors(n_agents, 200), radii=0.1,
                                                                   draw_order=style.DRAW_TRAJECTORY)),
        ("/arena/trajectories/recent", rr.LineStrips2D.from_fields(colors=style.agent_colors(n_agents, 200), radii=0.1,
                                                                   draw_order=style.DRAW_TRAJECTORY)),
        ("/arena/links", rr.LineStrips2D.from_fields(radii=0.12, draw_order=style.DRAW_LINKS)),
        ("/arena/merges", rr.LineStrips2D.from_fields(radii=0.3, colors=[style.MERGE_COLOR], draw_order=style.DRAW_MERGES)),
        ("/metrics/coverage", rr.SeriesLines(names=list(agents), colors=colors)),
        ("/metrics/reward", rr.SeriesLines(names=list(agents), colors=colors)),
        ("/metrics/team_coverage", rr.SeriesLines(names="team coverage", colors=(20, 20, 20))),
        ("/metrics/jaccard", rr.SeriesLines(names="J (mean pairwise Jaccard)", colors=(120, 60, 160))),
        ("/metrics/d_shared", rr.SeriesLines(names="D_shared (cells)", colors=(200, 120, 0))),
    ]
    if scans:
        out += [(f"/arena/scans/{a}", rr.Points2D.from_fields(colors=colors[k], radii=0.12, draw_order=style.DRAW_SCANS))
                for k, a in enumerate(agents)]
    if poses:
        out.append(("/arena/robots", rr.Arrows2D.from_fields(colors=colors, radii=0.12, draw_order=style.DRAW_AGENTS)))
    return out


def _episode_over(env: Any, terminations: Mapping[str, bool] | None,
                  truncations: Mapping[str, bool] | None) -> str | None:
    if terminations is not None and any(terminations.values()):
        return "terminated"
    if truncations is not None and any(truncations.values()):
        return "truncated"
    if terminations is None and truncations is None:  # infer when the caller did not say
        cfg = env.config
        if reaches_target(float(env.team_coverage), float(cfg.coverage_target)):
            return "terminated"
        if int(env.step_count) >= int(cfg.max_steps):
            return "truncated"
    return None


def _dedupe(points: np.ndarray) -> np.ndarray:
    """Drop consecutive repeats (stays) from a path of scene points."""
    if len(points) < 2:
        return points
    keep = np.concatenate([[True], (points[1:] != points[:-1]).any(axis=1)])
    return points[keep]


def _agent_names(env: Any) -> list[str]:
    names = getattr(env, "possible_agents", None)
    return list(names) if names else list(env.config.agent_names)


def _coverages(env: Any, agents: Sequence[str]) -> list[float]:
    cov = getattr(env, "coverage", None)
    if isinstance(cov, Mapping):
        return [float(cov[a]) for a in agents]
    free = max(int((np.asarray(env.arena) == 0).sum()), 1)
    return [float((np.asarray(env.collaborative_map(a)) == 0).sum()) / free for a in agents]


def _merge_rrd(pieces: list[bytes]) -> bytes:
    """Merge complete .rrd byte strings (memory-sink drains) into one with the rerun CLI bundled
    in rerun-sdk (``rerun rrd merge``): drained pieces cannot simply be concatenated (each
    carries its own footer)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if not exe.exists():
        raise RuntimeError(f"cannot merge recording pieces: rerun CLI not found at {exe}")
    with tempfile.TemporaryDirectory(prefix="explore-viz-rrd-") as d:
        files = []
        for i, piece in enumerate(pieces):
            f = Path(d) / f"piece{i}.rrd"
            f.write_bytes(piece)
            files.append(str(f))
        out = subprocess.run([str(exe), "rrd", "merge", *files], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, check=False)
    if out.returncode != 0 or not out.stdout:
        raise RuntimeError(f"rerun rrd merge failed: {out.stderr.decode(errors='replace').strip()[-200:]}")
    return out.stdout


__all__ = ["APP_ID", "Recorder", "batched_mean_jaccard", "check_writable"]
