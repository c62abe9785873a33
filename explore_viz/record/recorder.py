"""`Recorder`: stream exploration runs (grid world and TurtleBot3 world) to rerun `.rrd` files.

See the package docstring (explore_viz/record/__init__.py) for entity paths and timelines.

Why it is built this way (profiled at paper defaults, where an env step costs ~50-60 µs):
- ``rr.log`` costs 25-150 µs per entity and call, mostly in the SDK's Python conversion layer;
  ~25 entities per step that way cost ~10x the env step.
- So ``log_step`` only keeps the step's state (``_capture``): the maps and positions copied
  into a preallocated block (~5 µs; links too when they can fail), the env's info arrays and
  rewards by reference (fresh objects every step), written into the block all at once at the
  hand-off. At a hand-off (every ``flush_steps`` steps or ``flush_seconds`` s, early for a slow
  run -- EAGER_ROWS --, and at ``flush``/``close``/``drain_bytes``/the next ``log_reset``) the
  block goes to the writer (``_writer``), which turns the buffered steps into rows,
  vectorized, one ``rr.send_columns`` call per entity.
- For file recordings the writer runs in a process of its own (``explore_viz.record.worker``),
  kept to one CPU, reading the blocks from shared memory (``_block``, ``_transport``: three
  blocks, one filling while the others are written or wait; a flag in each says when the writer
  is done, since every socket call costs ~50-100 µs between steps on a 2-core VM).
- Only what changed becomes a row: a map when one of its cells changed (whole-word compare),
  positions / squares / trajectories when an agent moved, network lines when a link or a
  position changed, merge lines when merges start or stop; per-episode constants (colours,
  sizes, image formats, series names) only when they differ from the previous episode's.
"""

from __future__ import annotations

import os
import threading
import time
import uuid
import weakref
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from explore_viz.record import _exit, style
from explore_viz.record._block import SHM_ROOM_NEEDED, Block, release_blocks, shared_memory_room
from explore_viz.record._capture import (agent_names, dedupe, episode_over, fast_reset_row, fast_row, generic_row,
                                         settle, step_info)
from explore_viz.record._episode import EpisodeMeta
from explore_viz.env.interface import ExplorationWorld
from explore_viz.errors import UserError
from explore_viz.record._files import check_writable, unfinished_message
from explore_viz.record._transport import InlineSink, ProcessSink
from explore_viz.record._writer import Writer

APP_ID = "explore-viz"

