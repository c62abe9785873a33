"""The grid step in phases, each over every env of one bundle (:mod:`explore_viz.env.batch_state`).

A step is the physical phase, then the phase every world shares:

1. :func:`move_and_detect` — the grid world's moves and detection. A world with other physics
   (the TurtleBot3 world) replaces this phase only: it moves its robots and writes its sensed
   detection into the same arrays (``collided``, ``discovered``, ``discovered_free``, the maps).
2. :func:`communicate` — per env: links with failures (``kernels.link_networks_lossy``), the
   exchange of maps (``kernels.merge``, or ``comm_kernels.land_messages`` then
   ``compose_messages``), D_shared, the transmission maps (``kernels.write_transmission``,
   ``comm_kernels.mark_failed_links``), the action masks and the rewards.

The rules themselves are the per-env kernels of :mod:`explore_viz.env.kernels` and
:mod:`explore_viz.env.comm_kernels`; the phases only say which arrays of env b they act on.
At reset, :func:`reset_env_maps` (the grid world's first detection, then :func:`first_views`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from explore_viz.env.comm_kernels import compose_messages, land_messages, mark_failed_links
from explore_viz.env.grid import COMM, UNKNOWN
from explore_viz.env.kernels import (action_masks, detect, link_networks, link_networks_lossy, merge,
                                     resolve_moves, rewards_received, write_transmission)


@njit(cache=True)
def move_and_detect(s):
    """The grid world's physical phase of every env: moves resolved on the grid, then detection;
    ``old_positions[b]`` gets the positions before the move."""
    # The bundle's fields read once into locals (see communicate).
    arena, maps, positions, old_pos, actions = s.arena, s.maps, s.positions, s.old_positions, s.actions
    known, known_free, discovered, discovered_free = s.known, s.known_free, s.discovered, s.discovered_free
    collided, pad = s.collided, s.detection_pad
    B, N = actions.shape
    new_pos = np.empty((N, 2), dtype=np.int64)
    for b in range(B):
        old_pos[b] = positions[b]
        resolve_moves(arena[b], positions[b], actions[b], new_pos, collided[b])
        positions[b, :, :] = new_pos
        detect(arena[b], maps[b], positions[b], pad, discovered[b], discovered_free[b])
        for k in range(N):
            known[b, k] += discovered[b, k]
            known_free[b, k] += discovered_free[b, k]


@njit(cache=True)
def communicate(s):
    """The phase of a step every world shares, for every env once its agents have moved and
    detected: links with failures, the exchange of maps (the instant merge, or landings then new
    messages), D_shared, transmission maps, masks, rewards.

    Communication constraints (EnvConfig.comm_*; all off gives the paper's step): with ``lossy``
    the links use this step's failures ``link_fails[b]`` (``failed_links[b]`` gets the failed links
    in range); with ``comm_latency`` L > 0 the messages sent at step t wait in ring slot t mod L of
    ``inflight[b]`` (``inflight_valid[b]`` marks the live ones) and land at step t + L, before the
    step's own exchanges are composed; with a ``comm_bandwidth`` and no latency, slot 0 is scratch
    space. ``step_count[b]`` is the number of steps before this one; ``full_transmission``: redraw
    the transmission maps whole instead of around the moves (``old_positions``)."""
    # The bundle's fields read once into locals, not inside the loop over envs: each read of a
    # field counts a reference (measured: 4 % of a step at B = 1024 when read per env).
    maps, positions, old_pos, actions = s.maps, s.positions, s.old_positions, s.actions
    known, known_free, prev_discovered, d_since, d_shared = s.known, s.known_free, s.prev_discovered, s.d_since, s.d_shared
    links, failed, fails, reach, masks = s.links, s.failed_links, s.link_fails, s.reach, s.action_masks
    collided, discovered, gain, n_unknown, exchange = s.collided, s.discovered, s.comm_gain, s.n_unknown, s.exchange
    rewards, terms, inflight, inflight_valid, step_count = s.rewards, s.terms, s.inflight, s.inflight_valid, s.step_count
    comm_pad, case, e_max, use_mask, lossy, full = s.comm_pad, s.study_case, s.e_max, s.use_action_mask, s.lossy, \
        s.full_transmission
    r_rep, r_bou, r_col, r_ndi, r_exp_min = s.r_rep, s.r_bou, s.r_col, s.r_ndi, s.r_exp
    latency, bandwidth = s.comm_latency, s.comm_bandwidth
    B, N = actions.shape
    n = maps.shape[3]
    comm = np.empty(N, dtype=np.bool_)
    received = np.empty(N, dtype=np.bool_)  # r_com's comm indicator: a merge reached k this step
    messaging = latency > 0 or bandwidth > 0
    for b in range(B):
        for k in range(N):
            n_unknown[b, k] = n * n - known[b, k]
            comm[k] = actions[b, k] == COMM
        # links, with failures
        if lossy:
            link_networks_lossy(positions[b], comm_pad, fails[b], links[b], failed[b], reach[b])
        else:
            link_networks(positions[b], comm_pad, links[b], reach[b])
        # the exchange of maps
        if not messaging:
            merge(maps[b], comm, reach[b], exchange[b], known[b], known_free[b], gain[b])
            received[:] = comm
        else:
            for i in range(N):
                gain[b, i] = 0
                for j in range(N):
                    exchange[b, i, j] = comm[i] and comm[j] and i != j and reach[b, i, j]
            slot = (step_count[b] + 1) % latency if latency > 0 else 0
            if latency > 0:  # landings: messages sent L steps ago arrive first
                land_messages(maps[b], inflight[b, slot], inflight_valid[b, slot], known[b], known_free[b], gain[b],
                              received)
            compose_messages(maps[b], exchange[b], positions[b], bandwidth, inflight[b, slot], inflight_valid[b, slot])
            if latency == 0:
                land_messages(maps[b], inflight[b, slot], inflight_valid[b, slot], known[b], known_free[b], gain[b],
                              received)
        for k in range(N):
            d_shared[b] += gain[b, k]
        # transmission maps, masks, rewards
        write_transmission(maps[b], old_pos[b], positions[b], links[b], comm_pad, full)
        if lossy:
            mark_failed_links(maps[b], positions[b], failed[b])
        action_masks(maps[b], positions[b], use_mask, masks[b])
        rewards_received(case, n, e_max, r_rep, r_bou, r_col, r_ndi, r_exp_min, actions[b], positions[b], collided[b],
                         discovered[b], gain[b], n_unknown[b], comm, received, reach[b], exchange[b],
                         prev_discovered[b], d_since[b], rewards[b], terms[:, b])


@njit(cache=True)
def reset_env_maps(s, b):
    """Env b at a reset (arena and positions placed): blank maps, the first detection (no step's
    discovery: it seeds the known-cell counters), then :func:`first_views`."""
    s.maps[b, :, 0:2, :, :] = UNKNOWN
    detect(s.arena[b], s.maps[b], s.positions[b], s.detection_pad, s.known[b], s.known_free[b])
    first_views(s, b)


@njit(cache=True)
def first_views(s, b):
    """Env b's links (none fails at a reset), transmission maps and masks after its first
    detection: the part of a reset every world shares."""
    link_networks(s.positions[b], s.comm_pad, s.links[b], s.reach[b])
    write_transmission(s.maps[b], s.positions[b], s.positions[b], s.links[b], s.comm_pad, True)
    action_masks(s.maps[b], s.positions[b], s.use_action_mask, s.action_masks[b])
