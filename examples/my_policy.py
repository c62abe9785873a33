"""A policy in its own file: every agent walks to the nearest cell its collaborative map does not
know yet, and communicates every ``comm_every`` steps. Use it anywhere a policy is taken:

    explore-viz evaluate --policy examples/my_policy.py:NearestUnknown --policy frontier --episodes 20
    explore-viz serve --policy examples/my_policy.py:NearestUnknown --compare examples/my_policy.py:NearestUnknown,frontier

The contract: ``NearestUnknown(config)`` returns an object with ``reset(seed)`` (each episode) and
``act(observations) -> {agent: action}``; ``act_batch`` is optional.
"""

from __future__ import annotations

import numpy as np

from explore_viz.env import EnvConfig
from explore_viz.env.grid import COMM, MOVES, OCCUPIED, STAY, TM_SELF, UNKNOWN


def distance_to_unknown(known: np.ndarray) -> np.ndarray:
    """Steps (8-neighbour moves through cells not known occupied) from each cell to the nearest
    unknown one; inf where none can be reached."""
    passable = known != OCCUPIED
    dist = np.where(known == UNKNOWN, 0.0, np.inf)
    reached = known == UNKNOWN
    for step in range(1, known.size):
        grown = reached.copy()
        grown[1:] |= reached[:-1]
        grown[:-1] |= reached[1:]
        grown[:, 1:] |= grown[:, :-1].copy()
        grown[:, :-1] |= grown[:, 1:].copy()
        new = grown & passable & ~reached
        if not new.any():
            break
        dist[new] = step
        reached |= new
    return dist


class NearestUnknown:
    def __init__(self, config: EnvConfig, comm_every: int = 10) -> None:
        self.comm_every = comm_every
        self.rng = np.random.default_rng(0)
        self.steps = 0

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)  # ties broken at random, reproducibly per episode
        self.steps = 0

    def act(self, observations: dict[str, dict[str, np.ndarray]]) -> dict[str, int]:
        self.steps += 1
        actions = {}
        for agent, o in observations.items():
            mask = o["action_mask"]
            if self.steps % self.comm_every == 0 and mask[COMM]:
                actions[agent] = COMM
                continue
            collaborative, transmission = o["observation"][1], o["observation"][2]
            y, x = np.argwhere(transmission == TM_SELF)[0]
            dist = distance_to_unknown(collaborative)
            n = dist.shape[0]
            best, choice = np.inf, []
            for a, (dy, dx) in enumerate(MOVES):
                ty, tx = y + dy, x + dx
                if not mask[a] or not (0 <= ty < n and 0 <= tx < n):
                    continue
                if dist[ty, tx] < best:
                    best, choice = dist[ty, tx], [a]
                elif dist[ty, tx] == best:
                    choice.append(a)
            actions[agent] = int(self.rng.choice(choice)) if choice and np.isfinite(best) else STAY
        return actions
