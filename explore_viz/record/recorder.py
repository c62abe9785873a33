"""`Recorder`: stream exploration runs (grid world and TurtleBot3 world) to rerun `.rrd` files.

See the package docstring (explore_viz/record/__init__.py) for entity paths and timelines.

Why it is built this way (profiled at paper defaults, where an env step costs ~55-75 µs):
- ``rr.log`` costs 25-150 µs per entity and ``rr.send_columns`` 150-300 µs per call, mostly in
  the SDK's Python conversion layer; ~25 entities per step that way cost ~10x the env step.
- So ``log_step`` only copies the step's state into preallocated arrays / small lists
  (~18 µs). At a flush (every ``flush_steps`` steps or ``flush_seconds`` s, and at
  ``close``/``drain_bytes``/the next ``log_reset``) the buffered steps become rows vectorized,
  and each entity goes out as one arrow chunk straight to the rerun binding, with the
  component descriptors and arrow types the SDK itself produces (looked up once).
- Only what changed becomes a row: a map when one of its cells changed (whole-word compare),
  positions / squares / trajectories when an agent moved, network lines when a link or a
  position changed, merge lines when merges start or stop; per-episode constants (colours,
  sizes, image formats, series names) only when they differ from the previous episode's.
"""

from __future__ import annotations

import functools
import os
import subprocess
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun_bindings

from explore_viz.env.grid import ACTION_NAMES, UNKNOWN, network_ids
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


# pa.array(numpy) shares the numpy memory, and rerun may encode a chunk later on its own thread:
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
    bits = np.packbits(specific_maps.reshape(r, n_agents, -1) != UNKNOWN, axis=-1)
    sizes = np.bitwise_count(bits).sum(axis=-1, dtype=np.int64)
    iu0, iu1 = np.triu_indices(n_agents, k=1)
    inter = np.bitwise_count(bits[:, iu0] & bits[:, iu1]).sum(axis=-1, dtype=np.int64)  # [R, P]
    union = sizes[:, iu0] + sizes[:, iu1] - inter
    j = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    return j.mean(axis=1)


# ------------------------------------------------------------------------------ buffers

class _Block:
    """The raw state of up to ``cap`` steps, captured by log_step and turned into rows at flush."""

    def __init__(self, cap: int, n_agents: int, n: int, scan_beams: int) -> None:
        self.cap, self.count = cap, 0
        nn = n * n
        # entity-major [agent*3 + kind, step, cell]: an entity's rows are contiguous in time, so
        # sending them needs no gather; compared as whole words (uint64/32/16 when n*n allows)
        self.maps = np.zeros((n_agents * 3, cap, nn), np.uint8)
        self.word = next(w for w in (np.uint64, np.uint32, np.uint16, np.uint8) if nn % np.dtype(w).itemsize == 0)
        self.pos = np.zeros((cap, n_agents, 2), np.float32)  # scene coordinates
        self.yaw = np.zeros((cap, n_agents), np.float32)
        self.scans = np.zeros((cap, n_agents, max(scan_beams, 1)), np.float32)
        self.links = np.zeros((cap, n_agents, n_agents), bool)
        self.net = np.zeros((cap, n_agents), np.int64)
        self.merged = np.zeros((cap, n_agents, n_agents), bool)
        self.collided = np.zeros((cap, n_agents), bool)
        self.gain = np.zeros((cap, n_agents), np.int64)
        self.action = np.zeros((cap, n_agents), np.int64)
        self.cov = np.zeros((cap, n_agents), np.float64)
        self.rew = np.zeros((cap, n_agents), np.float64)
        self.team = np.zeros(cap, np.float64)
        self.dsh = np.zeros(cap, np.float64)
        self.step = np.zeros(cap, np.int64)
        self.env_step = np.zeros(cap, np.int64)
        self.sim = np.zeros(cap, np.float64)
        self.force = np.zeros(cap, bool)  # episode's first row: log everything
        self.end: list[str | None] = [None] * cap
        self.notes: list[list[tuple[str, str]]] = [[] for _ in range(cap)]
        # captured cheaply per step, turned into the arrays above by materialize()
        self.raw = np.zeros((cap, n_agents, 3), np.float32)  # (y, x, 0) cells or (x, y, yaw) metres
        self.small: list[tuple[Any, ...]] = []

    def materialize(self, ep: "_Episode") -> None:
        """Move the per-step Python values into the arrays (one bulk conversion per flush)."""
        c = self.count
        small, self.small = self.small, []
        cols = list(zip(*small))
        self.raw[:c] = cols[12]
        if ep.has_poses:
            self.pos[:c] = style.metres_to_scene(self.raw[:c, :, :2], ep.n, ep.cell_size)
            self.yaw[:c] = self.raw[:c, :, 2]
        else:
            self.pos[:c] = style.cell_to_scene(self.raw[:c, :, :2], ep.n)
        self.step[:c], self.env_step[:c], self.sim[:c] = cols[0], cols[1], cols[2]
        self.cov[:c], self.net[:c], self.gain[:c] = cols[3], cols[4], cols[5]
        self.collided[:c], self.action[:c] = cols[6], cols[7]
        self.rew[:c] = [np.full(len(ep.agents), np.nan) if r is None else r for r in cols[8]]
        self.team[:c], self.dsh[:c] = cols[9], cols[10]
        self.merged[:c] = False
        for i, pairs in enumerate(cols[11]):
            for k, j in pairs:
                self.merged[i, k, j] = True


