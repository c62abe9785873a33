"""The batched exploration core: B arenas × N agents stepped together with numpy.

This is the one place the step rules are written (DESIGN.md "Grid model" and "Rewards");
:class:`~explore_viz.env.pz_env.ExplorationEnv` is a view over a core with B = 1.

State per env b:
- ``arena[b]`` true 0/1 grid; ``positions[b, k] = (y, x)``;
- ``maps[b, k]`` = the observation of agent k: channel 0 agent-specific, 1 collaborative,
  2 transmission map (uint8, reused in place: copy what you keep);
- counters kept incrementally so no step rescans whole maps: known cells and known free cells
  of each collaborative map, discoveries of the previous step (case 3), ``d_since[b, k, j]``
  = k's discoveries since it last exchanged maps with j (case 4), and D_shared.
"""

from __future__ import annotations

import functools
from typing import Any, Sequence

import numpy as np

from explore_viz.env.arena import Start, generate_arena, validate_arena, validate_starts
from explore_viz.env.config import EnvConfig
from explore_viz.env.grid import (
    ACTION_DELTAS,
    COMM,
    MOVES,
    N_ACTIONS,
    N_MOVES,
    OCCUPIED,
    STAY,
    TM_LINKED_AGENT,
    TM_SELF,
    UNKNOWN,
    reachability,
)

SPECIFIC, COLLABORATIVE, TRANSMISSION = 0, 1, 2
STATE_CHANNELS = 3


@functools.lru_cache(maxsize=4)
def comm_squares(n: int, comm_pad: int) -> np.ndarray:
    """The comm square of every cell, ``uint8[n*n, n, n]`` (6 MB at n = 50): gathering a
    precomputed square is a memcpy, cheaper than rebuilding it each step. Read-only, shared."""
    ring = np.arange(n)
    ys, xs = np.divmod(np.arange(n * n), n)
    near_y = np.abs(ring[None, :] - ys[:, None]) <= comm_pad
    near_x = np.abs(ring[None, :] - xs[:, None]) <= comm_pad
    squares = (near_y[:, :, None] & near_x[:, None, :]).view(np.uint8)
    squares.flags.writeable = False
    return squares


