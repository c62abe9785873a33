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

``coordinated`` — coordinated multi-robot frontier exploration after Burgard et al. (2005),
decentralized the same way: each agent treats itself and the agents its transmission map shows
linked (value 2) as the team, assigns them frontier targets greedily on its own collaborative map
(utility minus BFS travel cost; an assigned target devalues the targets near it, so the next agent
goes elsewhere), in a fixed order (cell index) so that agents with the same map agree, and heads
for its own target; steps 4-5 as for ``frontier``. Alone it is nearest-frontier exploration.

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
def _bfs_first_moves(c: np.ndarray, y0: int, x0: int, moves: np.ndarray, dist: np.ndarray,
                     first: np.ndarray, queue: np.ndarray) -> int:
    """Layered BFS from (y0, x0) over the free cells of map ``c`` with the env's move rules (no
    diagonal past a non-free orthogonal cell). Fills ``dist`` (-1 unreached) and ``first`` (bit a
    set iff move a starts a shortest path to the cell; exact ties kept); ``queue[:tail]`` holds the
    reached cells in BFS order. Returns tail."""
    n = c.shape[0]
    dist[:, :] = -1
    dist[y0, x0] = 0
    first[y0, x0] = 0
    head, tail = 0, 1
    queue[0] = y0 * n + x0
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
    return tail


@njit(cache=True)
def _is_frontier(c: np.ndarray, y: int, x: int) -> bool:
    """A cell whose 8-neighbourhood holds an unknown cell (callers pass known-free cells)."""
    n = c.shape[0]
    for dy in range(-1, 2):
        for dx in range(-1, 2):
            ty, tx = y + dy, x + dx
            if 0 <= ty < n and 0 <= tx < n and c[ty, tx] == 2:
                return True
    return False


@njit(cache=True)
def _first_moves(coll: np.ndarray, py: np.ndarray, px: np.ndarray, moves: np.ndarray) -> np.ndarray:
    """For each map m: bit a of out[m] is set iff move a starts a shortest known-free path from
    (py[m], px[m]) to a nearest frontier cell (legal moves only: no diagonal past a non-free
    orthogonal cell). 0 when no frontier is reachable or the agent stands on one."""
    M, n = coll.shape[0], coll.shape[1]
    out = np.zeros(M, dtype=np.uint8)
    dist = np.empty((n, n), dtype=np.int32)
    first = np.zeros((n, n), dtype=np.uint8)
    queue = np.empty(n * n, dtype=np.int32)
    for m in range(M):
        c = coll[m]
        tail = _bfs_first_moves(c, py[m], px[m], moves, dist, first, queue)
        # the nearest frontier layer
        best = -1
        result = np.uint8(0)
        for i in range(tail):
            cell = queue[i]
            y, x = cell // n, cell % n
            d = dist[y, x]
            if best >= 0 and d > best:
                break
            if _is_frontier(c, y, x):
                if d == 0:
                    break  # standing on a frontier: no "closer" move
                best = d
                result |= first[y, x]
        out[m] = result
    return out


