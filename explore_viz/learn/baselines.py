"""Baselines that act on an agent's own observation only (no access to the hidden arena).

``frontier`` — decentralized nearest-frontier exploration. Each agent:
1. reads its own cell from its transmission map (value 3);
2. marks frontier cells on its collaborative map: known-free cells with an unknown 8-neighbour;
3. runs a BFS from its own cell over known-free cells with the env's move rules (8 moves, no
   diagonal past a non-free orthogonal cell) up to the nearest frontier layer, and takes a first
   move of a shortest path to a nearest frontier cell (ties broken at random, cells of directly
   linked agents avoided); compiled with numba;
4. takes ``comm`` every ``comm_every`` steps while its transmission map shows a linked agent (all
   agents count steps from the same reset, so linked agents take comm in the same step and merge);
5. after a failed move (it did not move although it tried) takes one random allowed move, which
   breaks agent-agent deadlocks.
With no reachable frontier left it takes a random allowed move.

All agents of all envs are handled together in numpy (``FrontierBatch``), so evaluation and
imitation can drive a batched env; ``random`` draws uniformly among the allowed actions.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from explore_viz.env.grid import COMM, FREE, MOVES, N_ACTIONS, N_MOVES, TM_LINKED_AGENT, TM_SELF, UNKNOWN


def _shift(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """out[..., y, x] = a[..., y + dy, x + dx], False outside."""
    out = np.zeros_like(a)
    n0, n1 = a.shape[-2], a.shape[-1]
    ys = slice(max(0, -dy), min(n0, n0 - dy))
    yd = slice(max(0, dy), min(n0, n0 + dy))
    xs = slice(max(0, -dx), min(n1, n1 - dx))
    xd = slice(max(0, dx), min(n1, n1 + dx))
    out[..., ys, xs] = a[..., yd, xd]
    return out


def frontier_cells(collaborative: np.ndarray) -> np.ndarray:
    """bool[..., n, n]: known-free cells with at least one unknown 8-neighbour."""
    unknown = collaborative == UNKNOWN
    near = np.zeros_like(unknown)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                near |= _shift(unknown, dy, dx)
    return (collaborative == FREE) & near


def frontier_distance(collaborative: np.ndarray, targets_y: np.ndarray, targets_x: np.ndarray,
                      max_iter: int | None = None) -> np.ndarray:
    """BFS distance (in moves) from the nearest frontier cell over known-free cells, for a batch
    of maps ``[M, n, n]``; grown only until every ``(targets_y[m], targets_x[m])`` is reached.
    Unreached cells hold -1."""
    m_, n, _ = collaborative.shape
    free = collaborative == FREE
    reached = frontier_cells(collaborative)
    dist = np.where(reached, 0, -1).astype(np.int32)
    # legal[a][p]: the move from p along MOVES[a] stays on free cells (no corner cut).
    steps = []
    for dy, dx in MOVES:
        side = None
        if dy and dx:
            side = _shift(free, int(dy), 0) & _shift(free, 0, int(dx))
        steps.append((int(dy), int(dx), side))
    idx = np.arange(m_)
    limit = max_iter if max_iter is not None else n * n
    for d in range(1, limit + 1):
        if (dist[idx, targets_y, targets_x] >= 0).all():
            break
        grow = np.zeros_like(reached)
        for dy, dx, side in steps:
            g = _shift(reached, dy, dx)
            if side is not None:
                g &= side
            grow |= g
        new = grow & free & ~reached
        if not new.any():
            break
        dist[new] = d
        reached |= new
    return dist


@njit(cache=True)
def _first_moves(coll: np.ndarray, py: np.ndarray, px: np.ndarray, moves: np.ndarray) -> np.ndarray:
    """For each map m: bit a of out[m] is set iff move a starts a shortest known-free path from
    (py[m], px[m]) to a nearest frontier cell (legal moves only: no diagonal past a non-free
    orthogonal cell). 0 when no frontier is reachable or the agent stands on one.
    Layered BFS from the agent, propagating the set of first moves (exact ties)."""
    M, n = coll.shape[0], coll.shape[1]
    out = np.zeros(M, dtype=np.uint8)
    dist = np.empty((n, n), dtype=np.int32)
    first = np.zeros((n, n), dtype=np.uint8)
    queue = np.empty(n * n, dtype=np.int32)
    for m in range(M):
        c = coll[m]
        dist[:, :] = -1
        y0, x0 = py[m], px[m]
        dist[y0, x0] = 0
        first[y0, x0] = 0
        head, tail = 0, 1
        queue[0] = y0 * n + x0
        result = np.uint8(0)
        while head < tail:
            cell = queue[head]
            head += 1
            y, x = cell // n, cell % n
            d = dist[y, x]
            for a in range(8):
                dy, dx = moves[a, 0], moves[a, 1]
                ty, tx = y + dy, x + dx
                if ty < 0 or ty >= n or tx < 0 or tx >= n or c[ty, tx] != 0:
                    continue
                if dy != 0 and dx != 0 and (c[ty, x] != 0 or c[y, tx] != 0):
                    continue
                bits = np.uint8(1 << a) if d == 0 else first[y, x]
                if dist[ty, tx] == -1:
                    dist[ty, tx] = d + 1
                    first[ty, tx] = bits
                    queue[tail] = ty * n + tx
                    tail += 1
                elif dist[ty, tx] == d + 1:
                    first[ty, tx] |= bits
        # the nearest frontier layer: cells whose 8-neighbourhood holds an unknown cell
        best = -1
        for i in range(tail):
            cell = queue[i]
            y, x = cell // n, cell % n
            d = dist[y, x]
            if best >= 0 and d > best:
                break
            is_frontier = False
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    ty, tx = y + dy, x + dx
                    if 0 <= ty < n and 0 <= tx < n and c[ty, tx] == 2:
                        is_frontier = True
            if is_frontier:
                if d == 0:
                    break  # standing on a frontier: no "closer" move
                best = d
                result |= first[y, x]
        out[m] = result
    return out


class FrontierBatch:
    """Nearest-frontier actions for ``[B, N]`` agents; keeps per-agent memory between steps."""

    def __init__(self, num_envs: int, n_agents: int, seed: int = 0, comm_every: int = 5) -> None:
        self.B, self.N = num_envs, n_agents
        self.comm_every = comm_every
        self.rng = np.random.default_rng(seed)
        self.steps = np.zeros((num_envs, n_agents), dtype=np.int64)
        self.last_pos = np.full((num_envs, n_agents, 2), -1, dtype=np.int64)
        self.last_action = np.full((num_envs, n_agents), -1, dtype=np.int64)

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget the memory of the given envs (all when None): a new episode begins there."""
        sel = slice(None) if envs is None else envs
        self.steps[sel] = 0
        self.last_pos[sel] = -1
        self.last_action[sel] = -1

    def act(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        """obs uint8[B, N, 3, n, n], masks int8[B, N, 10] -> actions int64[B, N]."""
        B, N = obs.shape[:2]
        n = obs.shape[-1]
        flat = obs.reshape(B * N, 3, n, n)
        mask = masks.reshape(B * N, N_ACTIONS).astype(bool)
        trans = flat[:, 2]
        self_cell = (trans == TM_SELF).reshape(B * N, -1).argmax(axis=1)
        py, px = self_cell // n, self_cell % n
        pos = np.stack([py, px], axis=1).reshape(B, N, 2)

        coll = np.ascontiguousarray(flat[:, 1])
        bits = _first_moves(coll, py.astype(np.int64), px.astype(np.int64), MOVES)
        ty = py[:, None] + MOVES[None, :, 0]
        tx = px[:, None] + MOVES[None, :, 1]
        inside = (ty >= 0) & (ty < n) & (tx >= 0) & (tx < n)
        tyc, txc = np.clip(ty, 0, n - 1), np.clip(tx, 0, n - 1)
        rows = np.arange(B * N)[:, None]
        linked_cell = trans[rows, tyc, txc] == TM_LINKED_AGENT
        move_ok = mask[:, :N_MOVES] & inside & ~linked_cell
        closer = move_ok & ((bits[:, None] >> np.arange(N_MOVES, dtype=np.uint8)[None, :]) & 1).astype(bool)

        # Random tie-break: the allowed choice with the largest random key wins.
        keys = self.rng.random((B * N, N_ACTIONS))
        any_move = mask.copy()
        any_move[:, N_MOVES:] = False
        any_move[:, :N_MOVES] &= ~linked_cell
        no_move = ~any_move.any(axis=1)
        any_move[no_move, :N_MOVES] = mask[no_move, :N_MOVES]  # hemmed in by agents: allow any
        random_move = np.argmax(np.where(any_move, keys, -1.0), axis=1)
        random_move[~any_move.any(axis=1)] = 8  # nothing allowed but stay / comm
        toward = np.argmax(np.where(closer, keys[:, :N_MOVES], -1.0), axis=1)
        actions = np.where(closer.any(axis=1), toward, random_move).reshape(B, N)

        # After a failed move: one random allowed move.
        tried = (self.last_action >= 0) & (self.last_action < N_MOVES)
        stuck = tried & (pos == self.last_pos).all(axis=-1)
        actions = np.where(stuck, random_move.reshape(B, N), actions)

        linked = (trans == TM_LINKED_AGENT).reshape(B * N, -1).any(axis=1).reshape(B, N)
        comm_now = linked & (self.steps % self.comm_every == self.comm_every - 1)
        actions = np.where(comm_now, COMM, actions)

        self.steps += 1
        self.last_pos = pos
        self.last_action = actions.copy()
        return actions.astype(np.int64)
