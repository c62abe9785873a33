"""What a world offers the layers above it: the typed interface between the env and the app, the
recorder and the learners.

Both worlds implement all of it: the grid world (:class:`~explore_viz.env.ExplorationEnv`) and
the TurtleBot3 world (:class:`~explore_viz.robots.TurtleBotEnv`, a subclass). What only a world
with robots has (poses, laser scans, simulated time, contacts) is ``None`` in the grid world, so a
caller asks ``env.robot_poses is None`` instead of probing for attributes.

The app and the recorder are typed against :class:`ExplorationWorld`; a world of your own that
implements it (a subclass of ``ExplorationEnv`` does) can be served and recorded.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Protocol, runtime_checkable

import numpy as np

from explore_viz.env.config import EnvConfig

if TYPE_CHECKING:
    from explore_viz.env.core import BatchedExplorationEnv

Pose = tuple[float, float, float]  # x, y (metres), yaw (radians)


@runtime_checkable
class ExplorationWorld(Protocol):
    """One running episode of a world, as the app, the recorder and the learners see it."""

    config: EnvConfig
    possible_agents: list[str]
    agents: list[str]  # live agents (PettingZoo): empty once the episode ended
    trajectories: dict[str, list[tuple[int, int]]]  # cells visited, per agent, this episode

    # ----- the episode -----
    @property
    def core(self) -> BatchedExplorationEnv:
        """The batched core (one env) whose arrays hold the state; its rules are the grid world's."""
    @property
    def arena(self) -> np.ndarray:
        """Ground truth, ``uint8[n, n]`` (0 free, 1 occupied)."""
    @property
    def positions(self) -> dict[str, tuple[int, int]]:
        """Each agent's cell (y, x): the RL position (a robot's cell in the TurtleBot3 world)."""
    @property
    def step_count(self) -> int: ...
    @property
    def coverage(self) -> dict[str, float]:
        """Share of the free cells each agent's collaborative map knows."""
    @property
    def team_coverage(self) -> float: ...
    @property
    def d_shared(self) -> int:
        """Cells received from other agents this episode (the paper's D_shared)."""
    @property
    def done(self) -> bool: ...

    # ----- communication -----
    @property
    def links(self) -> np.ndarray:
        """Direct links now, ``bool[N, N]``."""
    @property
    def failed_links(self) -> np.ndarray:
        """Links in range that failed this step (``comm_loss``), ``bool[N, N]``; all False without loss."""
    @property
    def messages_in_flight(self) -> int:
        """Messages sent and not landed yet (``comm_latency``), one per receiver and send step."""
    def in_flight_per_receiver(self) -> np.ndarray | None:
        """``int[N]``: messages in flight to each receiver, or None without latency."""
    def messages_sent_now(self) -> int:
        """Messages the step just taken sent with latency (0 without)."""
    @property
    def honours_comm_knobs(self) -> bool:
        """Whether comm loss, latency and bandwidth act in this world (both shipped worlds: yes)."""

    # ----- maps -----
    def agent_specific_map(self, agent: str) -> np.ndarray: ...
    def collaborative_map(self, agent: str) -> np.ndarray: ...
    def transmission_map(self, agent: str) -> np.ndarray: ...

    # ----- robots (None in the grid world) -----
    @property
    def robot_poses(self) -> Mapping[str, Pose] | None:
        """True poses (ground truth)."""
    @property
    def estimated_poses(self) -> Mapping[str, Pose] | None:
        """The poses the robots believe (odometry, corrected by scan matching where it is on);
        None where they use the true pose."""
    @property
    def scans(self) -> Mapping[str, np.ndarray] | None:
        """The last laser scan per robot, ranges in metres."""
    @property
    def sim_time(self) -> float | None:
        """Simulated seconds since the reset."""
    @property
    def collided_robot(self) -> str | None:
        """The robot in contact this step, if any."""

    # ----- the PettingZoo API and a saved episode -----
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]: ...
    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]: ...
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, d: dict[str, Any]) -> None: ...


__all__ = ["ExplorationWorld", "Pose"]
