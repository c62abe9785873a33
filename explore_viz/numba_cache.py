"""Where numba keeps the compiled kernels (every @njit here is cache=True): next to the sources
when they are writable, else numba's per-user cache; when neither is writable (a read-only
install under a read-only home) numba would refuse to import the kernels, so NUMBA_CACHE_DIR is
pointed at a writable folder first. Runs from explore_viz/__init__.py, before numba is imported.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent


def writable(folder: Path) -> bool:
    """`folder` exists or can be made, and a file can be created in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def user_cache_dir(environ: Mapping[str, str]) -> Path:
    """numba's per-user cache folder ($XDG_CACHE_HOME/numba, else ~/.cache/numba)."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(environ.get("HOME") or os.path.expanduser("~"), ".cache")
    return Path(base) / "numba"


def numba_cache_dir(environ: Mapping[str, str], package_dir: Path = PACKAGE_DIR,
                    can_write: Callable[[Path], bool] = writable) -> str | None:
    """The NUMBA_CACHE_DIR to set, or None when numba finds a writable place on its own (or the
    user chose one)."""
    if environ.get("NUMBA_CACHE_DIR"):
        return None
    if can_write(package_dir / "env" / "__pycache__") or can_write(user_cache_dir(environ)):
        return None
    return str(Path(tempfile.gettempdir()) / f"explore-viz-numba-{os.getuid() if hasattr(os, 'getuid') else 0}")


def ensure_numba_cache_dir() -> None:
    """Set NUMBA_CACHE_DIR where numba would otherwise have nowhere to cache."""
    chosen = numba_cache_dir(os.environ)
    if chosen is not None:
        os.environ["NUMBA_CACHE_DIR"] = chosen