class BatchedExplorationEnv:
    """B independent copies of the exploration task, stepped in lock-step.

    ``reset`` returns ``(obs uint8[B, N, 3, n, n], action_masks int8[B, N, 10])``;
    ``step(actions int[B, N])`` returns ``(obs, masks, rewards float32[B, N],
    terminated bool[B], truncated bool[B], info)``. With ``autoreset`` an env that finished is
    reset inside the same ``step``: the returned obs/masks are its new episode's first ones and
    ``info["final_state"]`` / ``info["final_coverage"]`` hold the finished episode's last state.
    Seeds: ``reset(seed=s)`` seeds env b with ``s + b`` (a list gives one seed per env).
    """

    def __init__(self, config: EnvConfig | None = None, num_envs: int = 1, seed: int | None = None,
                 autoreset: bool = True) -> None:
        self.config = config or EnvConfig()
        if num_envs <= 0:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        self.num_envs = B = num_envs
        self.autoreset = autoreset
        c = self.config
        n, N = c.grid_size, c.n_agents
        self.n, self.n_agents = n, N
        self.arena = np.zeros((B, n, n), dtype=np.uint8)
        self.maps = np.full((B, N, 3, n, n), UNKNOWN, dtype=np.uint8)
        self.positions = np.zeros((B, N, 2), dtype=np.int64)
        self.step_count = np.zeros(B, dtype=np.int64)
        self.free_total = np.ones(B, dtype=np.int64)
        self.known = np.zeros((B, N), dtype=np.int64)  # known cells in each M_co
        self.known_free = np.zeros((B, N), dtype=np.int64)
        self.prev_discovered = np.zeros((B, N), dtype=np.int64)
        self.d_since = np.zeros((B, N, N), dtype=np.int64)
        self.d_shared = np.zeros(B, dtype=np.int64)
        self.links = np.zeros((B, N, N), dtype=bool)
        self.reach = np.zeros((B, N, N), dtype=bool)
        self.action_masks = np.ones((B, N, N_ACTIONS), dtype=np.int8)
        self.needs_reset = np.ones(B, dtype=bool)
        self._rngs = [np.random.default_rng(None if seed is None else seed + b) for b in range(B)]
        # Index helpers for flat gathers/scatters into maps and arena.
        pad = c.detection_pad
        self._det_offsets = np.arange(-pad, pad + 1)
        self._env_index = np.arange(B)[:, None]
        self._agent_index = np.arange(N)[None, :]
        self._cells = n * n
        self._map_base = ((np.arange(B)[:, None] * N + np.arange(N)[None, :]) * 3) * self._cells  # [B, N]
        self._arena_base = np.arange(B)[:, None] * self._cells  # [B, 1]
        self._eye = np.eye(N, dtype=bool)
        self._ring = np.arange(n)
        # Lookup tables instead of np.clip (whose per-call overhead dominated at small B).
        self._margin = P = max(pad, 1)
        self._clamp = np.clip(np.arange(-P, n + P), 0, n - 1)
        self._in_range = (np.arange(-P, n + P) >= 0) & (np.arange(-P, n + P) < n)
        self._squares = comm_squares(n, c.comm_pad) if n <= 64 else None
        self._neighbours = np.array([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        self._last_info: dict[str, np.ndarray] = {}

    # -----------------------------------------------------------------------------------------
    # reset

    def reset(self, seed: int | Sequence[int] | None = None,
              arenas: Sequence[np.ndarray | None] | np.ndarray | None = None,
              starts: Sequence[Sequence[Start] | None] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Reset every env (new seeds if given; optional per-env arenas and starts)."""
        B = self.num_envs
        if seed is not None:
            seeds = [seed + b for b in range(B)] if np.isscalar(seed) else list(seed)
            if len(seeds) != B:
                raise ValueError(f"expected {B} seeds, got {len(seeds)}")
            self._rngs = [np.random.default_rng(int(s)) for s in seeds]
        for b in range(B):
            self.reset_env(b, arena=None if arenas is None else arenas[b],
                           starts=None if starts is None else starts[b])
        return self.maps, self.action_masks

    def reset_env(self, b: int, arena: np.ndarray | None = None, starts: Sequence[Start] | None = None,
                  seed: int | None = None) -> None:
        """Reset env b: validate or generate its arena and starts, place agents, first detection."""
        c = self.config
        if seed is not None:
            self._rngs[b] = np.random.default_rng(seed)
        rng = self._rngs[b]
        if arena is not None:
            grid = validate_arena(arena, c.grid_size, c.n_agents)
            if starts is not None:
                start_list = validate_starts(grid, starts, c.n_agents)
            else:
                free = np.flatnonzero(grid.ravel() == 0)
                chosen = rng.choice(free, size=c.n_agents, replace=False)
                start_list = [(int(f // self.n), int(f % self.n)) for f in chosen]
        else:
            if starts is not None:
                validate_starts(np.zeros((self.n, self.n), dtype=np.uint8), starts, c.n_agents)
            grid, start_list = generate_arena(rng, c, starts)
        self.arena[b] = grid
        self.positions[b] = np.asarray(start_list, dtype=np.int64)
        self.maps[b, :, :2] = UNKNOWN
        self.step_count[b] = 0
        self.free_total[b] = int((grid == 0).sum())
        self.known[b] = 0
        self.known_free[b] = 0
        self.prev_discovered[b] = 0
        self.d_since[b] = 0
        self.d_shared[b] = 0
        self.needs_reset[b] = False
        envs = np.array([b])
        self._detect(envs)  # the first detection is no step's discovery
        self._update_links(envs)
        self._update_transmission(envs)
        self._update_masks(envs)

    # -----------------------------------------------------------------------------------------
    # step

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
        c = self.config
        B, N = self.num_envs, self.n_agents
        actions = np.asarray(actions)
        if actions.shape != (B, N):
            raise ValueError(f"actions must have shape {(B, N)}, got {actions.shape}")
        if actions.dtype.kind not in "iu" or (actions < 0).any() or (actions >= N_ACTIONS).any():
            raise ValueError(f"actions must be integers in [0, {N_ACTIONS - 1}]")
        if self.needs_reset.any():
            raise RuntimeError("an episode has ended: call reset()")
        actions = actions.astype(np.int64)
        envs = np.arange(B)

        collided = self._move(actions)
        discovered, discovered_free = self._detect(envs)
        self._update_links(envs)
        comm = actions == COMM
        # M_sh (Alg. 5): agents of one network that take comm in the same step exchange.
        exchange = comm[:, :, None] & comm[:, None, :] & self.reach & ~self._eye
        comm_gain, n_unknown_before = self._merge(exchange)
        self._update_transmission(envs)
        self._update_masks(envs)
        self.step_count += 1

        rewards, terms = self._rewards(actions, collided, discovered, comm_gain, n_unknown_before,
                                       comm, exchange)
        coverage = self.known_free / self.free_total[:, None]
        team_coverage = coverage.max(axis=1)
        terminated = team_coverage >= c.coverage_target - 1e-12
        truncated = (self.step_count >= c.max_steps) & ~terminated
        info: dict[str, Any] = {
            "coverage": coverage,
            "team_coverage": team_coverage,
            "discovered": discovered,
            "discovered_free": discovered_free,
            "comm_gain": comm_gain,
            "network": self.reach.argmax(axis=-1),
            "collided": collided,
            "exchange": exchange,
            "actions": actions,
            "reward_terms": terms,
            "d_shared": self.d_shared.copy(),
            "step": self.step_count.copy(),
        }
        done = terminated | truncated
        if done.any():
            info["final_state"] = self.state()
            info["final_coverage"] = team_coverage.copy()
            info["final_steps"] = self.step_count.copy()
            if self.autoreset:
                for b in np.flatnonzero(done):
                    self.reset_env(int(b))
            else:
                self.needs_reset |= done
        self._last_info = info
        return self.maps, self.action_masks, rewards, terminated, truncated, info

    # -----------------------------------------------------------------------------------------
    # the rules

    def _move(self, actions: np.ndarray) -> np.ndarray:
        """Resolve all moves at once; returns ``collided bool[B, N]`` and updates positions."""
        n = self.n
        pos = self.positions
        is_move = actions < N_MOVES
        delta = ACTION_DELTAS[actions]
        target = pos + delta
        P, clamp, in_range = self._margin, self._clamp, self._in_range
        inside = in_range[target[..., 0] + P] & in_range[target[..., 1] + P]
        ty = clamp[target[..., 0] + P]
        tx = clamp[target[..., 1] + P]
        arena = self.arena.reshape(-1)
        base = self._arena_base
        blocked = arena[base + ty * n + tx] == OCCUPIED
        # Corner cut: a diagonal move fails if either orthogonal neighbour on the way is occupied.
        diagonal = (delta[..., 0] != 0) & (delta[..., 1] != 0)
        side_a = arena[base + ty * n + pos[..., 1]] == OCCUPIED  # (y+dy, x)
        side_b = arena[base + pos[..., 0] * n + tx] == OCCUPIED  # (y, x+dx)
        ok = is_move & inside & ~blocked & ~(diagonal & (side_a | side_b))
        # Agent-agent conflicts, to a fixed point: a move fails onto a cell another agent ends on
        # (it stays, or it moves there too) and when two agents swap.
        tcell = ty * n + tx
        pcell = pos[..., 0] * n + pos[..., 1]
        others = ~self._eye
        while True:
            end = np.where(ok, tcell, pcell)
            onto = ((tcell[:, :, None] == end[:, None, :]) & others).any(axis=-1)
            swap = ((tcell[:, :, None] == pcell[:, None, :]) & (pcell[:, :, None] == tcell[:, None, :])
                    & ok[:, None, :] & others).any(axis=-1)
            fail = ok & (onto | swap)
            if not fail.any():
                break
            ok &= ~fail
        self.positions = np.where(ok[..., None], target, pos)
        return is_move & ~ok

    def _detect(self, envs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reveal the detection window of every agent of ``envs`` into both of its maps."""
        n = self.n
        pos = self.positions[envs]
        off = self._det_offsets
        yy = pos[..., 0, None] + off  # [E, N, w]
        xx = pos[..., 1, None] + off
        P, clamp, in_range = self._margin, self._clamp, self._in_range
        valid = in_range[yy + P][..., :, None] & in_range[xx + P][..., None, :]
        cell = (clamp[yy + P] * n)[..., :, None] + clamp[xx + P][..., None, :]  # [E, N, w, w]
        truth = self.arena.reshape(-1)[self._arena_base[envs][..., None, None] + cell]
        flat = self.maps.reshape(-1)
        co_idx = (self._map_base[envs] + COLLABORATIVE * self._cells)[..., None, None] + cell
        new = (flat[co_idx] == UNKNOWN) & valid
        discovered = new.sum(axis=(-1, -2))
        discovered_free = (new & (truth == 0)).sum(axis=(-1, -2))
        flat[co_idx] = truth
        flat[co_idx - (COLLABORATIVE - SPECIFIC) * self._cells] = truth
        self.known[envs] += discovered
        self.known_free[envs] += discovered_free
        out = np.zeros((self.num_envs, self.n_agents), dtype=np.int64)
        out_free = np.zeros_like(out)
        out[envs] = discovered
        out_free[envs] = discovered_free
        return out, out_free

    def _update_links(self, envs: np.ndarray) -> None:
        pos = self.positions[envs]
        chebyshev = np.abs(pos[:, :, None, :] - pos[:, None, :, :]).max(axis=-1)
        links = (chebyshev <= self.config.comm_pad) & ~self._eye
        self.links[envs] = links
        self.reach[envs] = reachability(links)

    def _merge(self, exchange: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each agent with an exchange partner takes the union of its group's collaborative maps.

        Returns ``comm_gain`` (cells each M_co gained) and ``n_unknown`` (its unknown cells
        before the merge), both ``int[B, N]``.
        """
        B, N = self.num_envs, self.n_agents
        gain = np.zeros((B, N), dtype=np.int64)
        n_unknown = self._cells - self.known
        eb, ek = np.nonzero(exchange.any(axis=-1))
        if eb.size == 0:
            return gain, n_unknown
        group = exchange[eb, ek] | (self._agent_index == ek[:, None])  # [S, N] members incl. self
        co = self.maps[eb, :, COLLABORATIVE]  # [S, N, n, n] copy
        # Grid maps agree with the true arena, so the union rule reduces to an element-wise min
        # (free 0 and occupied 1 are both < unknown 2). Non-members count as unknown.
        union = np.where(group[:, :, None, None], co, UNKNOWN).min(axis=1)
        own = co[np.arange(eb.size), ek]
        gained = (own == UNKNOWN) & (union != UNKNOWN)
        g = gained.sum(axis=(-1, -2))
        g_free = (gained & (union == 0)).sum(axis=(-1, -2))
        self.maps[eb, ek, COLLABORATIVE] = union
        gain[eb, ek] = g
        self.known[eb, ek] += g
        self.known_free[eb, ek] += g_free
        self.d_shared += np.bincount(eb, weights=g, minlength=B).astype(np.int64)
        return gain, n_unknown

    def _update_transmission(self, envs: np.ndarray) -> None:
        E = len(envs)
        pos = self.positions[envs]
        cell = pos[..., 0] * self.n + pos[..., 1]  # [E, N]
        if self._squares is not None:  # gather precomputed squares: one memcpy per agent
            square = self._squares[cell]
        else:
            pad, r = self.config.comm_pad, self._ring
            rows = (np.abs(r - pos[..., 0, None]) <= pad).view(np.uint8)
            cols = (np.abs(r - pos[..., 1, None]) <= pad).view(np.uint8)
            square = rows[..., :, None] * cols[..., None, :]
        e, k, j = np.nonzero(self.links[envs])
        square[e, k, pos[e, j, 0], pos[e, j, 1]] = TM_LINKED_AGENT
        square[np.arange(E)[:, None], self._agent_index, pos[..., 0], pos[..., 1]] = TM_SELF
        self.maps[envs, :, TRANSMISSION] = square

    def _update_masks(self, envs: np.ndarray) -> None:
        if not self.config.use_action_mask:
            self.action_masks[envs] = 1
            return
        n = self.n
        pos = self.positions[envs]
        nb = pos[..., None, :] + self._neighbours  # [E, N, 9, 2] in (dy, dx) row-major order
        P, clamp, in_range = self._margin, self._clamp, self._in_range
        inside = in_range[nb[..., 0] + P] & in_range[nb[..., 1] + P]
        cell = clamp[nb[..., 0] + P] * n + clamp[nb[..., 1] + P]
        co_idx = (self._map_base[envs] + COLLABORATIVE * self._cells)[..., None] + cell
        occupied = (self.maps.reshape(-1)[co_idx] == OCCUPIED) | ~inside  # [E, N, 9]
        # neighbour index of (dy, dx) = (dy + 1) * 3 + (dx + 1)
        dy, dx = MOVES[:, 0], MOVES[:, 1]
        target = occupied[..., (dy + 1) * 3 + (dx + 1)]
        side_a = occupied[..., (dy + 1) * 3 + 1]  # (y+dy, x)
        side_b = occupied[..., 3 + (dx + 1)]  # (y, x+dx)
        diagonal = (dy != 0) & (dx != 0)
        blocked = target | (diagonal & (side_a | side_b))
        masks = np.ones((len(envs), self.n_agents, N_ACTIONS), dtype=np.int8)
        masks[..., :N_MOVES] = ~blocked
        self.action_masks[envs] = masks

    def _rewards(self, actions: np.ndarray, collided: np.ndarray, discovered: np.ndarray,
                 comm_gain: np.ndarray, n_unknown: np.ndarray, comm: np.ndarray,
                 exchange: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        c = self.config
        n, N = self.n, self.n_agents
        r_exp = discovered / c.e_max
        r_rep = np.where(actions == STAY, c.r_rep, 0.0)
        y, x = self.positions[..., 0], self.positions[..., 1]
        on_ring = (y == 0) | (x == 0) | (y == n - 1) | (x == n - 1)
        r_bou = np.where(on_ring, c.r_bou, 0.0)
        r_ndi = np.where(r_exp < c.r_exp, -c.r_ndi, 0.0)
        if c.study_case == 4:
            r_com = comm * comm_gain / c.e_max
            # d_kj: k's discoveries since it last exchanged with j, this step's included.
            self.d_since += discovered[:, :, None]
            same_network = self.reach & ~self._eye
            weighted = (comm[:, None, :] & same_network) * self.d_since
            p = weighted.sum(axis=-1) / (max(N - 1, 1) * n * n) + 0.8
            self.d_since[exchange] = 0
            total = r_exp + p * r_com + r_rep
        else:
            safe = np.maximum(n_unknown, 1)
            r_com = np.where(n_unknown > 0, comm * comm_gain / safe, 0.0)
            if c.study_case == 1:
                p = np.zeros_like(r_exp)
                total = r_exp + r_rep + r_bou + r_ndi
            elif c.study_case == 2:
                p = np.ones_like(r_exp)
                total = r_exp + r_com + r_rep + r_bou + r_ndi
            else:
                p = self.prev_discovered / c.e_max + 0.6
                total = r_exp + p * r_com + r_rep + r_bou + r_ndi
        self.prev_discovered = discovered.copy()
        rewards = np.where(collided, c.r_col, total).astype(np.float32)
        terms = {"r_exp": r_exp, "r_com": r_com, "p": p, "r_rep": r_rep, "r_bou": r_bou, "r_ndi": r_ndi}
        return rewards, terms

    # -----------------------------------------------------------------------------------------
    # views

    def state(self) -> np.ndarray:
        """Global state for the centralized critic, ``uint8[B, 3, n, n]``:

        0. team knowledge: the union of all collaborative maps (0 free / 1 occupied / 2 unknown);
        1. agent positions: k + 1 on agent k's cell, 0 elsewhere;
        2. how many agents' collaborative maps know the cell (0..N): what sharing could still add.
        """
        B, N, n = self.num_envs, self.n_agents, self.n
        co = self.maps[:, :, COLLABORATIVE]
        out = np.zeros((B, STATE_CHANNELS, n, n), dtype=np.uint8)
        out[:, 0] = co.min(axis=1)
        pos = self.positions
        out.reshape(B, STATE_CHANNELS, -1)[self._env_index, 1, pos[..., 0] * n + pos[..., 1]] = (
            np.arange(1, N + 1, dtype=np.uint8))
        out[:, 2] = (co != UNKNOWN).sum(axis=1, dtype=np.uint8)
        return out

    @property
    def coverage(self) -> np.ndarray:
        """Free-cell share known in each agent's collaborative map, ``float[B, N]``."""
        return self.known_free / self.free_total[:, None]

    @property
    def last_info(self) -> dict[str, Any]:
        return self._last_info
