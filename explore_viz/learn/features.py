"""Geodesic feature planes of an agent's own observation, for the ``geodesic`` actor.

Nearest-frontier navigation needs shortest paths over the whole map, which a few strided
convolutions cannot compute; here they are computed exactly (numba, one pass per sample, O(n²))
from the agent's observation alone (agent-specific, collaborative and transmission maps), so the
network only has to learn what to do with them.

On the collaborative map (0 free, 1 occupied, 2 unknown):

* frontier cells: known-free cells with an unknown 8-neighbour (as the frontier baseline);
* ``d_frontier``: BFS distance in moves from every known-free cell to the nearest frontier cell,
  over known-free cells with the env's move rules (8 moves; no diagonal past a non-free orthogonal
  cell, the rule of the frontier baseline);
* ``d_self``: the same BFS distance from the agent's own cell (its cell counts as free);
* the route: cells on a shortest path from the agent to a nearest frontier cell
  (``d_self + d_frontier == d_frontier[agent]``);
* the first moves: bit ``a`` set iff move ``a`` starts such a path (the set the frontier baseline
  picks from, before it avoids linked agents' cells); 0 on a frontier or with none reachable.

Moves are symmetric (a diagonal needs the same two orthogonal cells free both ways), so distances
"to" and "from" a cell are the same.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from explore_viz.env.grid import FREE, MOVES, N_MOVES, OCCUPIED, TM_INSIDE, TM_LINKED_AGENT, TM_SELF, UNKNOWN

UNREACHED = -1

# Egocentric planes of ``geodesic_inputs`` (channel order).
PLANE_NAMES = ("free", "occupied", "unknown", "own_known", "comm_square", "linked_agent", "off_map",
               "frontier", "d_frontier", "d_self", "route")
N_GEODESIC_PLANES = len(PLANE_NAMES)
# Per-sample vector of ``geodesic_inputs``: the 8 first-move bits, then these.
VECTOR_NAMES = tuple(f"first_move_{a}" for a in range(N_MOVES)) + ("d_nearest", "no_frontier", "on_frontier")
N_GEODESIC_VECTOR = len(VECTOR_NAMES)
DISTANCE_CAP = 2.0  # distances are divided by n and capped here; unreached cells hold the cap


@njit(cache=True)
def _frontier_bfs(c, y0, x0, moves, work):
    """BFS distances of one collaborative map ``c`` and agent cell (y0, x0) into ``work[3]``
    (d_frontier) and ``work[4]`` (d_self), UNREACHED where not reached; return the first-move bits.

    Works on the map padded by one cell (flat index (y + 1)·(n + 2) + x + 1), so neighbours need no
    bounds checks: ``legal`` holds each cell's legal-move bits, computed once for both searches."""
    n = c.shape[0]
    w = n + 2
    free, unknown, legal, dist, d_self, queue = work[0], work[1], work[2], work[3], work[4], work[5]
    free[:] = 0
    unknown[:] = 0
    for y in range(n):
        for x in range(n):
            v = c[y, x]
            free[(y + 1) * w + x + 1] = v == FREE
            unknown[(y + 1) * w + x + 1] = v == UNKNOWN
    a0 = (y0 + 1) * w + x0 + 1
    free[a0] = 1  # the agent's cell counts as free
    off = np.empty(8, dtype=np.int64)
    for a in range(8):
        off[a] = moves[a, 0] * w + moves[a, 1]
    # legal moves, frontier cells (known-free with an unknown 8-neighbour) as BFS sources
    dist[:] = UNREACHED
    tail = 0
    for y in range(n):
        for x in range(n):
            p = (y + 1) * w + x + 1
            if not free[p]:
                legal[p] = 0
                continue
            bits = 0
            near_unknown = 0
            for a in range(8):
                q = p + off[a]
                near_unknown |= unknown[q]
                if free[q]:
                    if (a & 1) == 0 or (free[p + moves[a, 0] * w] and free[p + moves[a, 1]]):
                        bits |= 1 << a
            legal[p] = bits
            if near_unknown and c[y, x] == FREE:
                dist[p] = 0
                queue[tail] = p
                tail += 1
    _grow(legal, off, dist, queue, tail)
    d0 = dist[a0]
    first = 0
    if d0 > 0:
        for a in range(8):
            if (legal[a0] >> a) & 1 and dist[a0 + off[a]] == d0 - 1:
                first |= 1 << a
    # single-source BFS from the agent
    d_self[:] = UNREACHED
    d_self[a0] = 0
    queue[0] = a0
    _grow(legal, off, d_self, queue, 1)
    return first