# With the writer in its own process, a block also goes to it early -- once it holds EAGER_ROWS
# steps taken over EAGER_SECONDS or more, and only if the next block is free (no waiting) -- so
# the writer works while a slow run goes on rather than all at once when it ends. An env step
# of ~60 µs (masked-random) fills a 256-step block before that; under the frontier baseline
# (~270 µs a step) the write-out left at the end of a run was ~6 % of a 1,000-step run.
EAGER_ROWS = 64
EAGER_SECONDS = 0.02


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
    writer in a process of its own (``background=False`` keeps it in this one; so does a lack
    of free shared memory), so recording costs the stepping process little more than the copy.
    A crash loses at most the steps since the last hand-off; ``close`` (also run at interpreter
    exit and on SIGTERM/SIGHUP) writes the footer. ``entity_prefix`` (e.g. ``"/runs/a"``) puts
    every entity path (and the blueprint's views) under it; Recorders of one ``recording_id``
    with a prefix each can be merged (``merge_rrd``) into one recording of several runs. Thread-safe (one lock); every row carries
    explicit times, so any thread may call it. The env is an ``explore_viz.env.ExplorationWorld``;
    the grid world's batched core is read directly (``fast_capture=False``: through its views only).
    """

    def __init__(self, path: str | os.PathLike[str] | None, app_id: str = APP_ID, *,
                 name: str | None = None, flush_steps: int = 256, flush_seconds: float = 1.0,
                 background: bool | None = None, entity_prefix: str = "",
                 recording_id: str | None = None, fast_capture: bool = True) -> None:
        if entity_prefix and (not entity_prefix.startswith("/") or entity_prefix.endswith("/")):
            raise ValueError(f"entity_prefix must start with '/' and not end with one, got {entity_prefix!r}")
        self.path: Path | None = None if path is None else check_writable(path)
        if flush_steps < 1:
            raise ValueError(f"flush_steps must be >= 1, got {flush_steps}")
        self.app_id = app_id
        self.fast_capture = bool(fast_capture)  # False: always the capture through the world's views
        self.name = name
        self.flush_steps = int(flush_steps)
        self.flush_seconds = float(flush_seconds)
        if background and self.path is None:
            raise ValueError("background=True needs a file path (memory recordings stay in this process)")
        if background is None:  # files: a writer process, when shared memory has room for its blocks
            background = self.path is not None and shared_memory_room() >= SHM_ROOM_NEEDED
        self.background = bool(background)
        # several Recorders given one recording_id (one entity_prefix each) merge into one recording
        recording_id = recording_id or str(uuid.uuid4())
        self.entity_prefix = entity_prefix
        self._writer: Writer | None = None
        if self.background:
            self._sink: Any = ProcessSink(str(self.path), app_id, name, recording_id, entity_prefix)
        else:
            self._writer = Writer(None if self.path is None else str(self.path), app_id, name, recording_id,
                                  entity_prefix)
            self._sink = InlineSink(self._writer)
        self._lock = threading.RLock()
        self._last_flush = time.monotonic()
        self._blocks: dict[tuple[int, int, int, int], list[Block]] = {}
        self._block: Block | None = None
        self._agents: list[str] = []
        self._fast = False  # the env has a batched core with B = 1: capture straight from its arrays
        self._fast_core: Any = None
        self._fast_views: tuple[np.ndarray, ...] | None = None
        self._fast_in_flight: np.ndarray | None = None  # the core's inflight_valid[0] (latency on)
        self._settle_comm_pad: int | None = None  # links follow from the positions (no comm_loss)
        self._done = False
        self._has_poses = self._has_scans = self._has_sim_time = False
        self._offset = 0
        self._next_step = 0
        self._episodes = 0
        self._closed = False
        self.steps_logged = 0
        _exit.add(self)
        weakref.finalize(self, release_blocks, self._blocks)  # shared memory never outlives it

    # ------------------------------------------------------------------------------ public API

    def log_reset(self, env: ExplorationWorld, infos: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        """Start an episode: per-episode constants, the ground-truth arena and the first maps."""
        with self._lock:
            self._check_open()
            self._hand_off()
            agents = agent_names(env)
            cfg = env.config
            n = int(cfg.grid_size)
            scans = env.scans
            beams = len(next(iter(scans.values()))) if scans else 0
            self._agents = agents
            self._has_poses = env.robot_poses is not None
            has_estimate = self._has_poses and env.estimated_poses is not None
            self._has_scans = scans is not None
            self._has_sim_time = env.sim_time is not None
            core = env.core
            self._fast = (self.fast_capture and not self._has_poses and not self._has_scans and core.num_envs == 1
                          and core.maps.shape[1:] == (len(agents), 3, n, n))
            # the core updates these arrays in place (never rebinds them): views made once per episode;
            # without link failures the links follow from the positions (settle), so only maps and
            # positions are copied per step
            self._fast_core = core if self._fast else None
            lossy = float(cfg.comm_loss) > 0
            self._fast_views = None
            if self._fast:
                self._fast_views = (core.maps[0].reshape(len(agents) * 3, n * n), core.positions[0])
                if lossy:
                    self._fast_views += (core.links[0], core.failed_links[0])
            self._settle_comm_pad = None if lossy else int(cfg.comm_pad)
            slots = core.inflight_valid if self._fast else None
            self._fast_in_flight = slots[0] if slots is not None and slots.shape[1] > 0 else None
            self._use_block((self.flush_steps, len(agents), n, beams))
            # step == env.step_count where the timeline allows it (a recording started mid-episode
            # begins at that step); a later episode continues after the last logged step
            t_start = max(self._next_step, int(env.step_count))
            self._offset = t_start - int(env.step_count)
            seed_trail = None
            if not self._has_poses and int(env.step_count) > 0 and env.trajectories:
                seed_trail = [dedupe(style.cell_to_scene(np.asarray(env.trajectories[a], np.float32).reshape(-1, 2), n))
                              for a in agents]  # a recording started mid-episode keeps the path so far
            self._episodes += 1
            self._done = False
            self._sink.reset(EpisodeMeta(
                agents=agents, n=n, cell_size=float(cfg.cell_size), t0=t_start, has_sim_time=self._has_sim_time,
                has_scans=self._has_scans, has_poses=self._has_poses, arena=np.array(env.arena, np.uint8),
                sim_time=float(env.sim_time) if self._has_sim_time else 0.0,
                detection_pad=int(cfg.detection_pad), comm_pad=int(cfg.comm_pad), seed_trail=seed_trail,
                lossy=float(cfg.comm_loss) > 0, latency=int(cfg.comm_latency), has_estimate=has_estimate))
            blk, i, env_step, t = self._next_row(int(env.step_count))
            if self._fast:
                fast_reset_row(blk, i, t, env_step, core, self._fast_in_flight)
            else:
                self._generic_row(blk, i, t, env_step, env, None, None, infos, None)
            blk.force[i] = True
            what = (f"episode {self._episodes} start" if env_step == 0 else
                    f"episode {self._episodes}: recording starts at step {env_step}")
            blk.notes[i].append((f"{what}: {len(agents)} agents, {n}x{n} arena, "
                                 f"study case {cfg.study_case}", "INFO"))
            self._end_of_step()
        if _exit.pending is not None:
            _exit.deliver()

    def log_step(self, env: ExplorationWorld, actions: Mapping[str, int] | None, rewards: Mapping[str, float] | None,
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
                info = self._fast_core.last_info
                blk, i, env_step, t = self._next_row(int(info["step"][0]))
                # the rewards dict is the caller's: its values now, in agent order
                fast_row(blk, i, t, env_step, step_info(info),
                         None if rewards is None else tuple(map(rewards.__getitem__, self._agents)),
                         self._fast_views, self._fast_in_flight)
                over = not self._done and "final_steps" in info  # the core ended the episode
            else:
                blk, i, env_step, t = self._next_row(int(env.step_count))
                self._generic_row(blk, i, t, env_step, env, actions, rewards, infos, observations)
                blk.force[i] = False
                over = not self._done
            if over:
                how = episode_over(env, terminations, truncations)
                if how is not None:
                    self._done = True
                    blk.end[i] = how
            self.steps_logged += 1
            self._end_of_step()
        if _exit.pending is not None:
            _exit.deliver()

    def flush(self) -> None:
        """Send every buffered step and wait until it is written to the file / memory sink."""
        with self._lock:
            if not self._closed:
                self._hand_off()
                self._sink.sync()
        if _exit.pending is not None:
            _exit.deliver()

    def close(self) -> None:
        """Flush, finalize the file (footer) and release the stream. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            _exit.discard(self)
            try:
                try:
                    self._hand_off()
                finally:
                    try:
                        self._sink.close()
                    finally:
                        release_blocks(self._blocks)
                        self._block = None
            except RuntimeError as e:  # the writer failed (a full disk): no file may pass for finished
                if self.path is None:
                    raise
                raise UserError(unfinished_message(self.path, str(e))) from None
        if _exit.pending is not None:
            _exit.deliver()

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

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id (None: the writer runs in this process)."""
        return self._sink.pid

    # ------------------------------------------------------------------------------ blocks

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("Recorder is closed")

    def _use_block(self, key: tuple[int, int, int, int]) -> None:
        if self._block is not None and self._block.key == key:
            return
        blocks = self._blocks.get(key)
        if blocks is None:
            blocks = [Block(*key, shared=self._sink.shared) for _ in range(self._sink.blocks_per_shape)]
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
        settle(blk, self._settle_comm_pad, self._fast_in_flight is not None)
        self._sink.rows(blk)
        blk.clear_events(blk.count)
        blk.count = 0
        nxt = self._next_block(blk)
        self._sink.wait_free(nxt)
        self._block = nxt

    def _end_of_step(self) -> None:
        blk = self._block
        rows = blk.count
        if rows >= blk.cap:
            self._hand_off()  # waits for the next block if the writer is behind
            return
        age = time.monotonic() - self._last_flush
        if age >= self.flush_seconds or (rows >= EAGER_ROWS and age >= EAGER_SECONDS and self._sink.shared):
            # a hand-off for freshness never waits: not while the writer process is still
            # starting (it has not mapped this block) nor while the next block is being written
            if self._sink.attached(blk) and not self._next_block(blk).busy[0]:
                self._hand_off()

    def _next_block(self, blk: Block) -> Block:
        """The block filled after ``blk`` (they take turns)."""
        blocks = self._blocks[blk.key]
        return blocks[(blocks.index(blk) + 1) % len(blocks)]

    def _next_row(self, env_step: int) -> tuple[Block, int, int, int]:
        """The next free row: (block, row, env step, step on the recording's timeline)."""
        blk = self._block
        if blk.count == blk.cap:
            self._hand_off()
            blk = self._block
        i = blk.count
        blk.count = i + 1
        t = self._offset + env_step
        self._next_step = t + 1
        return blk, i, env_step, t

    def _generic_row(self, blk: Block, i: int, t: int, env_step: int, env: ExplorationWorld, actions: Any, rewards: Any,
                     infos: Any, observations: Any) -> None:
        generic_row(blk, i, t, env_step, env, self._agents, actions, rewards, infos, observations,
                    poses=self._has_poses, scans=self._has_scans, sim_time=self._has_sim_time)


__all__ = ["APP_ID", "Recorder", "check_writable"]
