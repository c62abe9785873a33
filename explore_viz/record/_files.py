"""Recording files: checking a path before a run, merging in-memory pieces into one ``.rrd``."""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

from explore_viz.errors import UserError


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
        existing = parent
        while not existing.exists() and existing.parent != existing:
            existing = existing.parent
        if existing.exists() and not existing.is_dir():
            raise UserError(f"cannot write recording {str(p)!r}: {str(existing)!r} is a file, not a folder")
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


PARTIAL_SUFFIX = ".partial"  # what a recording that could not be finished is renamed to


def unfinished_message(path: Path, error: str) -> str:
    """Move the unfinished ``path`` aside (``x.rrd.partial``: no footer, so nothing may take it
    for a finished recording) and say so in one line, naming a full disk when it is one."""
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    try:
        os.replace(path, partial)
        where = f"what was written is in {partial}"
    except FileNotFoundError:
        where = "nothing was kept"
    except OSError:
        try:
            path.unlink()
            where = "the unfinished file was removed"
        except OSError:
            where = f"{path} is unfinished (no footer)"
    try:
        st = os.statvfs(path.parent)
        full = st.f_bavail * st.f_frsize < 1 << 20
    except OSError:
        full = False
    why = "the disk is full" if full else error.splitlines()[0] if error.strip() else "the writer failed"
    return f"recording {path} could not be finished ({why}); {where}"


def merge_rrd(pieces: list[bytes]) -> bytes:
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
