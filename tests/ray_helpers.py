"""A Ray temp folder of a test's own, and the stale cluster file an earlier `ray start` leaves."""

from __future__ import annotations

import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture
def ray_temp_dir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A Ray temp folder of the test's own (RAY_TMPDIR; a short path: Ray puts sockets there),
    so that no Ray of another process on the machine is seen and none is disturbed."""
    folder = Path(tempfile.mkdtemp(prefix="rt", dir="/tmp"))
    monkeypatch.setenv("RAY_TMPDIR", str(folder))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def dead_address() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"  # nothing listens once the socket is closed


def stale_cluster_file(temp_dir: Path) -> Path:
    """What `ray start` leaves: the file a bare ray.init() reads to join "the" cluster (Ray 2.x
    reads it at $RAY_TMPDIR/ray/ray_current_cluster)."""
    path = temp_dir / "ray" / "ray_current_cluster"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dead_address())
    return path
