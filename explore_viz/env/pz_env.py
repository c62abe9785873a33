"""The PettingZoo Parallel view of one exploration arena (a batched core with B = 1)."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from explore_viz.env.config import EnvConfig
from explore_viz.env.core import (COLLABORATIVE, SPECIFIC, TRANSMISSION, BatchedExplorationEnv, network_of,
                                  team_coverage_of)
from explore_viz.env.grid import N_ACTIONS, TM_FAILED_LINK, TM_SELF

AgentID = str


class ExplorationEnv(ParallelEnv):
    """Decentralized multi-agent exploration with communication as an action (docs/design.md).

    ``reset(seed, options={"arena": grid01, "starts": [(y, x), ...]})``; each observation is
    ``{"observation": uint8[3, n, n], "action_mask": int8[10]}`` with channels agent-specific,
    collaborative and transmission map. Every agent ends together: on termination (the best
    collaborative map knows ``coverage_target`` of the free cells) or truncation (``max_steps``).
    """

    metadata = {"render_modes": ["rgb_array"], "name": "explore_viz_v0", "is_parallelizable": True}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        self.config = config or EnvConfig()
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.possible_agents: list[AgentID] = self.config.agent_names
        self.agents: list[AgentID] = []
        self._index = {a: k for k, a in enumerate(self.possible_agents)}
        self.core = BatchedExplorationEnv(self.config, num_envs=1, autoreset=False)
        self._seeded = False
        self._done = True
        self.trajectories: dict[AgentID, list[tuple[int, int]]] = {}

    # spaces are cached so every call returns the same object (PettingZoo API test)
    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: AgentID) -> spaces.Space:
        n = self.config.grid_size
        # TM_FAILED_LINK (4) appears only when links can fail
        high = TM_FAILED_LINK if self.config.comm_loss > 0 else TM_SELF
        return spaces.Dict({
            "observation": spaces.Box(0, high, shape=(3, n, n), dtype=np.uint8),
            "action_mask": spaces.Box(0, 1, shape=(N_ACTIONS,), dtype=np.int8),
        })

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: AgentID) -> spaces.Space:
        return spaces.Discrete(N_ACTIONS)

    # -----------------------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        options = options or {}
        arena = options.get("arena")
        starts = options.get("starts")
        if seed is None and not self._seeded:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._seeded = True
        self.core.reset_env(0, arena=arena, starts=starts, seed=seed)
        self.agents = list(self.possible_agents)
        self._done = False
        self.trajectories = {a: [self.positions[a]] for a in self.agents}
        coverage = self.core.coverage[0].tolist()
        network = network_of(self.core.reach[0]).tolist()
        infos = {a: {"coverage": coverage[k], "discovered": 0, "comm_gain": 0, "network": network[k],
                     "collided": False, "action": None, "merged_with": [], "reward_terms": {}}
                 for k, a in enumerate(self.agents)}
        return self._observations(), infos

    def step(self, actions: dict[AgentID, int]):
        if self._done:
            raise RuntimeError("every agent is done: call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}")
        try:
            joint = np.array([[int(actions[a]) for a in self.possible_agents]], dtype=np.int64)
        except (TypeError, ValueError):
            raise ValueError("actions must be integers in [0, 9]") from None
        _, _, rewards, terminated, truncated, info = self.core.step(joint)
        for a, p in self.positions.items():
            self.trajectories[a].append(p)
        gain = info["comm_gain"][0]
        coverage = info["coverage"][0].tolist()
        discovered = info["discovered"][0].tolist()
        gain_l = gain.tolist()
        network = info["network"][0].tolist()
        collided = info["collided"][0].tolist()
        exchange = info["exchange"][0].tolist()
        rew = rewards[0].tolist()
        terms = {name: np.asarray(v)[0].tolist() for name, v in info["reward_terms"].items()}
        names = self.possible_agents
        infos = {}
        for k, a in enumerate(names):
            infos[a] = {
                "coverage": coverage[k], "discovered": discovered[k], "comm_gain": gain_l[k],
                "network": network[k], "collided": collided[k], "action": int(joint[0, k]),
                "merged_with": [names[j] for j, e in enumerate(exchange[k]) if e],
                "reward_terms": {t: v[k] for t, v in terms.items()},
            }
        term, trunc = bool(terminated[0]), bool(truncated[0])
        self._done = term or trunc
        obs = self._observations()
        out_rewards = {a: rew[k] for k, a in enumerate(names)}
        terminations = {a: term for a in names}
        truncations = {a: trunc for a in names}
        if self._done:
            self.agents = []
        return obs, out_rewards, terminations, truncations, infos

    def _observations(self) -> dict[AgentID, dict[str, np.ndarray]]:
        maps = self.core.maps[0].copy()
        masks = self.core.action_masks[0].copy()
        return {a: {"observation": maps[k], "action_mask": masks[k]}
                for k, a in enumerate(self.possible_agents)}

    # -----------------------------------------------------------------------------------------
    # views of the current state

    def state(self) -> np.ndarray:
        """Global state, ``uint8[3, n, n]``; see :meth:`BatchedExplorationEnv.state`."""
        return self.core.state()[0]

    @property
    def arena(self) -> np.ndarray:
        return self.core.arena[0]

    @property
    def positions(self) -> dict[AgentID, tuple[int, int]]:
        p = self.core.positions[0].tolist()
        return {a: (p[k][0], p[k][1]) for k, a in enumerate(self.possible_agents)}

    @property
    def step_count(self) -> int:
        return int(self.core.step_count[0])

    @property
    def links(self) -> np.ndarray:
        """Direct communication links now, ``bool[N, N]``."""
        return self.core.links[0]

    @property
    def failed_links(self) -> np.ndarray:
        """Links in range that failed this step (EnvConfig.comm_loss), ``bool[N, N]``."""
        return self.core.failed_links[0]

    @property
    def messages_in_flight(self) -> int:
        """Messages sent and not landed yet (EnvConfig.comm_latency), one per receiver and send step."""
        return int(np.count_nonzero(self.core.inflight_valid[0]))

    def in_flight_per_receiver(self) -> np.ndarray | None:
        """``int[N]``: messages in flight to each receiver (the env keeps one per receiver and send
        step, the union of its group's maps: no single sender), or None without latency."""
        if self.config.comm_latency == 0:
            return None
        return self.core.inflight_valid[0].sum(axis=0).astype(int)

    def messages_sent_now(self) -> int:
        """Messages the step just taken sent with latency L: they fill ring slot step_count mod L."""
        latency = self.config.comm_latency
        if latency == 0:
            return 0
        return int(np.count_nonzero(self.core.inflight_valid[0, self.step_count % latency]))

    honours_comm_knobs = True  # comm loss, latency and bandwidth act here (phases.communicate)

    # What only a world with robots has (ExplorationWorld): None in the grid world.
    robot_poses = None
    estimated_poses = None
    scans = None
    sim_time = None
    collided_robot = None

    @property
    def networks(self) -> dict[AgentID, int]:
        ids = network_of(self.core.reach[0]).tolist()
        return {a: ids[k] for k, a in enumerate(self.possible_agents)}

    @property
    def d_shared(self) -> int:
        return int(self.core.d_shared[0])

    @property
    def coverage(self) -> dict[AgentID, float]:
        cov = self.core.coverage[0].tolist()
        return {a: cov[k] for k, a in enumerate(self.possible_agents)}

    @property
    def team_coverage(self) -> float:
        return float(team_coverage_of(self.core.coverage[0]))

    @property
    def done(self) -> bool:
        return self._done

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the episode (see :meth:`BatchedExplorationEnv.state_dict`),
        plus the live agents and trajectories."""
        d = self.core.state_dict()
        d.update(agents=list(self.agents), done=self._done,
                 trajectories={a: list(t) for a, t in self.trajectories.items()})
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output on an env of the same config; both then step alike."""
        self.core.load_state_dict(d)
        self.agents = list(d["agents"])
        self._done = bool(d["done"])
        self._seeded = True
        self.trajectories = {a: [tuple(p) for p in t] for a, t in d["trajectories"].items()}

    def _map(self, agent: AgentID, channel: int) -> np.ndarray:
        view = self.core.maps[0, self._index[agent], channel].view()
        view.flags.writeable = False
        return view

    def agent_specific_map(self, agent: AgentID) -> np.ndarray:
        return self._map(agent, SPECIFIC)

    def collaborative_map(self, agent: AgentID) -> np.ndarray:
        return self._map(agent, COLLABORATIVE)

    def transmission_map(self, agent: AgentID) -> np.ndarray:
        return self._map(agent, TRANSMISSION)

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        from explore_viz.env.render import render_rgb

        return render_rgb(self.arena, self.core.maps[0], self.core.positions[0], self.links,
                          failed_links=self.failed_links)

    def close(self) -> None:
        pass
