"""Files, safely: atomic writes (write a temp file in the same folder, then rename) and JSON
reads that fail with one line naming the file. The lowest layer: imports nothing of ours."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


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


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def read_json(path: str | os.PathLike, kind: str = "file") -> Any:
    """Parse a JSON file; ``ValueError`` in one line naming the file on any problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{p}: no such {kind} file") from None
    except IsADirectoryError:
        raise ValueError(f"{p}: is a folder, expected a {kind} file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a text file") from None
    except OSError as e:
        raise ValueError(f"{p}: cannot read ({e.strerror})") from None
    return parse_json(text, str(p))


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
