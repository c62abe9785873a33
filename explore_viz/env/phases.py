"""The grid step in phases, each over every env of one bundle (:mod:`explore_viz.env.batch_state`).

A step is the physical phase, then the phase every world shares:

1. :func:`move_and_detect` — the grid world's moves and detection. A world with other physics
   (the TurtleBot3 world) replaces this phase only: it moves its robots and writes its sensed
   detection into the same arrays (``collided``, ``discovered``, ``discovered_free``, the maps).
2. :func:`communicate` — per env: links with failures (:func:`link_phase`), the exchange of maps
   (:func:`exchange_phase`: the instant merge, or landings then new messages), D_shared, the
   transmission maps (:func:`transmission_phase`), the action masks and the rewards
   (:func:`reward_phase`).

The rules themselves are the per-env kernels of :mod:`explore_viz.env.kernels` and
:mod:`explore_viz.env.comm_kernels`; the phases only say which arrays of env b they act on.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from explore_viz.env.comm_kernels import compose_messages, land_messages, mark_failed_links
from explore_viz.env.kernels import (action_masks, detect, link_networks, link_networks_lossy, merge,
                                     resolve_moves, rewards_received, write_transmission)

_UNK = 2  # grid.UNKNOWN
_COMM = 9  # grid.COMM


@njit(cache=True)
def move_and_detect(s):
    """The grid world's physical phase of every env: moves resolved on the grid, then detection;
    ``old_positions[b]`` gets the positions before the move."""
    B, N = s.actions.shape
    new_pos = np.empty((N, 2), dtype=np.int64)
    for b in range(B):
        s.old_positions[b] = s.positions[b]
        resolve_moves(s.arena[b], s.positions[b], s.actions[b], new_pos, s.collided[b])
        s.positions[b, :, :] = new_pos
        detect(s.arena[b], s.maps[b], s.positions[b], s.detection_pad, s.discovered[b], s.discovered_free[b])
        for k in range(N):
            s.known[b, k] += s.discovered[b, k]
            s.known_free[b, k] += s.discovered_free[b, k]


@njit(cache=True)
def communicate(s):
    """The phase of a step every world shares, for every env once its agents have moved and
    detected: links, the exchange of maps, D_shared, transmission maps, masks, rewards.

    Communication constraints (EnvConfig.comm_*; all off gives the paper's step): with ``lossy``
    the links use this step's failures ``link_fails[b]``; with ``comm_latency`` L > 0 the messages
    sent at step t wait in ring slot t mod L of ``inflight[b]`` (``inflight_valid[b]`` marks the
    live ones) and land at step t + L, before the step's own exchanges are composed; with a
    ``comm_bandwidth`` and no latency, slot 0 is scratch space. ``step_count[b]`` is the number of
    steps before this one."""
    B, N = s.actions.shape
    n = s.maps.shape[3]
    comm = np.empty(N, dtype=np.bool_)
    received = np.empty(N, dtype=np.bool_)
    for b in range(B):
        for k in range(N):
            s.n_unknown[b, k] = n * n - s.known[b, k]
            comm[k] = s.actions[b, k] == _COMM
        link_phase(s, b)
        exchange_phase(s, b, comm, received)
        for k in range(N):
            s.d_shared[b] += s.comm_gain[b, k]
        transmission_phase(s, b, s.full_transmission)
        action_masks(s.maps[b], s.positions[b], s.use_action_mask, s.action_masks[b])
        reward_phase(s, b, comm, received)


@njit(cache=True)
def link_phase(s, b):
    """Env b's links and networks; with ``lossy``, this step's failures fail links in range."""
    if s.lossy:
        link_networks_lossy(s.positions[b], s.comm_pad, s.link_fails[b], s.links[b], s.failed_links[b],
                            s.reach[b])
    else:
        link_networks(s.positions[b], s.comm_pad, s.links[b], s.reach[b])


@njit(cache=True)
def exchange_phase(s, b, comm, received):
    """Env b's exchange of maps among the agents that took comm (``comm[k]``): the paper's instant
    merge, or with latency or bandwidth the messages that land now, then this step's messages.
    ``received[k]``: whether a merge reached k this step (r_com's comm indicator)."""
    N = comm.shape[0]
    latency, bandwidth = s.comm_latency, s.comm_bandwidth
    if latency <= 0 and bandwidth <= 0:
        merge(s.maps[b], comm, s.reach[b], s.exchange[b], s.known[b], s.known_free[b], s.comm_gain[b])
        received[:] = comm
        return
    for i in range(N):
        s.comm_gain[b, i] = 0
        for j in range(N):
            s.exchange[b, i, j] = comm[i] and comm[j] and i != j and s.reach[b, i, j]
    slot = (s.step_count[b] + 1) % latency if latency > 0 else 0
    if latency > 0:  # messages sent L steps ago arrive first
        land_messages(s.maps[b], s.inflight[b, slot], s.inflight_valid[b, slot], s.known[b], s.known_free[b],
                      s.comm_gain[b], received)
    compose_messages(s.maps[b], s.exchange[b], s.positions[b], bandwidth, s.inflight[b, slot],
                     s.inflight_valid[b, slot])
    if latency == 0:
        land_messages(s.maps[b], s.inflight[b, slot], s.inflight_valid[b, slot], s.known[b], s.known_free[b],
                      s.comm_gain[b], received)


@njit(cache=True)
def transmission_phase(s, b, full):
    """Env b's transmission maps (``full``: redrawn whole, else around the moves) and, with
    ``lossy``, the marks of this step's failed links."""
    write_transmission(s.maps[b], s.old_positions[b], s.positions[b], s.links[b], s.comm_pad, full)
    if s.lossy:
        mark_failed_links(s.maps[b], s.positions[b], s.failed_links[b])


@njit(cache=True)
def reward_phase(s, b, comm, received):
    """Env b's rewards and reward terms (the study case's, :func:`kernels.rewards_received`)."""
    n = s.maps.shape[3]
    rewards_received(s.study_case, n, s.e_max, s.r_rep, s.r_bou, s.r_col, s.r_ndi, s.r_exp, s.actions[b],
                     s.positions[b], s.collided[b], s.discovered[b], s.comm_gain[b], s.n_unknown[b], comm,
                     received, s.reach[b], s.exchange[b], s.prev_discovered[b], s.d_since[b], s.rewards[b],
                     s.terms[:, b])


@njit(cache=True)
def reset_env_maps(s, b):
    """Env b at a reset (arena and positions placed): blank maps, the first detection (no step's
    discovery: it seeds the known-cell counters), then :func:`first_views`."""
    s.maps[b, :, 0:2, :, :] = _UNK
    detect(s.arena[b], s.maps[b], s.positions[b], s.detection_pad, s.known[b], s.known_free[b])
    first_views(s, b)


@njit(cache=True)
def first_views(s, b):
    """Env b's links (none fails at a reset), transmission maps and masks after its first
    detection: the part of a reset every world shares."""
    link_networks(s.positions[b], s.comm_pad, s.links[b], s.reach[b])
    write_transmission(s.maps[b], s.positions[b], s.positions[b], s.links[b], s.comm_pad, True)
    action_masks(s.maps[b], s.positions[b], s.use_action_mask, s.action_masks[b])
