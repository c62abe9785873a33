"""An actor's clock: the episode step's phase and how many steps ago it last communicated.

Maps are exchanged only between linked agents that take comm *in the same step* (docs/design.md,
Alg. 5's M_sh), so communicating pays only when the agents agree on when. The env's observation
(the paper's) has no clock: a memoryless actor can only communicate at random and mostly alone.
The classical baselines communicate every 5th step of the episode, which every agent can count.
An architecture with ``memory_size > 0`` (``assigned_small``) also takes that count, as the phase
t mod COMM_PHASES, and the steps since its own last comm, kept by whoever runs the actor (the
trainer's rollouts, behaviour cloning, ``NetworkPolicy``): functions of the episode's step count and
the agent's own past actions, so the policy stays decentralized and the observation the paper's.
"""

from __future__ import annotations

import numpy as np

from explore_viz.env.grid import COMM
from explore_viz.learn.baselines import DEFAULT_COMM_EVERY

CLOCK_CAP = 7  # steps since the last comm are told apart up to 7 ("7 or more", also "never")
COMM_PHASES = DEFAULT_COMM_EVERY  # the baselines' comm period
MEMORY_SIZE = COMM_PHASES + CLOCK_CAP + 1  # two one-hots: t mod COMM_PHASES, steps since the last comm


def memory_size_of(phases: int = COMM_PHASES) -> int:
    """Width of a clock's features with ``phases`` comm phases."""
    return phases + CLOCK_CAP + 1


class CommClock:
    """The episode's step count and the steps since each agent's last comm action, for
    ``[num_envs, n_agents]`` agents. ``phases``: the period the step's phase is counted in (the
    baselines' comm period by default); independent of the team size and the arena."""

    def __init__(self, num_envs: int, n_agents: int, phases: int = COMM_PHASES) -> None:
        if phases < 1:
            raise ValueError(f"the comm clock needs phases >= 1, got {phases}")
        self.phases = int(phases)
        self.step = np.zeros((num_envs, n_agents), dtype=np.int64)
        self.since = np.full((num_envs, n_agents), CLOCK_CAP, dtype=np.int64)

    def reset(self, envs: np.ndarray | None = None) -> None:
        """A new episode in the given envs (all when None): step 0, no comm yet."""
        sel = slice(None) if envs is None else envs
        self.step[sel] = 0
        self.since[sel] = CLOCK_CAP

    def update(self, actions: np.ndarray) -> None:
        """After the step the agents took ``actions`` [num_envs, n_agents]."""
        self.step = self.step + 1
        self.since = np.where(np.asarray(actions) == COMM, 0, np.minimum(self.since + 1, CLOCK_CAP))

    def features(self) -> np.ndarray:
        """float32 [num_envs, n_agents, memory_size_of(phases)]: one-hot of step mod phases, then
        one-hot of the steps since the last comm."""
        out = np.zeros((*self.step.shape, memory_size_of(self.phases)), dtype=np.float32)
        np.put_along_axis(out, (self.step % self.phases)[..., None], 1.0, axis=-1)
        np.put_along_axis(out, (self.phases + self.since)[..., None], 1.0, axis=-1)
        return out
