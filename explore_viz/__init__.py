"""explore-viz: decentralized multi-agent exploration where communicating is an action."""

from explore_viz import moved
from explore_viz.numba_cache import ensure_numba_cache_dir

__version__ = "0.1.0"

ensure_numba_cache_dir()  # before any module imports numba: a read-only install still caches
moved.install()  # old import paths of modules that moved (explore_viz/moved.py)
