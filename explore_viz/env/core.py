"""The batched exploration core: B arenas × N agents stepped together.

The step rules live once, in the compiled loops of :mod:`explore_viz.env.kernels`, applied to the
whole batch in the phases of :mod:`explore_viz.env.phases`; this class owns the arrays, arenas and
resets, hands the phases one bundle of its arrays (:mod:`explore_viz.env.batch_state`), and
:class:`~explore_viz.env.pz_env.ExplorationEnv` is a view over a core with B = 1.

State per env b:
- ``arena[b]`` true 0/1 grid; ``positions[b, k] = (y, x)``;
- ``maps[b, k]`` = the observation of agent k: channel 0 agent-specific, 1 collaborative,
  2 transmission map (uint8, reused in place: copy what you keep);
- counters kept incrementally so no step rescans whole maps: known cells and known free cells
  of each collaborative map, discoveries of the previous step (case 3), ``d_since[b, k, j]``
  = k's discoveries since it last exchanged maps with j (case 4), and D_shared;
- communication constraints (EnvConfig ``comm_*``): ``links[b]`` holds the links that work this
  step and ``failed_links[b]`` those in range that failed; messages in flight wait in
  ``inflight[b, slot, k]`` (a map of what receiver k gets, unknown elsewhere) while
  ``inflight_valid[b, slot, k]``; slot t mod L holds those sent at step t. Link failures are drawn
  from a stream of their own, seeded with the env's seed, so arenas and starts do not depend on them
  (``link_fails[b]``: this step's draw).

A step is :meth:`~BatchedExplorationEnv.move_and_detect` (the physical phase: a world with other
physics, the TurtleBot3 world, overrides it), then :meth:`~BatchedExplorationEnv.communicate` (the
phase every world shares: links, exchange, transmission maps, masks, rewards), then
:meth:`~BatchedExplorationEnv.finish_step`.
"""

from __future__ import annotations

import copy
from typing import Any, NamedTuple, Sequence

import numpy as np

from explore_viz.env.arena import Start, generate_arena, validate_arena, validate_starts
from explore_viz.env.config import EnvConfig
from explore_viz.env import phases
from explore_viz.env.batch_state import STATE_FIELDS, batch_state
from explore_viz.env.comm_kernels import count_known_or_in_flight
from explore_viz.env.metrics import reaches_target
from explore_viz.env.grid import N_ACTIONS, UNKNOWN, merge_maps

SPECIFIC, COLLABORATIVE, TRANSMISSION = 0, 1, 2
# reward_terms: each term as it enters the agent's reward (p is the case's weight on r_com).
REWARD_TERMS = ("r_exp", "r_com", "p", "r_rep", "r_bou", "r_ndi", "r_col")
STATE_CHANNELS = 3
COMM_STREAM = 0x636F6D6D  # second entropy word of the link-failure RNG ("comm")
# The arrays that make up the state of an episode (state_dict), besides the RNG states.
STATE_ARRAYS = ("arena", "maps", "positions", "step_count", "free_total", "known", "known_free", "prev_discovered",
                "d_since", "d_shared", "links", "failed_links", "reach", "action_masks", "needs_reset", "inflight",
                "inflight_valid")


class StepArrays(NamedTuple):
    """One step's outputs, a row per env: the phases write them in full every step (through the
    bundle), and the step hands out copies."""

    actions: np.ndarray  # int64[B, N], this step's
    old_positions: np.ndarray  # int64[B, N, 2], before the move
    collided: np.ndarray  # bool[B, N]: failed moves (and, with robots, contacts)
    discovered: np.ndarray  # int64[B, N]: cells new to the collaborative map by detection
    discovered_free: np.ndarray  # int64[B, N]: of those, the free ones
    comm_gain: np.ndarray  # int64[B, N]: cells new to the collaborative map by exchange
    n_unknown: np.ndarray  # int64[B, N]: cells unknown before the exchange
    exchange: np.ndarray  # bool[B, N, N]: who exchanged maps with whom
    rewards: np.ndarray  # float32[B, N]
    terms: np.ndarray  # float64[len(REWARD_TERMS), B, N]

    @classmethod
    def zeros(cls, B: int, N: int) -> "StepArrays":
        i64 = np.int64
        return cls(np.zeros((B, N), i64), np.zeros((B, N, 2), i64), np.zeros((B, N), bool),
                   np.zeros((B, N), i64), np.zeros((B, N), i64), np.zeros((B, N), i64), np.zeros((B, N), i64),
                   np.zeros((B, N, N), bool), np.zeros((B, N), np.float32),
                   np.zeros((len(REWARD_TERMS), B, N), np.float64))


