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