@njit(cache=True)
def _grow(legal, off, dist, queue, tail):
    """Breadth-first growth of ``dist`` from the ``tail`` cells already queued."""
    head = 0
    while head < tail:
        p = queue[head]
        head += 1
        d = dist[p] + 1
        bits = legal[p]
        for a in range(8):
            if (bits >> a) & 1:
                q = p + off[a]
                if dist[q] == UNREACHED:
                    dist[q] = d
                    queue[tail] = q
                    tail += 1


@njit(cache=True)
def _unpad(dist, out, n):
    w = n + 2
    for y in range(n):
        for x in range(n):
            out[y, x] = dist[(y + 1) * w + x + 1]


def _workspace(n: int) -> np.ndarray:
    return np.empty((6, (n + 2) * (n + 2)), dtype=np.int32)


@njit(cache=True)
def _self_cell(trans):
    n = trans.shape[0]
    for y in range(n):
        for x in range(n):
            if trans[y, x] == TM_SELF:
                return y, x
    return 0, 0


@njit(cache=True)
def _distances(coll, trans, moves, d_front, d_self, bits, work):
    n = coll.shape[1]
    for b in range(coll.shape[0]):
        y0, x0 = _self_cell(trans[b])
        bits[b] = _frontier_bfs(coll[b], y0, x0, moves, work)
        _unpad(work[3], d_front[b], n)
        _unpad(work[4], d_self[b], n)


