"""Joining Ray: embedded (a local instance inside the command) or an existing cluster.

``connect(None)`` starts a Ray of its own inside this process (``address="local"``: an
earlier ``ray start`` on the machine leaves a ``ray_current_cluster`` file that a bare
``ray.init()`` would try to join, dead or not), nothing to set up. On a cluster: ``ray start
--head --port 6379`` on one machine, ``ray start --address HEAD:6379`` on the others, then
``--address auto`` (or ``HOST:PORT``) from a driver on a cluster node; ``ray://HOST:PORT`` goes
through Ray Client (``pip install "ray[client]"``). An address that answers nothing is a
UserError before anything starts.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
from pathlib import Path
from typing import Iterator, TextIO

from explore_viz.errors import UserError

CONNECT_TIMEOUT_S = 5.0


def host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of ``HOST:PORT`` / ``ray://HOST:PORT``; None for ``auto``."""
    if address == "auto":
        return None
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    return host, int(port)


def check_address(address: str) -> None:
    """Fail with one line if nothing listens at the address (before Ray tries for a minute)."""
    hp = host_port(address)
    if hp is None:
        return
    try:
        with socket.create_connection(hp, timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as e:
        raise UserError(f"--address {address}: cannot reach a Ray head there ({e.strerror or e})") from None


def connect(address: str | None, num_cpus: int | None = None) -> None:
    """Start embedded Ray (address None) or join the cluster at ``address``; idempotent."""
    import ray

    if ray.is_initialized():
        return
    if address is not None:
        check_address(address)
    # Driver-side Ray warnings about the dashboard and metrics are noise for a CLI run.
    os.environ.setdefault("RAY_DEDUP_LOGS", "1")
    try:
        if address is None:  # "local": a Ray of its own, never the cluster a stale ray_current_cluster names
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                     configure_logging=True, logging_level="ERROR")
        else:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
    except (ConnectionError, RuntimeError, TimeoutError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if address is None:
            raise UserError(f"cannot start embedded Ray ({first})") from None
        raise UserError(f"--address {address}: cannot join Ray ({first})") from None
    except ImportError as e:  # ray:// without ray[client]
        raise UserError(f"--address {address}: {e}; install ray[client] for ray:// addresses") from None


@contextlib.contextmanager
def logs_to(path: Path) -> Iterator[TextIO]:
    """Send everything written to this process's stdout and stderr (file descriptors 1 and 2:
    Ray's Python loggers, its C++ core worker, Tune's error reports, and the raylet's error
    messages with their state dumps, which Ray's driver prints to stdout) to ``path`` while the
    block runs; the yielded stream is the terminal's stderr, for the lines meant for the user."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    terminal = os.fdopen(os.dup(saved[2]), "w", buffering=1)
    with open(path, "a", buffering=1) as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        for fd in saved:  # and sys.stdout / sys.stderr, for when they are not file descriptors 1 and 2
            os.dup2(log.fileno(), fd)
        try:
            yield terminal
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
            terminal.close()


def disconnect() -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()
