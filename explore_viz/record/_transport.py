"""Where the writer runs: in this process (``InlineSink``) or in a process of its own
(``ProcessSink``, fed through a socket pair; the steps travel in shared-memory blocks).

Both take the same calls from the recorder: ``new_block``, ``reset``, ``rows`` (hand a block
over), ``attached`` (whether the writer can take a block without waiting for it to start),
``wait_free`` (until a block may be filled again), ``sync`` and ``close``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from explore_viz.record._block import Block
from explore_viz.record._episode import EpisodeMeta
from explore_viz.record._writer import DISK_FULL_BYTES, Writer

POLL_S = 0.5  # a wait for the writer looks at its health this often
STUCK_S = 5.0  # silent this long with the output's disk full: the writer is stuck, not slow


class InlineSink:
    """The writer in this process: a block is free again as soon as ``rows`` returns."""

    blocks_per_shape = 1
    shared = False
    pid = None

    def __init__(self, writer: Writer) -> None:
        self.writer = writer

    def new_block(self, blk: Block) -> None:
        pass

    def reset(self, meta: EpisodeMeta) -> None:
        self.writer.reset(meta)

    def rows(self, blk: Block) -> None:
        self.writer.rows(blk)

    def wait_free(self, blk: Block) -> None:
        pass

    def attached(self, blk: Block) -> bool:
        return True

    def sync(self) -> None:
        self.writer.sync()

    def close(self) -> None:
        self.writer.close()


class ProcessSink:
    """The writer in a process of its own (``python -m explore_viz.record.worker``); the
    captured steps travel in shared-memory blocks, three of them: the recording process fills
    one while the writer turns the others into rows (with two, a block handed over early and an
    episode's end soon after made the run wait for the writer).

    The writer finishes the file (footer included) when told to close or when this process goes
    away (socket EOF: a crash, a kill, a signal to the process group, which the writer itself
    ignores), so an abrupt end here loses only the steps not yet handed over."""

    blocks_per_shape = 3
    shared = True

    def __init__(self, path: str, app_id: str, name: str | None, recording_id: str,
                 entity_prefix: str = "") -> None:
        import socket
        from multiprocessing.connection import Connection

        ours, theirs = socket.socketpair()
        # a session of its own: a signal to this process group (Ctrl-C, kill -TERM -PGID, a closed
        # terminal's SIGHUP) does not reach the writer, even while it starts; it ends at EOF
        env = dict(os.environ)  # the package as imported here, installed or not
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(Path(__file__).resolve().parents[2]),
                                                        env.get("PYTHONPATH")) if p)
        # rerun's own log lines (a full disk: three of them) would repeat what the one-line error
        # of Recorder.close says; RUST_LOG set by the user still wins
        env.setdefault("RUST_LOG", "off")
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "explore_viz.record.worker", str(theirs.fileno())],
                                         pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, close_fds=True,
                                         env=env, start_new_session=True)
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self._synced = 0
        self._unattached: set[str] = set()  # blocks the writer has not mapped yet
        self._error: str | None = None
        self._closed = False
        self._path = path
        self._send(("open", path, app_id, name, recording_id, entity_prefix))

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _fail(self, what: str) -> RuntimeError:
        code = self.proc.poll()
        msg = self._error or f"the writer process {'exited with code ' + str(code) if code is not None else 'stopped answering'}"
        return RuntimeError(f"recording failed while {what}: {msg}")

    def _send(self, msg: tuple[Any, ...]) -> None:
        if self._error is not None:
            raise self._fail("sending")
        try:
            self._conn.send(msg)
        except OSError:
            raise self._fail("sending") from None

    def _stuck_on_full_disk(self, since: float) -> bool:
        """Whether the writer has been silent for STUCK_S with the output's disk full: rerun's file
        sink can then wait for room that never comes (seen in its save() and flush). The writer is
        stopped; what it wrote stays, unfinished (Recorder.close says so)."""
        if time.monotonic() - since < STUCK_S:
            return False
        try:
            st = os.statvfs(os.path.dirname(os.path.abspath(self._path)) or ".")
        except OSError:
            return False
        if st.f_bavail * st.f_frsize >= DISK_FULL_BYTES:
            return False
        self._error = self._error or "the disk is full"
        self.proc.kill()
        return True

    def _wait_reply(self, what: str) -> None:
        """Until a reply is there; a writer that exited or is stuck on a full disk is an error."""
        since = time.monotonic()
        while not self._conn.poll(POLL_S):
            if self.proc.poll() is not None or self._stuck_on_full_disk(since):
                raise self._fail(what)

    def _receive(self) -> None:
        """Handle one reply (blocks until there is one)."""
        self._wait_reply("waiting for the writer")
        try:
            reply = self._conn.recv()
        except (EOFError, OSError):
            raise self._fail("waiting for the writer") from None
        kind = reply[0]
        if kind == "free":
            pass  # the block's busy flag already says so (see wait_free)
        elif kind == "synced":
            self._synced += 1
        elif kind == "attached":
            self._unattached.discard(reply[1])
        elif kind == "error":
            self._error = reply[1]
            raise self._fail("writing")

    def new_block(self, blk: Block) -> None:
        self._send(("block", blk.name, blk.key))
        self._unattached.add(blk.name)

    def reset(self, meta: EpisodeMeta) -> None:
        self._send(("reset", meta))

    def rows(self, blk: Block) -> None:
        # Its steps are safe from a crash of this process only once the writer has mapped the
        # block: until then a kill here unlinks it (the resource tracker) and they are lost. The
        # first hand-off of each block waits for that (the writer process's start, once).
        while blk.name in self._unattached:
            self._receive()
        c = blk.count
        blk.busy[0] = 1
        # ends and notes are rare: only the rows that have one travel
        self._send(("rows", blk.name, c, {i: e for i, e in enumerate(blk.end[:c]) if e},
                    {i: x for i, x in enumerate(blk.notes[:c]) if x}))
        # an error is read when the block is needed again (wait_free): a poll here cost ~50 µs

    def attached(self, blk: Block) -> bool:
        """Whether the writer has mapped ``blk`` (reads the replies already there; never waits)."""
        while blk.name in self._unattached and self._conn.poll(0):
            self._receive()
        return blk.name not in self._unattached

    def wait_free(self, blk: Block) -> None:
        """A block is free again when the writer has cleared its busy flag (shared memory): no
        reply to read per block -- a system call costs ~50-100 µs between steps on a 2-core VM.
        Waiting, the writer is asked to say so as well; the flags carry no ordering, so the wait
        also looks again every millisecond."""
        since = time.monotonic()
        while blk.busy[0]:
            blk.waiting[0] = 1
            if not blk.busy[0]:
                break
            if self._conn.poll(0.001):
                self._receive()  # "free", or an error
            elif self.proc.poll() is not None or self._stuck_on_full_disk(since):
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
            since = time.monotonic()
            while True:
                if not self._conn.poll(POLL_S):
                    if self.proc.poll() is not None or self._stuck_on_full_disk(since):
                        break
                    if time.monotonic() - since > timeout:
                        self._error = self._error or f"the writer did not finish in {timeout:.0f} s"
                        self.proc.kill()
                        break
                    continue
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
                self.proc.wait(timeout=timeout)
            except Exception:
                self.proc.kill()
        if self._error is not None:
            raise self._fail("closing")
