"""The writer process of a file recording: ``python -m explore_viz.record.worker FD``.

Started by ``Recorder`` (``_transport.ProcessSink``) with one end of a socket pair as FD. It receives
plain-data messages (``multiprocessing.connection`` framing, pickles built by the recorder
only) and reads the captured steps from the recorder's shared-memory blocks:

- ``("open", path, app_id, name, recording_id, entity_prefix)``: the rerun stream (file sink at the
  first reset; every entity path under ``entity_prefix``);
- ``("block", shm_name, key)``: attach a block; answers ``("attached", shm_name)``;
- ``("reset", meta)``: start an episode;
- ``("rows", shm_name, count, end, notes)``: turn the block's steps into rows (``end``, ``notes``:
  {row: value} for the rows that have one); clears the block's busy flag (shared memory) and
  answers ``("free", shm_name)`` only when the recording process waits for it;
- ``("sync",)``: wait until written; answers ``("synced",)``;
- ``("close",)``: footer, answers ``("closed",)``, exits.

End of input (the recording process exited, crashed or was killed) closes the file the same
way. Any error is answered as ``("error", one line)`` and ends the process. It runs in a
session of its own, so Ctrl-C, a closed terminal's SIGHUP or a SIGTERM to the recording's
process group do not reach it, and it ignores SIGINT, SIGTERM and SIGHUP sent to it directly:
those are the recording process's to handle (it closes the recording, or dies), and this
process then writes what it was handed and the footer; only SIGKILL cuts a file short here.
"""

from __future__ import annotations

import os
import signal
import sys
from multiprocessing.connection import Connection
from typing import Any

from explore_viz.record._block import Block
from explore_viz.record._writer import Writer


def serve(conn: Connection) -> int:
    writer: Writer | None = None
    blocks: dict[str, Block] = {}
    code = 0
    try:
        while True:
            try:
                msg: tuple[Any, ...] = conn.recv()
            except (EOFError, OSError):
                break  # the recording process is gone: finish the file
            kind = msg[0]
            if kind == "rows":
                _, name, count, end, notes = msg
                blk = blocks[name]
                blk.count = count
                blk.end[:count] = [end.get(i) for i in range(count)]
                blk.notes[:count] = [notes.get(i, []) for i in range(count)]
                assert writer is not None
                writer.rows(blk)
                blk.busy[0] = 0  # the recording process may fill it again
                if blk.waiting[0]:  # and it is waiting for that
                    conn.send(("free", name))
            elif kind == "reset":
                assert writer is not None
                writer.reset(msg[1])
            elif kind == "block":
                _, name, key = msg
                blocks[name] = Block(*key, shm_name=name)
                conn.send(("attached", name))
            elif kind == "open":
                _, path, app_id, name, recording_id, entity_prefix = msg
                writer = Writer(path, app_id, name, recording_id, entity_prefix)
            elif kind == "sync":
                if writer is not None:
                    writer.sync()
                conn.send(("synced",))
            elif kind == "close":
                break
            else:
                raise ValueError(f"unknown message {kind!r}")
    except Exception as e:  # one line back to the recording process
        code = 1
        try:
            conn.send(("error", f"{type(e).__name__}: {e}".splitlines()[0]))
        except OSError:
            pass
    finally:
        try:
            if writer is not None:
                writer.close()
        except Exception as e:  # the footer could not be written (a full disk): say so, one line
            if code == 0:
                code = 1
                try:
                    conn.send(("error", f"{type(e).__name__}: {e}".splitlines()[0]))
                except OSError:
                    pass
        finally:
            for blk in blocks.values():
                blk.release(unlink=False)
            try:
                conn.send(("closed",))
            except OSError:
                pass
            conn.close()
    return code


def _keep_to_one_cpu() -> None:
    """Run the writer and every thread it has (rerun's, the allocator's, numpy's) on one CPU, the
    last one allowed, when there are several: left free to roam, its threads wake on the
    recording process's CPU and preempt the run being recorded (measured on 2 cores: 36-46 %
    overhead instead of 23-30 %). Set thread by thread: a process's affinity call covers the
    calling thread only, and the threads that importing rerun and numpy started (before this
    runs) would keep every CPU; threads started later inherit it from their pinned creators."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            return
        for tid in os.listdir("/proc/self/task"):
            try:
                os.sched_setaffinity(int(tid), {cpus[-1]})
            except OSError:  # the thread ended meanwhile
                pass
    except (AttributeError, OSError):  # not Linux, or not allowed: leave it to the scheduler
        pass


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not args[0].isdigit():
        print("usage: python -m explore_viz.record.worker FD (started by explore_viz.record.Recorder)",
              file=sys.stderr)
        return 2
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):  # see the module docstring
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    _keep_to_one_cpu()
    return serve(Connection(int(args[0])))


if __name__ == "__main__":
    sys.exit(main())
