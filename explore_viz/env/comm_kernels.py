"""The compiled rules of constrained communication (EnvConfig ``comm_latency``,
``comm_bandwidth``, ``comm_loss``): messages composed when agents exchange, landed later, and the
failed-link marks of the transmission map. The exchange phase of a step
(:func:`explore_viz.env.phases.communicate`) calls them; with every constraint off it uses
``kernels.merge`` instead, the paper's instant merge.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Kept literal so numba sees constants; grid.py holds the named versions.
_FREE, _OCC, _UNK = 0, 1, 2
_TM_FAILED_LINK = 4  # grid.TM_FAILED_LINK


@njit(cache=True, inline="always")
def union_value(maps, k, exchange, yy, xx):
    """Eq. 1's union at cell (yy, xx) of agent k's collaborative map and those of the agents it
    exchanges with: known in any map is known; occupied wins over free."""
    own = maps[k, 1, yy, xx]
    any_occ = own == _OCC
    any_free = own == _FREE
    for j in range(exchange.shape[1]):
        if exchange[k, j]:
            v = maps[j, 1, yy, xx]
            any_occ = any_occ or v == _OCC
            any_free = any_free or v == _FREE
    return _OCC if any_occ else (_FREE if any_free else _UNK)


@njit(cache=True)
def compose_messages(maps, exchange, pos, bandwidth, msg, sent):
    """The messages of this step's exchanges (latency or bandwidth on): receiver k's message
    ``msg[k]`` is the union of its group's collaborative maps now (its own included); with a
    bandwidth B > 0 it keeps only the at most B cells k does not know, nearest to k first
    (Chebyshev distance, ties by cell index y·n + x). All messages are composed before any
    lands, so members see each other's maps as they were."""
    N = exchange.shape[0]
    n = maps.shape[2]
    counts = np.zeros(n, dtype=np.int64)
    for k in range(N):
        sent[k] = False
        for j in range(N):
            if exchange[k, j]:
                sent[k] = True
        if not sent[k]:
            continue
        counts[:] = 0
        y0, x0 = pos[k, 0], pos[k, 1]
        for yy in range(n):
            for xx in range(n):
                own = maps[k, 1, yy, xx]
                u = union_value(maps, k, exchange, yy, xx)
                if bandwidth > 0:
                    if own != _UNK:
                        u = _UNK  # the receiver knows the cell: nothing to send
                    elif u != _UNK:
                        counts[max(abs(yy - y0), abs(xx - x0))] += 1
                msg[k, yy, xx] = u
        if bandwidth <= 0:
            continue
        # Distance cut: every cell nearer than `cut`, the first `take` (by index) at `cut`.
        cut = n
        take = 0
        before = 0
        for d in range(n):
            if before + counts[d] > bandwidth:
                cut = d
                take = bandwidth - before
                break
            before += counts[d]
        if cut == n:
            continue
        for yy in range(n):
            for xx in range(n):
                if msg[k, yy, xx] != _UNK:
                    d = max(abs(yy - y0), abs(xx - x0))
                    if d > cut:
                        msg[k, yy, xx] = _UNK
                    elif d == cut:
                        if take > 0:
                            take -= 1
                        else:
                            msg[k, yy, xx] = _UNK


@njit(cache=True)
def land_messages(maps, msg, valid, known, known_free, gain, received):
    """Merge the messages that arrive now (``valid[k]``) into the receivers' collaborative maps
    (union rule, occupied wins), count the cells gained, and free their slots."""
    N = valid.shape[0]
    n = maps.shape[2]
    for k in range(N):
        received[k] = valid[k]
        if not valid[k]:
            continue
        valid[k] = False
        g = 0
        gf = 0
        for yy in range(n):
            for xx in range(n):
                own = maps[k, 1, yy, xx]
                v = msg[k, yy, xx]
                if v == _UNK or v == own or own == _OCC:
                    continue
                if own == _UNK:
                    g += 1
                    if v == _FREE:
                        gf += 1
                else:  # own free, message occupied: occupied wins
                    gf -= 1
                maps[k, 1, yy, xx] = v
        gain[k] += g
        known[k] += g
        known_free[k] += gf


@njit(cache=True)
def mark_failed_links(maps, pos, failed):
    """Transmission map: the cells of agents in range whose link to k failed this step get
    TM_FAILED_LINK (after :func:`write_transmission`; the old square it clears holds them)."""
    N = pos.shape[0]
    for k in range(N):
        for j in range(N):
            if failed[k, j]:
                maps[k, 2, pos[j, 0], pos[j, 1]] = _TM_FAILED_LINK


@njit(cache=True)
def count_known_or_in_flight(maps, inflight, valid, out):
    """``out[b, y, x]`` = how many agents' collaborative maps know the cell or have it in a message
    in flight to them (the critic's state channel 2 under latency). Visits live slots only."""
    B, N = maps.shape[0], maps.shape[1]
    n = maps.shape[3]
    S = inflight.shape[1]
    seen = np.zeros((n, n), dtype=np.bool_)
    for b in range(B):
        out[b, :, :] = 0
        for k in range(N):
            for yy in range(n):
                for xx in range(n):
                    seen[yy, xx] = maps[b, k, 1, yy, xx] != _UNK
            for s in range(S):
                if valid[b, s, k]:
                    for yy in range(n):
                        for xx in range(n):
                            if inflight[b, s, k, yy, xx] != _UNK:
                                seen[yy, xx] = True
            for yy in range(n):
                for xx in range(n):
                    if seen[yy, xx]:
                        out[b, yy, xx] += 1