@njit(cache=True)
def _coordinated_moves(coll: np.ndarray, trans: np.ndarray, moves: np.ndarray, cost_per_cell: float,
                       radius: float) -> np.ndarray:
    """Burgard et al.'s greedy frontier assignment, as agent m computes it from its own maps:
    the robots are its own cell (transmission value 3) and its linked agents' cells (value 2), in
    cell-index order; targets are the frontier cells of its collaborative map, utility 1 each; the
    (robot, target) pair of largest utility - cost_per_cell · BFS distance is assigned (ties: lower
    robot, then lower target cell index), and every target within ``radius`` cells (Euclidean) of
    the assigned one loses 1 - distance/radius utility; repeated until m itself is assigned. Returns
    the first-move bits of m's shortest paths to its target (0: no reachable frontier)."""
    M, n = coll.shape[0], coll.shape[1]
    out = np.zeros(M, dtype=np.uint8)
    first = np.zeros((n, n), dtype=np.uint8)
    scratch = np.zeros((n, n), dtype=np.uint8)
    queue = np.empty(n * n, dtype=np.int32)
    targets = np.empty(n * n, dtype=np.int64)
    for m in range(M):
        c, t = coll[m], trans[m]
        robots = np.flatnonzero(t.ravel() >= 2)  # linked agents (2) and self (3), by cell index
        G = robots.size
        me = -1
        dists = np.empty((G, n, n), dtype=np.int32)
        for g in range(G):
            y0, x0 = robots[g] // n, robots[g] % n
            if t[y0, x0] == 3:
                me = g
                _bfs_first_moves(c, y0, x0, moves, dists[g], first, queue)
            else:
                _bfs_first_moves(c, y0, x0, moves, dists[g], scratch, queue)
        F = 0
        for y in range(n):
            for x in range(n):
                if c[y, x] == 0 and _is_frontier(c, y, x):
                    targets[F] = y * n + x
                    F += 1
        if me < 0 or F == 0:
            continue
        utility = np.ones(F)
        assigned = np.zeros(G, dtype=np.bool_)
        for _ in range(G):
            best, br, bf = -np.inf, -1, -1
            for g in range(G):
                if assigned[g]:
                    continue
                for f in range(F):
                    d = dists[g, targets[f] // n, targets[f] % n]
                    if d >= 0 and utility[f] - cost_per_cell * d > best:
                        best, br, bf = utility[f] - cost_per_cell * d, g, f
            if br < 0:
                break
            ty, tx = targets[bf] // n, targets[bf] % n
            if br == me:
                out[m] = first[ty, tx]
                break
            assigned[br] = True
            for f in range(F):
                d = np.sqrt((targets[f] // n - ty) ** 2 + (targets[f] % n - tx) ** 2)
                if d < radius:
                    utility[f] -= 1.0 - d / radius
    return out


DEFAULT_COMM_EVERY = 5  # steps between the frontier baselines' comm actions while linked
COORDINATED_COST_PER_CELL = 0.05  # 20 cells of travel are worth a whole unassigned target
COORDINATED_RADIUS = 10.0  # cells: an assigned target devalues the frontier around it


def _action_distribution(toward: np.ndarray, any_move: np.ndarray, comm_now: np.ndarray) -> np.ndarray:
    """The distribution ``FrontierBatch.act`` drew each action from, float32 [M, N_ACTIONS]: comm
    where it is due, else uniform over the moves ``toward`` the target ([M, 8]) where there are
    any, else uniform over the allowed moves (``any_move`` [M, 10]), else stay."""
    M = toward.shape[0]
    toward_all = np.zeros_like(any_move)
    toward_all[:, :N_MOVES] = toward
    choice = np.where(toward.any(axis=1)[:, None], toward_all, any_move).astype(np.float32)
    none = choice.sum(axis=1) == 0
    choice[none, N_MOVES] = 1.0  # stay
    choice[comm_now] = 0.0
    choice[comm_now, COMM] = 1.0
    return choice / choice.sum(axis=1, keepdims=True).reshape(M, 1)


def coordinated_first_moves(coll: np.ndarray, trans: np.ndarray, cost_per_cell: float = COORDINATED_COST_PER_CELL,
                            radius: float = COORDINATED_RADIUS) -> np.ndarray:
    """uint8[M]: for each agent's own collaborative map ``coll`` [M, n, n] and transmission map
    ``trans`` [M, n, n], the first-move bits of its shortest paths to the frontier target the
    coordinated assignment gives it (0: no reachable frontier)."""
    return _coordinated_moves(np.ascontiguousarray(coll), np.ascontiguousarray(trans), MOVES, float(cost_per_cell),
                              float(radius))


class FrontierBatch:
    """Nearest-frontier actions for ``[B, N]`` agents; keeps per-agent memory between steps."""

    def __init__(self, num_envs: int, n_agents: int, seed: int = 0,
                 comm_every: int | None = DEFAULT_COMM_EVERY) -> None:
        if comm_every is not None and comm_every < 1:
            raise ValueError(f"comm_every must be a positive number of steps or None (never), got {comm_every!r}")
        self.B, self.N = num_envs, n_agents
        self.comm_every = comm_every
        self.rng = np.random.default_rng(seed)
        self.steps = np.zeros((num_envs, n_agents), dtype=np.int64)
        self.last_pos = np.full((num_envs, n_agents, 2), -1, dtype=np.int64)
        self.last_action = np.full((num_envs, n_agents), -1, dtype=np.int64)
        # What the last ``act`` drew each action from (behaviour cloning's soft labels).
        self.last_distribution = np.zeros((num_envs, n_agents, N_ACTIONS), dtype=np.float32)

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget the memory of the given envs (all when None): a new episode begins there."""
        sel = slice(None) if envs is None else envs
        self.steps[sel] = 0
        self.last_pos[sel] = -1
        self.last_action[sel] = -1

    def first_move_bits(self, coll: np.ndarray, trans: np.ndarray, py: np.ndarray, px: np.ndarray) -> np.ndarray:
        """uint8[M]: bit a set iff move a heads for this agent's target (a nearest frontier)."""
        return _first_moves(coll, py, px, MOVES)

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
        bits = self.first_move_bits(coll, trans, py.astype(np.int64), px.astype(np.int64))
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
        heading = closer.any(axis=1)
        actions = np.where(heading, toward, random_move).reshape(B, N)

        # After a failed move: one random allowed move.
        tried = (self.last_action >= 0) & (self.last_action < N_MOVES)
        stuck = tried & (pos == self.last_pos).all(axis=-1)
        actions = np.where(stuck, random_move.reshape(B, N), actions)

        linked = (trans == TM_LINKED_AGENT).reshape(B * N, -1).any(axis=1).reshape(B, N)
        if self.comm_every is None:
            comm_now = np.zeros_like(linked)
        else:
            comm_now = linked & (self.steps % self.comm_every == self.comm_every - 1)
        actions = np.where(comm_now, COMM, actions)
        self.last_distribution = _action_distribution(closer & heading[:, None] & ~stuck.reshape(-1)[:, None],
                                                      any_move, comm_now.reshape(-1)).reshape(B, N, N_ACTIONS)

        self.steps += 1
        self.last_pos = pos
        self.last_action = actions.copy()
        return actions.astype(np.int64)


class CoordinatedBatch(FrontierBatch):
    """Coordinated frontier exploration (Burgard et al. 2005), decentralized: each agent assigns
    frontier targets to itself and the agents it sees linked (``_coordinated_moves``) and heads for
    its own; comm, avoidance and unsticking as in :class:`FrontierBatch`.

    ``cost_per_cell`` weighs travel against utility (one unit of utility = 1 / cost_per_cell cells of
    travel); ``radius`` is how far (cells) an assigned target lowers the utility of others."""

    def __init__(self, num_envs: int, n_agents: int, seed: int = 0, comm_every: int | None = DEFAULT_COMM_EVERY,
                 cost_per_cell: float = COORDINATED_COST_PER_CELL, radius: float = COORDINATED_RADIUS) -> None:
        super().__init__(num_envs, n_agents, seed=seed, comm_every=comm_every)
        self.cost_per_cell, self.radius = float(cost_per_cell), float(radius)

    def first_move_bits(self, coll: np.ndarray, trans: np.ndarray, py: np.ndarray, px: np.ndarray) -> np.ndarray:
        return coordinated_first_moves(coll, trans, self.cost_per_cell, self.radius)

