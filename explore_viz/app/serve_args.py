"""`explore-viz serve`'s arguments and the listen check run before anything starts."""

from __future__ import annotations

import dataclasses
import errno
import socket
from typing import Annotated

import tyro

from explore_viz.errors import UserError

DEFAULT_SCENE_HZ = 10.0  # 3-D redraws per second while playing (readouts and maps: every step)


@dataclasses.dataclass
class ServeArgs:
    """Serve the live browser app: watch, steer and edit exploration, compare and fork policies."""

    policy: Annotated[str | None, tyro.conf.arg(
        metavar="POLICY", help_behavior_hint="(default: policies/case4 at the paper's 50x50, 4 agents, r_c 5 m; policies/general elsewhere; else frontier)")] = None
    """A policy folder (policies/case1 ... policies/case4, policies/general, a train --out folder), a built-in policy: frontier, coordinated, random or manual (you pick each agent's action), or your own code FILE.py:NAME / package.module:NAME (it runs that code, so it is taken only from this command line)."""
    compare: Annotated[str | None, tyro.conf.arg(metavar="A,B[,C,D]", help_behavior_hint="")] = None
    """Run 2-4 policies side by side from the start on the same arena, e.g. policies/case4,frontier (FILE.py:NAME allowed too)."""
    watch: Annotated[str | None, tyro.conf.arg(metavar="RUN_DIR", help_behavior_hint="")] = None
    """A training run's folder (train --out): show its train.csv live and load its newest policy at every checkpoint."""
    study_case: Annotated[int | None, tyro.conf.arg(
        aliases=("--case",), metavar="{1,2,3,4}", help_behavior_hint="(default: the policy's own, else 4)")] = None
    """Reward study case (the rewards shown)."""
    arena: Annotated[str | None, tyro.conf.arg(metavar="FILE", help_behavior_hint="")] = None
    """Start on this arena: an arena JSON or a ROS map .yaml beside its image (the app takes its size)."""
    seed: int = 0
    """Seed of the first random arena and of the policy."""
    record: Annotated[str | None, tyro.conf.arg(metavar="FILE.rrd", help_behavior_hint="")] = None
    """Stream the session to this rerun recording from the start."""
    host: str = "127.0.0.1"
    """Interface to listen on; 0.0.0.0 exposes the app to the network."""
    port: int = 8080
    """TCP port; 0 picks a free one, a busy one makes the app try the next."""
    scene_hz: float = DEFAULT_SCENE_HZ
    """3-D scene redraws per second while playing, 1-60 (maps and readouts update every step); 1-2 lets a browser without a GPU (software WebGL) show every step."""
    agents: int = 4
    """Agents in the team (1-16); the Settings folder changes it live."""
    grid_size: int = 50
    """Arena side in cells (16-128; cells of 0.5 m)."""
    comm_range: float = 5.0
    """Communication range r_c in metres (a whole number of 0.5 m cells)."""
    detection_range: float = 1.0
    """Detection range r_d in metres (a whole number of 0.5 m cells)."""


def check_listen(host: str, port: int) -> None:
    """UserError naming `host` (or `port`) unless this machine can listen there.

    viser, given an address it cannot bind, retries 1000 ports and then waits forever, so the
    address is tried here first: a bind sends no traffic. A busy port is fine (viser takes the next).
    """
    try:
        addrs = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as err:
        raise UserError(f"--host {host}: cannot resolve it ({getattr(err, 'strerror', None) or err})") from None
    problem: OSError | None = None
    for family, kind, proto, _, addr in addrs:
        try:
            with socket.socket(family, kind, proto) as sock:
                sock.bind((addr[0], port, *addr[2:]))
            return
        except OSError as err:
            if err.errno == errno.EADDRINUSE:  # the address is ours, the port busy: viser takes the next
                return
            problem = problem or err
    why = problem.strerror if problem is not None else "no address"
    if problem is not None and problem.errno == errno.EACCES:
        raise UserError(f"--port {port}: not allowed to listen on it ({why})")
    raise UserError(f"--host {host}: this machine cannot listen on that address ({why})")