def coverage_of(known_free: np.ndarray, free_total: np.ndarray | int) -> np.ndarray:
    """Free-cell share known in each collaborative map: known free cells ``[..., N]`` over the
    arena's free cells (``[...]`` or one count)."""
    return known_free / np.asarray(free_total)[..., None]


def team_coverage_of(coverage: np.ndarray) -> np.ndarray:
    """Team coverage from per-agent coverage ``[..., N]``: the best collaborative map's."""
    return coverage.max(axis=-1)


def network_of(reach: np.ndarray) -> np.ndarray:
    """Each agent's network id from the reachability ``[..., N, N]``: its lowest-index member."""
    return reach.argmax(axis=-1)


class BatchedExplorationEnv:
    """B independent copies of the exploration task, stepped in lock-step.

    ``reset`` returns ``(obs uint8[B, N, 3, n, n], action_masks int8[B, N, 10])``;
    ``step(actions int[B, N])`` returns ``(obs, masks, rewards float32[B, N],
    terminated bool[B], truncated bool[B], info)``. With ``autoreset`` an env that finished is
    reset inside the same ``step``: the returned obs/masks are its new episode's first ones and
    ``info["final_state"]`` / ``info["final_coverage"]`` hold the finished episode's last state.
    Seeds: ``reset(seed=s)`` seeds env b with ``s + b`` (a list gives one seed per env).
    """

    # Whether a step redraws the transmission maps whole (agents may move further than a cell).
    full_transmission = False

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
        self.failed_links = np.zeros((B, N, N), dtype=bool)
        self.reach = np.zeros((B, N, N), dtype=bool)
        self.action_masks = np.ones((B, N, N_ACTIONS), dtype=np.int8)
        self.needs_reset = np.ones(B, dtype=bool)
        # Ring of L slots with latency L; one scratch slot for bandwidth alone; none otherwise.
        slots = c.comm_latency if c.comm_latency > 0 else (1 if c.comm_bandwidth > 0 else 0)
        self.inflight = np.full((B, slots, N, n, n), UNKNOWN, dtype=np.uint8)
        self.inflight_valid = np.zeros((B, slots, N), dtype=bool)
        self.link_fails = np.zeros((B, N, N), dtype=bool)
        self.step_arrays = StepArrays.zeros(B, N)
        # The arrays above are never rebound (loading a state copies into them): the bundle holds them.
        self.batch = batch_state({**{name: getattr(self, name) for name in STATE_FIELDS},
                                  **self.step_arrays._asdict()}, self.rules())
        self._pair_index = np.triu_indices(N, 1)
        self._rngs: list[np.random.Generator] = [None] * B  # type: ignore[list-item]
        self._comm_rngs: list[np.random.Generator] = [None] * B  # type: ignore[list-item]
        for b in range(B):
            self._seed_env(b, None if seed is None else seed + b)
        self._env_index = np.arange(B)[:, None]
        self._last_info: dict[str, np.ndarray] = {}

    def rules(self) -> dict[str, Any]:
        """The rules' constants the phases read (batch_state.RULE_FIELDS), from the config."""
        c = self.config
        return {"detection_pad": c.detection_pad, "comm_pad": c.comm_pad, "study_case": c.study_case,
                "e_max": c.e_max, "r_rep": c.r_rep, "r_bou": c.r_bou, "r_col": c.r_col, "r_ndi": c.r_ndi,
                "r_exp": c.r_exp, "use_action_mask": c.use_action_mask, "comm_latency": c.comm_latency,
                "comm_bandwidth": c.comm_bandwidth, "lossy": c.comm_loss > 0,
                "full_transmission": self.full_transmission}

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
            for b, s in enumerate(seeds):
                self._seed_env(b, int(s))
        for b in range(B):
            self.reset_env(b, arena=None if arenas is None else arenas[b],
                           starts=None if starts is None else starts[b])
        return self.maps, self.action_masks

    def reset_env(self, b: int, arena: np.ndarray | None = None, starts: Sequence[Start] | None = None,
                  seed: int | None = None) -> None:
        """Reset env b: validate or generate its arena and starts, place agents, first detection."""
        c = self.config
        if seed is not None:
            self._seed_env(b, seed)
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
        self.place(b, grid, start_list)
        # The first detection is no step's discovery; it only seeds the known-cell counters.
        phases.reset_env_maps(self.batch, b)

    def place(self, b: int, grid: np.ndarray, starts: Sequence[Start]) -> None:
        """Env b's new episode before its first detection: its arena and agents, blank maps,
        counters at zero, no message in flight, no failed link."""
        self.arena[b] = grid
        self.positions[b] = np.asarray(starts, dtype=np.int64)
        self.maps[b, :, :2] = UNKNOWN
        self.step_count[b] = 0
        self.free_total[b] = int((grid == 0).sum())
        self.known[b] = 0
        self.known_free[b] = 0
        self.prev_discovered[b] = 0
        self.d_since[b] = 0
        self.d_shared[b] = 0
        self.needs_reset[b] = False
        self.inflight_valid[b] = False  # messages of the last episode never land
        self.failed_links[b] = False  # a reset is no step: no link fails

    def draw_first_views(self, b: int) -> None:
        """Env b's links, transmission maps and masks after its first detection (a world that
        detects otherwise calls this after its own)."""
        phases.first_views(self.batch, b)

    # -----------------------------------------------------------------------------------------
    # step

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                 np.ndarray, dict[str, Any]]:
        B, N = self.num_envs, self.n_agents
        actions = np.asarray(actions)
        if actions.shape != (B, N):
            raise ValueError(f"actions must have shape {(B, N)}, got {actions.shape}")
        if actions.dtype.kind not in "iu" or actions.min() < 0 or actions.max() >= N_ACTIONS:
            raise ValueError(f"actions must be integers in [0, {N_ACTIONS - 1}]")
        if self.needs_reset.any():
            raise RuntimeError("an episode has ended: call reset()")
        actions = actions.astype(np.int64)
        self.step_arrays.actions[:] = actions
        self.draw_link_failures()
        self.move_and_detect()
        self.communicate()
        return self.finish_step(actions)

    def move_and_detect(self) -> None:
        """The physical phase of every env: the grid world's moves and detection
        (:func:`phases.move_and_detect`). A world with other physics overrides this phase only,
        writing its moves, ``step_arrays.collided`` / ``discovered`` / ``discovered_free`` and its
        detection into the maps and the known-cell counters."""
        phases.move_and_detect(self.batch)

    def communicate(self) -> None:
        """The phase of a step every world shares (:func:`phases.communicate`), for every env,
        after their moves and detection: links with failures, the exchange of maps, D_shared,
        transmission maps, masks, rewards."""
        phases.communicate(self.batch)

    def draw_link_failures(self) -> None:
        """This step's link failures of every env, ``link_fails`` (``comm_loss``; each env's own
        stream, drawn only when links can fail)."""
        c = self.config
        if c.comm_loss <= 0:
            return
        iu, ju = self._pair_index
        for b in range(self.num_envs):
            fails = self._comm_rngs[b].random(len(iu)) < c.comm_loss
            self.link_fails[b, iu, ju] = fails
            self.link_fails[b, ju, iu] = fails

    def stopped(self) -> np.ndarray | None:
        """Which envs a world ends this step besides the coverage target (``bool[B]``), or None."""
        return None

    def finish_step(self, actions: np.ndarray,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """The end of every core's step: count the step, coverage, termination (the coverage
        target, or :meth:`stopped`), truncation, the info dict (copies of ``step_arrays``), and
        the autoreset of finished envs. Returns what ``step`` returns."""
        c = self.config
        out = self.step_arrays
        rewards, terms = out.rewards.copy(), out.terms.copy()
        self.step_count += 1
        coverage = coverage_of(self.known_free, self.free_total)
        team_coverage = team_coverage_of(coverage)
        # Checked after each step: a first detection that already reaches the target ends the
        # episode after step 1.
        terminated = reaches_target(team_coverage, c.coverage_target)
        stop = self.stopped()
        if stop is not None:
            terminated = terminated | stop
        truncated = (self.step_count >= c.max_steps) & ~terminated
        info: dict[str, Any] = {
            "coverage": coverage,
            "team_coverage": team_coverage,
            "discovered": out.discovered.copy(),
            "discovered_free": out.discovered_free.copy(),
            "comm_gain": out.comm_gain.copy(),
            "network": network_of(self.reach),
            "collided": out.collided.copy(),
            "exchange": out.exchange.copy(),
            "actions": actions,
            "reward_terms": dict(zip(REWARD_TERMS, terms)),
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

    def _seed_env(self, b: int, seed: int | None) -> None:
        self._rngs[b] = np.random.default_rng(seed)
        self._comm_rngs[b] = np.random.default_rng(None if seed is None else [seed, COMM_STREAM])

    # -----------------------------------------------------------------------------------------
    # views

    def state(self) -> np.ndarray:
        """Global state for the centralized critic, ``uint8[B, 3, n, n]``:

        0. team knowledge: the union of all collaborative maps (0 free / 1 occupied / 2 unknown);
        1. agent positions: k + 1 on agent k's cell, 0 elsewhere;
        2. how many agents' collaborative maps know the cell (0..N): what sharing could still add;
           with comm_latency a cell in flight to an agent counts as known to it (it will land
           without more sharing).
        """
        B, N, n = self.num_envs, self.n_agents, self.n
        co = self.maps[:, :, COLLABORATIVE]
        out = np.zeros((B, STATE_CHANNELS, n, n), dtype=np.uint8)
        out[:, 0] = merge_maps(co, axis=1)
        pos = self.positions
        out.reshape(B, STATE_CHANNELS, -1)[self._env_index, 1, pos[..., 0] * n + pos[..., 1]] = (
            np.arange(1, N + 1, dtype=np.uint8))
        if self.inflight_valid.any():
            count_known_or_in_flight(self.maps, self.inflight, self.inflight_valid, out[:, 2])
        else:
            out[:, 2] = (co != UNKNOWN).sum(axis=1, dtype=np.uint8)
        return out

    # -----------------------------------------------------------------------------------------
    # state copy

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue every episode, as plain arrays and values: maps,
        positions, links, messages in flight, step counts, reward bookkeeping, RNG states."""
        d: dict[str, Any] = {name: getattr(self, name).copy() for name in STATE_ARRAYS}
        d["config"] = self.config.to_dict()
        d["rng"] = [copy.deepcopy(r.bit_generator.state) for r in self._rngs]
        d["comm_rng"] = [copy.deepcopy(r.bit_generator.state) for r in self._comm_rngs]
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (of an env with the same config and batch size)."""
        if d.get("config") != self.config.to_dict():
            raise ValueError("state_dict: it was taken from an env with another EnvConfig")
        for name in STATE_ARRAYS:
            arr = np.asarray(d[name])
            if arr.shape != getattr(self, name).shape:
                raise ValueError(f"state_dict: {name} has shape {arr.shape}, expected {getattr(self, name).shape}")
        for name in STATE_ARRAYS:
            np.copyto(getattr(self, name), d[name])  # in place: views handed out stay valid
        for rngs, states in ((self._rngs, d["rng"]), (self._comm_rngs, d["comm_rng"])):
            for b, state in enumerate(states):
                rngs[b] = np.random.default_rng()
                rngs[b].bit_generator.state = copy.deepcopy(state)
        self._last_info = {}

    @property
    def coverage(self) -> np.ndarray:
        """Free-cell share known in each agent's collaborative map, ``float[B, N]``."""
        return coverage_of(self.known_free, self.free_total)

    @property
    def last_info(self) -> dict[str, Any]:
        return self._last_info
