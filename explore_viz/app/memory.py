"""Free what the tabs that went left behind, and give the pages back to the system.

Each tab that connects makes viser build per-tab objects (its client handle, GUI and scene
APIs, message buffers, the encoded backlog) that refer to each other: when the tab goes, nothing
refers to them any more (the app keeps no per-tab state), but as reference cycles they wait for
Python's cyclic collector, and glibc then keeps the freed pages mapped. So the server's RSS stays
at the high-water mark of the most tabs it ever served (+50 MB after 200 at once here, back to
+11 MB with this). `release_freed_memory` collects the cycles and trims the C heap (glibc's
malloc_trim; elsewhere only the collection).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
from typing import Any


@functools.lru_cache(maxsize=1)
def _libc() -> Any:
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return lib if lib is not None and hasattr(lib, "malloc_trim") else None


def release_freed_memory() -> bool:
    """Collect unreachable cycles and return freed heap pages to the system; False where the C
    library has no malloc_trim (the collection still ran)."""
    gc.collect()
    lib = _libc()
    if lib is None:
        return False
    lib.malloc_trim(ctypes.c_size_t(0))
    return True