def geodesic_distances(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw observations uint8 [B, 3, n, n] -> (d_frontier, d_self) int32 [B, n, n] (UNREACHED = -1
    where not reached) and the first-move bits uint8 [B] (see the module docstring)."""
    obs = _check_obs(obs)
    B, _, n, _ = obs.shape
    d_front = np.empty((B, n, n), dtype=np.int32)
    d_self = np.empty((B, n, n), dtype=np.int32)
    bits = np.zeros(B, dtype=np.int64)
    _distances(np.ascontiguousarray(obs[:, 1]), np.ascontiguousarray(obs[:, 2]), MOVES, d_front, d_self, bits, _workspace(n))
    return d_front, d_self, bits.astype(np.uint8)


# Encoded planes (``geodesic_codes``): integers, so an update's cache stays small (uint8 while
# DISTANCE_CAP·n fits); the distance planes hold min(d, DISTANCE_CAP·n) moves, unreached = the cap.
DISTANCE_PLANES = (PLANE_NAMES.index("d_frontier"), PLANE_NAMES.index("d_self"))
# Coarse global-frame planes of ``geodesic_codes(..., coarse=c)``, per block of the c × c grid:
# shares of collaborative occupied / unknown, own-known, own and frontier cells (compact's coarse
# summary plus frontiers), and the BFS distance from the agent to the block's nearest frontier.
COARSE_GEODESIC_NAMES = ("occupied", "unknown", "own_known", "self", "frontier", "d_self_to_frontier")
N_COARSE_GEODESIC = len(COARSE_GEODESIC_NAMES)


@njit(cache=True)
def _scaled(d, n, cap):
    return cap if d == UNREACHED else min(d / n, cap)


@njit(cache=True)
def _codes(obs, window, moves, planes, vector, coarse, work):
    B, n = obs.shape[0], obs.shape[2]
    half = window // 2
    w = n + 2
    cap = DISTANCE_CAP
    cap_steps = int(cap * n)
    c = coarse.shape[2]
    block_size = np.zeros((c, c), dtype=np.float32)
    for y in range(n):
        for x in range(n):
            block_size[y * c // n, x * c // n] += 1.0
    for b in range(B):
        spec, coll, trans = obs[b, 0], obs[b, 1], obs[b, 2]
        y0, x0 = _self_cell(trans)
        bits = _frontier_bfs(coll, y0, x0, moves, work)
        d_front, d_self = work[3], work[4]
        d0 = d_front[(y0 + 1) * w + x0 + 1]
        for a in range(8):
            vector[b, a] = (bits >> a) & 1
        vector[b, 8] = _scaled(d0, n, cap)
        vector[b, 9] = 1.0 if d0 == UNREACHED else 0.0
        vector[b, 10] = 1.0 if d0 == 0 else 0.0
        p = planes[b]
        for i in range(window):
            y = y0 - half + i
            for j in range(window):
                x = x0 - half + j
                if y < 0 or y >= n or x < 0 or x >= n:
                    for k in range(planes.shape[1]):
                        p[k, i, j] = 0
                    p[6, i, j] = 1
                    p[8, i, j] = cap_steps
                    p[9, i, j] = cap_steps
                    continue
                v, t, df, ds = coll[y, x], trans[y, x], d_front[(y + 1) * w + x + 1], d_self[(y + 1) * w + x + 1]
                p[0, i, j] = v == FREE
                p[1, i, j] = v == OCCUPIED
                p[2, i, j] = v == UNKNOWN
                p[3, i, j] = spec[y, x] != UNKNOWN
                p[4, i, j] = t == TM_INSIDE
                p[5, i, j] = t == TM_LINKED_AGENT
                p[6, i, j] = 0
                p[7, i, j] = df == 0
                p[8, i, j] = cap_steps if df == UNREACHED else min(df, cap_steps)
                p[9, i, j] = cap_steps if ds == UNREACHED else min(ds, cap_steps)
                p[10, i, j] = d0 > 0 and df >= 0 and ds >= 0 and df + ds == d0
        if c > 0:  # per block: shares of COARSE_GEODESIC_NAMES' cells, the nearest frontier's distance
            cb = coarse[b]
            cb[:] = 0.0
            cb[5] = cap
            for y in range(n):
                by = y * c // n
                for x in range(n):
                    bx = x * c // n
                    q = (y + 1) * w + x + 1
                    v = coll[y, x]
                    cb[0, by, bx] += v == OCCUPIED
                    cb[1, by, bx] += v == UNKNOWN
                    cb[2, by, bx] += spec[y, x] != UNKNOWN
                    cb[3, by, bx] += trans[y, x] == TM_SELF
                    if d_front[q] == 0:
                        cb[4, by, bx] += 1.0
                        cb[5, by, bx] = min(cb[5, by, bx], _scaled(d_self[q], n, cap))
            for by in range(c):
                for bx in range(c):
                    for k in range(5):
                        cb[k, by, bx] /= block_size[by, bx]


def geodesic_codes(obs: np.ndarray, window: int, coarse: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw observations uint8 [B, 3, n, n] -> the geodesic inputs in encoded form:

    * planes [B, 11, window, window] of integers (uint8 while DISTANCE_CAP·n < 256, else int16):
      ``PLANE_NAMES``' 0/1 planes and, in ``DISTANCE_PLANES``, distances in moves capped at
      DISTANCE_CAP·n (``decode_planes`` turns them into ``geodesic_inputs``' floats);
    * vector float32 [B, 11] (``VECTOR_NAMES``);
    * coarse float32 [B, 6, coarse, coarse] (``COARSE_GEODESIC_NAMES``, global frame, block
      (y·coarse // n, x·coarse // n)): shares of occupied, unknown, own-known, own and frontier
      cells, and the BFS distance from the agent to the block's nearest frontier (moves / n,
      DISTANCE_CAP where none is reached); [B, 6, 0, 0] for coarse 0.
    """
    obs = _check_obs(obs)
    B, _, n, _ = obs.shape
    if window < 1:
        raise ValueError(f"geodesic window must be >= 1, got {window}")
    if not 0 <= coarse <= n:
        raise ValueError(f"geodesic coarse size must be in 0..{n}, got {coarse}")
    dtype = np.uint8 if DISTANCE_CAP * n < 256 else np.int16
    planes = np.empty((B, N_GEODESIC_PLANES, window, window), dtype=dtype)
    vector = np.empty((B, N_GEODESIC_VECTOR), dtype=np.float32)
    coarse_planes = np.empty((B, N_COARSE_GEODESIC, coarse, coarse), dtype=np.float32)
    _codes(obs, window, MOVES, planes, vector, coarse_planes, _workspace(n))
    return planes, vector, coarse_planes


def decode_planes(codes: np.ndarray, grid_size: int) -> np.ndarray:
    """Encoded planes of ``geodesic_codes`` -> float32 planes of ``geodesic_inputs`` (numpy; the
    actors do the same in torch)."""
    planes = codes.astype(np.float32)
    planes[:, DISTANCE_PLANES] /= np.float32(grid_size)
    return planes


def geodesic_inputs(obs: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Raw observations uint8 [B, 3, n, n] -> the ``geodesic`` actor's inputs:

    * planes float32 [B, 11, window, window] (``PLANE_NAMES``), egocentric: the agent's cell at
      (window // 2, window // 2), as ``networks.egocentric_crop``; off-map cells have only
      ``off_map`` set and capped distances; distances are in moves / n, capped at
      ``DISTANCE_CAP``, unreached cells hold the cap;
    * vector float32 [B, 11] (``VECTOR_NAMES``): the first-move bits, d_frontier at the agent
      (scaled), no reachable frontier, standing on a frontier.
    """
    codes, vector, _ = geodesic_codes(obs, window)
    return decode_planes(codes, np.shape(obs)[-1]), vector


@njit(cache=True)
def _block_counts(state, n_values, pool, out):
    for b in range(state.shape[0]):
        for c in range(state.shape[1]):
            for y in range(state.shape[2]):
                for x in range(state.shape[3]):
                    out[b, c * n_values + min(state[b, c, y, x], n_values - 1), y // pool, x // pool] += 1


def pooled_value_counts(state: np.ndarray, n_values: int, pool: int) -> np.ndarray:
    """uint8 states [B, C, n, n] -> uint8 [B, C·n_values, ceil(n / pool), ceil(n / pool)]: per
    pool × pool block, how many cells of channel c hold value v (values clamped to n_values − 1),
    i.e. the sum-pooled one-hot planes (for ``networks.PooledCritic``)."""
    state = np.ascontiguousarray(state, dtype=np.uint8)
    if state.ndim != 4 or not 1 <= pool * pool <= 255:
        raise ValueError(f"states must be uint8 [B, C, n, n] and pool in 1..15, got {state.shape}, {pool}")
    B, C, n, _ = state.shape
    side = -(-n // pool)
    out = np.zeros((B, C * n_values, side, side), dtype=np.uint8)
    _block_counts(state, n_values, pool, out)
    return out


def _check_obs(obs: np.ndarray) -> np.ndarray:
    obs = np.ascontiguousarray(obs, dtype=np.uint8)
    if obs.ndim != 4 or obs.shape[1] != 3 or obs.shape[2] != obs.shape[3]:
        raise ValueError(f"observations must be uint8 [B, 3, n, n], got shape {obs.shape}")
    return obs
