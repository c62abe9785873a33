"""Files, safely: atomic writes (write a temp file in the same folder, then rename) and JSON
reads that fail with one line naming the file. The lowest layer: imports nothing of ours."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Any, Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """A crash leaves either the old file or the new one, never half of it."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent if str(p.parent) else ".")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a saved file reads like any other
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


@contextlib.contextmanager
def staged_folder(out: str | os.PathLike) -> Iterator[Path]:
    """Write a set of files all or none: the caller writes into the yielded hidden folder
    (inside ``out``, so on its file system); when the block ends they move into ``out`` (renames,
    no space needed). If the block fails (a full disk) the staging folder goes, and so do the
    folders created for ``out``: nothing half-written is left, earlier files in ``out`` stay."""
    target = Path(out)
    created = [p for p in (target, *target.parents) if not p.exists()]
    try:
        target.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".staging-", dir=target))
    except BaseException:
        _remove_empty(created)
        raise
    try:
        yield stage
        for f in sorted(stage.iterdir()):
            os.replace(f, target / f.name)
        stage.rmdir()
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        _remove_empty(created)
        raise


def _remove_empty(folders: list[Path]) -> None:
    for p in folders:  # deepest first
        try:
            p.rmdir()
        except OSError:
            break


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


# The largest file any loader reads (arena, world, policy.json): a 1024 x 1024 arena (the grid
# bound, env.config.MAX_GRID_SIZE) is ~1.1 MB of JSON; 16 MiB leaves room and bounds the memory.
MAX_READ_BYTES = 16 * 1024 * 1024


def _file_type(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a plain file"


def read_bounded(path: str | os.PathLike, kind: str = "file", limit: int = MAX_READ_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; ``ValueError`` in one line naming
    the file otherwise. A FIFO, a device (``/dev/zero``) or a socket is refused without reading
    (opened non-blocking, so a FIFO nobody writes to cannot hang the caller)."""
    p = Path(path)
    what = "file" if kind == "file" else f"{kind} file"  # "arena file", not "file file"
    a_what = ("an " if what[0] in "aeiou" else "a ") + what  # "an arena file"
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise ValueError(f"{p}: no such {what}") from None
    except IsADirectoryError:
        raise ValueError(f"{p}: is a folder, expected {a_what}") from None
    except OSError as e:
        if e.errno == errno.ENXIO:  # a FIFO (or socket) nobody holds open for writing
            raise ValueError(f"{p}: not a regular file (a FIFO or socket)") from None
        raise ValueError(f"{p}: cannot read ({e.strerror})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ValueError(f"{p}: is a folder, expected {a_what}")
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{p}: not a regular file ({_file_type(st.st_mode)})")
        if st.st_size > limit:
            raise ValueError(f"{p}: {st.st_size} bytes, more than the {limit} {a_what} may have")
        chunks: list[bytes] = []
        size = 0
        while size <= limit:  # a file that grows while read is still cut at the limit
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise ValueError(f"{p}: more than the {limit} bytes {a_what} may have")
        return b"".join(chunks)
    except OSError as e:
        raise ValueError(f"{p}: cannot read ({e.strerror})") from None
    finally:
        os.close(fd)


def read_json(path: str | os.PathLike, kind: str = "file", limit: int = MAX_READ_BYTES) -> Any:
    """Parse a JSON file (a regular file of at most ``limit`` bytes, see `read_bounded`);
    ``ValueError`` in one line naming the file on any problem."""
    p = Path(path)
    return parse_json(read_bounded(p, kind, limit), str(p))


def parse_json(data: str | bytes, source: str) -> Any:
    """Parse JSON text or UTF-8 bytes (an upload); ``ValueError`` in one line naming ``source``."""
    try:
        text = data.decode("utf-8") if isinstance(data, (bytes, bytearray)) else data
    except UnicodeDecodeError:
        raise ValueError(f"{source}: not a text file") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{source}: not valid JSON (line {e.lineno}: {e.msg})") from None
    except RecursionError:
        raise ValueError(f"{source}: JSON nested too deeply") from None


def check_writable_output(path: str | os.PathLike, flag: str, kind: str = "folder") -> Path:
    """Raise ``ValueError`` (one line naming ``flag``) unless ``path`` can be written: call it
    before the work whose results go there, so bad output paths lose nothing.

    ``kind="folder"``: ``path`` is an existing folder or can be created (its nearest existing
    ancestor is a writable folder). ``kind="file"``: ``path`` is not a folder and its folder is
    (or can be created) writable. Writability is tried by creating and removing a temp file:
    permission bits alone lie for root and on some mounts.
    """
    if kind not in ("folder", "file"):
        raise ValueError(f"kind must be 'folder' or 'file', got {kind!r}")
    p = Path(path).expanduser()
    if kind == "folder":
        if p.exists() and not p.is_dir():
            raise ValueError(f"{flag} {p}: is a file, expected a folder")
        folder = p
    else:
        if p.is_dir():
            raise ValueError(f"{flag} {p}: is a folder, expected a file path")
        folder = p.parent
    existing = folder
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"{flag} {p}: {existing} is a file, not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".explore-viz-", suffix=".tmp", dir=existing)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise ValueError(f"{flag} {p}: cannot write in {existing} ({e.strerror or e})") from None
    return p  # an existing read-only file is fine: atomic writes replace it