@dataclass
class _Episode:
    """Per-episode state kept across flushes to log only what changed."""

    agents: list[str]
    n: int
    cell_size: float
    offset: int  # global step = offset + env.step_count
    has_sim_time: bool
    has_scans: bool
    has_poses: bool
    block: _Block
    index: dict[str, int] = field(default_factory=dict)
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
    seed_trail: list[np.ndarray] | None = None  # path before the recording started (scene points)
    collisions: int = 0
    merges: int = 0
    done: bool = False


class Recorder:
    """Stream a run to a rerun recording: ``.rrd`` file, or in memory (``path=None``).

    ``rec.log_reset(env, infos)`` after ``env.reset``; ``rec.log_step(env, actions, rewards,
    infos)`` after every ``env.step``; ``rec.close()`` at the end (or use it as a context
    manager). Works with ``ExplorationEnv`` and ``TurtleBotEnv`` (laser scans, robot poses and
    the ``sim_time`` timeline when the env has them). Several episodes can go into one
    recording: each ``log_reset`` continues the ``step`` timeline after the last step logged.

    A bad path raises :class:`UserError` here, before any run. File recordings stream as the run
    goes: buffered steps reach the file at every flush (every ``flush_steps`` steps or
    ``flush_seconds`` s, whichever first), so a crash loses at most the steps since the last
    flush; ``close`` writes the footer. Thread-safe (one lock); every row carries explicit
    times, so any thread may call it.
    """

    def __init__(self, path: str | os.PathLike[str] | None, app_id: str = APP_ID, *,
                 name: str | None = None, flush_steps: int = 256, flush_seconds: float = 1.0) -> None:
        self.path: Path | None = None if path is None else check_writable(path)
        if flush_steps < 1:
            raise ValueError(f"flush_steps must be >= 1, got {flush_steps}")
        self.app_id = app_id
        self.name = name
        self.flush_steps = int(flush_steps)
        self.flush_seconds = float(flush_seconds)
        self._rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
        self._rec.set_log_time_enabled(False)  # only our timelines: step (and sim_time)
        self._native = self._rec.to_native()
        self._memory: Any = None
        self._pieces: list[bytes] = []
        self._attached = False
        self._blueprint_key: tuple[Any, ...] | None = None
        self._constants_key: tuple[Any, ...] | None = None
        self._lock = threading.RLock()
        self._last_flush = time.monotonic()
        self._ep: _Episode | None = None
        self._next_step = 0
        self._episodes = 0
        self._closed = False
        self.steps_logged = 0

    # ------------------------------------------------------------------------------ public API

    def log_reset(self, env: Any, infos: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        """Start an episode: per-episode constants, the ground-truth arena and the first maps."""
        with self._lock:
            self._check_open()
            self._flush_rows()
            agents = _agent_names(env)
            cfg = env.config
            n = int(cfg.grid_size)
            scans = getattr(env, "scans", None)
            beams = len(next(iter(scans.values()))) if scans else 0
            self._attach(agents, n, scans is not None)
            # step == env.step_count where the timeline allows it (a recording started mid-episode
            # begins at that step); a later episode continues after the last logged step
            t_start = max(self._next_step, int(env.step_count))
            offset = t_start - int(env.step_count)
            old = self._ep.block if self._ep is not None else None
            if old is not None and old.maps.shape == (len(agents) * 3, self.flush_steps, n * n) \
                    and old.scans.shape[2] == max(beams, 1):
                block = old
            else:
                block = _Block(self.flush_steps, len(agents), n, beams)
            seed_trail = None
            if getattr(env, "robot_poses", None) is None and getattr(env, "trajectories", None):
                seed_trail = [_dedupe(style.cell_to_scene(np.asarray(env.trajectories[a], np.float32).reshape(-1, 2), n))
                              for a in agents]  # a recording started mid-episode keeps the path so far
            ep = _Episode(agents=agents, n=n, cell_size=float(cfg.cell_size), offset=offset, seed_trail=seed_trail,
                          has_sim_time=getattr(env, "sim_time", None) is not None,
                          has_scans=scans is not None, has_poses=getattr(env, "robot_poses", None) is not None,
                          block=block, index={a: k for k, a in enumerate(agents)})
            self._ep = ep
            self._episodes += 1
            t0 = offset + int(env.step_count)
            self._log_constants(env, ep, t0)
            i = self._capture(env, ep, None, None, infos, None)
            block.force[i] = True
            what = (f"episode {self._episodes} start" if int(env.step_count) == 0 else
                    f"episode {self._episodes}: recording starts at step {int(env.step_count)}")
            block.notes[i].append((f"{what}: {len(agents)} agents, {n}x{n} arena, "
                                   f"study case {getattr(cfg, 'study_case', '?')}", "INFO"))
            self._end_of_step()

    def log_step(self, env: Any, actions: Mapping[str, int] | None, rewards: Mapping[str, float] | None,
                 infos: Mapping[str, Mapping[str, Any]], *,
                 terminations: Mapping[str, bool] | None = None,
                 truncations: Mapping[str, bool] | None = None,
                 observations: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> None:
        """Log the state after one ``env.step`` (call once per step, after the step).

        ``terminations``/``truncations`` (as returned by ``env.step``) say when the episode
        ended; without them the end is inferred from coverage and ``max_steps``. Passing the
        step's ``observations`` saves reading the maps back from the env (a little faster).
        """
        with self._lock:
            self._check_open()
            ep = self._ep
            if ep is None:
                raise RuntimeError("Recorder.log_step before log_reset")
            i = self._capture(env, ep, actions, rewards, infos, observations)
            blk = ep.block
            blk.force[i] = False
            if not ep.done:
                how = _episode_over(env, terminations, truncations)
                if how is not None:
                    ep.done = True
                    blk.end[i] = how
            self.steps_logged += 1
            self._end_of_step()

    def _flush_locked(self) -> None:
        self._flush_rows()
        if self._attached:
            self._rec.flush()

    def flush(self) -> None:
        """Send every buffered step and wait until rerun has written it to its sink."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def close(self) -> None:
        """Flush, finalize the file (footer) and release the stream. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._flush_locked()
            if self._attached:
                if self._memory is not None:
                    self._take_piece()
                self._rec.disconnect()
            self._closed = True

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
            if not self._closed and self._memory is not None:
                self._take_piece()
            if not self._pieces:
                return b""
            if len(self._pieces) > 1:
                self._pieces = [_merge_rrd(self._pieces)]
            return self._pieces[0]

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def current_step(self) -> int:
        """The ``step`` value the next ``log_reset`` would start at."""
        return self._next_step

    # ------------------------------------------------------------------------------ sinks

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

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("Recorder is closed")

    # ------------------------------------------------------------------------------ capture

    def _capture(self, env: Any, ep: _Episode, actions: Mapping[str, int] | None,
                 rewards: Mapping[str, float] | None, infos: Mapping[str, Mapping[str, Any]] | None,
                 observations: Mapping[str, Mapping[str, np.ndarray]] | None) -> int:
        """Copy one step's state into the block (maps and positions straight into arrays, the
        small per-agent values as Python lists); returns its row. Kept lean: it runs every step."""
        blk = ep.block
        if blk.count == blk.cap:
            self._flush_rows()
        i = blk.count
        agents, nn = ep.agents, ep.n * ep.n
        env_step = int(env.step_count)
        t = ep.offset + env_step
        # stored already flipped (row 0 = top = largest y), the way the images are logged
        n = ep.n
        maps = blk.maps[:, i].reshape(len(agents), 3, n, n)  # a view into the block
        if observations is not None:
            for k, a in enumerate(agents):
                maps[k] = observations[a]["observation"][:, ::-1]
        else:
            for k, a in enumerate(agents):
                maps[k, 0] = env.agent_specific_map(a)[::-1]
                maps[k, 1] = env.collaborative_map(a)[::-1]
                maps[k, 2] = env.transmission_map(a)[::-1]
        if ep.has_poses:
            poses = env.robot_poses
            where = [tuple(poses[a][:3]) for a in agents]
        else:
            p = env.positions
            where = [(*p[a], 0.0) for a in agents]
        if ep.has_scans:
            scans = env.scans
            for k, a in enumerate(agents):
                blk.scans[i, k] = scans[a]
        blk.links[i] = env.links
        pairs: list[tuple[int, int]] = []
        if infos is not None:
            idx = ep.index
            cov, net, gain, col, act = [], [], [], [], []
            for k, a in enumerate(agents):
                inf = infos[a]
                cov.append(inf["coverage"])
                net.append(inf["network"])
                gain.append(inf.get("comm_gain", 0))
                col.append(inf.get("collided", False))
                x = inf.get("action")
                act.append(-1 if x is None else x)
                mw = inf.get("merged_with")
                if mw:
                    pairs += [(k, idx[b]) for b in mw]
        else:
            cov = _coverages(env, agents)
            net = network_ids(np.asarray(env.links, bool)).tolist()
            gain, col = [0] * len(agents), [False] * len(agents)
            act = [int(actions[a]) for a in agents] if actions is not None else [-1] * len(agents)
        rew = None if rewards is None else [rewards[a] for a in agents]
        sim = float(env.sim_time) if ep.has_sim_time else 0.0
        blk.small.append((t, env_step, sim, cov, net, gain, col, act, rew, env.team_coverage, env.d_shared, pairs,
                          where))
        blk.end[i] = None
        robot = getattr(env, "collided_robot", None)
        blk.notes[i] = [] if robot is None else [(f"step {env_step}: {robot} in contact (robot collision)", "WARN")]
        blk.count = i + 1
        self._next_step = t + 1
        return i

    def _end_of_step(self) -> None:
        ep = self._ep
        if (ep is not None and ep.block.count >= ep.block.cap) or time.monotonic() - self._last_flush >= self.flush_seconds:
            self._flush_rows()

    # ------------------------------------------------------------------------------ per-episode constants

    def _log_constants(self, env: Any, ep: _Episode, t0: int) -> None:
        """Per-episode constants, logged once at the episode's first step (not static, so a
        recording of several episodes keeps each one's arena and agent set)."""
        rec = self._rec
        rec.reset_time()
        rec.set_time("step", sequence=t0)
        if ep.has_sim_time:
            rec.set_time("sim_time", duration=float(env.sim_time))
        arena = np.asarray(env.arena, np.uint8)
        rec.log("/arena/ground_truth", rr.SegmentationImage(np.ascontiguousarray(arena[::-1]),
                                                            draw_order=style.DRAW_GROUND_TRUTH))
        cfg = env.config
        key = (tuple(ep.agents), ep.n, int(cfg.detection_pad), int(cfg.comm_pad), ep.has_scans, ep.has_poses)
        if key != self._constants_key:  # unchanged since the last episode: still in effect (latest-at)
            for path, arch in _episode_constants(*key):
                rec.log(path, arch)
            self._constants_key = key
        if self._episodes == 1:
            tctx = _transmission_context()
            for a in ep.agents:
                rec.log(f"/agents/{a}/transmission", tctx, static=True)
        rec.reset_time()

    # ------------------------------------------------------------------------------ flush

    def _send(self, path: str, steps: np.ndarray, sims: np.ndarray | None, comps: dict[str, pa.Array]) -> None:
        timelines: dict[str, pa.Array] = {"step": pa.array(steps, pa.int64())}
        if sims is not None:
            timelines["sim_time"] = pa.array(np.round(sims * 1e9).astype(np.int64), pa.int64()).cast(pa.duration("ns"))
        rerun_bindings.send_arrow_chunk(path, timelines=timelines,
                                        components={_spec(c)[0]: arr for c, arr in comps.items()},
                                        recording=self._native)

    def _flush_rows(self) -> None:
        ep = self._ep
        self._last_flush = time.monotonic()
        if ep is None or ep.block.count == 0:
            return
        blk = ep.block
        c = blk.count
        blk.materialize(ep)
        steps = blk.step[:c]
        sims = blk.sim[:c] if ep.has_sim_time else None
        force = blk.force[:c]
        agents, n, nn, n_agents = ep.agents, ep.n, ep.n * ep.n, len(ep.agents)

        def send(path: str, rows: np.ndarray, comps: dict[str, pa.Array]) -> None:
            self._send(path, steps[rows], None if sims is None else sims[rows], comps)

        # --- maps: a row where a map changed (compared as whole words)
        words = blk.maps[:, :c].view(blk.word)  # [E, c, W]
        changed = np.empty((n_agents * 3, c), bool)
        changed[:, 0] = True if ep.maps is None else (words[:, 0] != ep.maps).any(axis=1)
        np.not_equal(words[:, 1:], words[:, :-1]).any(axis=2, out=changed[:, 1:])
        changed[:, force] = True
        ep.maps = words[:, c - 1].copy()
        for e in np.flatnonzero(changed.any(axis=1)):
            rows = np.flatnonzero(changed[e])
            k, ch = divmod(int(e), 3)
            # [R, nn], flipped at capture; a copy (see _fsl2), not a view into the block
            img = blk.maps[e, :c].copy() if len(rows) == c else blk.maps[e].take(rows, axis=0)
            buf = pa.ListArray.from_arrays(pa.array(np.arange(0, len(rows) * nn + 1, nn, dtype=np.int32)),
                                           pa.array(img.reshape(-1), pa.uint8()),
                                           type=_spec("SegmentationImage:buffer")[1])
            send(f"/agents/{agents[k]}/{style.MAP_KINDS[ch]}", rows, {"SegmentationImage:buffer": _rows(buf, None, len(rows))})

        # --- J: recomputed where a specific map changed, carried forward elsewhere
        spec_rows = np.flatnonzero(changed[0::3].any(axis=0))
        jac = np.full(c, np.nan)
        if len(spec_rows):
            specific = blk.maps[0::3].take(spec_rows, axis=1)  # [N, R, nn]
            jac[spec_rows] = batched_mean_jaccard(specific.transpose(1, 0, 2))
        last = np.where(np.isnan(jac), -1, np.arange(c))
        np.maximum.accumulate(last, out=last)
        jac = np.where(last >= 0, jac[np.maximum(last, 0)], ep.jaccard)
        ep.jaccard = float(jac[-1])

        # --- positions, squares, trajectories
        pos = blk.pos[:c]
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
        if ep.has_scans:
            self._scan_rows(ep, blk, c, send)
        if ep.has_poses:
            yaw = blk.yaw[:c]
            vec = np.stack([np.cos(yaw), -np.sin(yaw)], axis=2) * 1.5  # scene v points down
            all_rows = np.arange(c)
            lengths = np.full(c, n_agents)
            send("/arena/robots", all_rows, {
                "Arrows2D:origins": _rows(_vec2("Arrows2D:origins", pos.reshape(-1, 2)), lengths, c),
                "Arrows2D:vectors": _rows(_vec2("Arrows2D:vectors", vec.reshape(-1, 2)), lengths, c)})

        # --- scalars
        all_rows = np.arange(c)
        def scalars(path: str, rows: np.ndarray, values: np.ndarray) -> None:
            values = np.array(values, np.float64, copy=True).reshape(len(rows), -1)  # copy: see _fsl2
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

        blk.count = 0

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
        # freezing is sequential (it resets the recent part), but cheap on plain ints
        frozen = ep.frozen.tolist()
        starts = np.empty((c, n_agents), np.int64)
        fro_rows: list[int] = []
        for i, li in enumerate(lens.tolist()):
            if i >= first and max(a - 1 - f for a, f in zip(li, frozen)) >= TRAJECTORY_BLOCK:
                frozen = [a - 1 for a in li]
                fro_rows.append(i)
            starts[i] = frozen
        ep.trail_len, ep.frozen = lens[-1].copy(), np.array(frozen, np.int64)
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

    def _scan_rows(self, ep: _Episode, blk: _Block, c: int, send: Any) -> None:
        beams = blk.scans.shape[2]
        ang0 = np.deg2rad(np.arange(beams, dtype=np.float32) * (360.0 / beams))
        xy_scene_rows = np.arange(c)
        for k, a in enumerate(ep.agents):
            r = blk.scans[:c, k]
            hit = np.isfinite(r) & (r > 0) & (r < SCAN_RANGE_MAX)
            # robot position back in metres from its scene coords
            px = blk.pos[:c, k, 0] * ep.cell_size
            py = (ep.n - blk.pos[:c, k, 1]) * ep.cell_size
            ang = blk.yaw[:c, k, None] + ang0[None, :]
            rr_ = np.where(hit, r, 0.0)
            x = px[:, None] + rr_ * np.cos(ang)
            y = py[:, None] + rr_ * np.sin(ang)
            pts = style.metres_to_scene(np.stack([x[hit], y[hit]], axis=1), ep.n, ep.cell_size)
            send(f"/arena/scans/{a}", xy_scene_rows, {
                "Points2D:positions": _rows(_vec2("Points2D:positions", pts), hit.sum(axis=1), c)})

    def _event_rows(self, ep: _Episode, blk: _Block, c: int, jac: np.ndarray, send: Any) -> None:
        agents = ep.agents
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
        if float(env.team_coverage) >= float(cfg.coverage_target) - 1e-12:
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
