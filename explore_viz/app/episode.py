"""What the app shows of the running episode besides the env: last rewards and actions, returns,
merges, the coverage history (plots) and the robot pose trails (TurtleBot3 world)."""

from __future__ import annotations


import numpy as np

from explore_viz.env.grid import ACTION_NAMES, COMM, UNKNOWN
from explore_viz.env.interface import ExplorationWorld


def collaborative_coverage(env: ExplorationWorld, agent: str) -> float:
    """Share of the free cells that `agent`'s collaborative map knows."""
    free = env.arena == 0
    known = env.collaborative_map(agent) != UNKNOWN
    return float((known & free).sum() / max(1, free.sum()))


def robot_poses(env: ExplorationWorld, agents: list[str]) -> dict[str, tuple[float, float, float]] | None:
    poses = env.robot_poses
    return None if poses is None else {a: tuple(map(float, poses[a])) for a in agents}


def messages_sent_now(env: ExplorationWorld) -> int:
    """Messages the step just taken sent with latency (see ExplorationWorld.messages_sent_now)."""
    return env.messages_sent_now()


class Episode:
    """Readouts of one episode, from its reset on; `record` adds one step."""

    def __init__(self, env: ExplorationWorld, agents: list[str]) -> None:
        self.agents = list(agents)
        n = len(agents)
        self.done = False
        self.done_step: int | None = None  # the step it finished at
        self.comm_actions = 0  # comm actions taken so far, all agents
        self.lost_links = 0  # links in range that failed, summed over the steps (comm_loss)
        self.late_sent = 0  # messages sent with latency (comm_latency), landed or not
        self.rewards = np.zeros(n)
        self.returns = np.zeros(n)
        self.last_actions = ["-"] * n
        self.merge_pairs: list[tuple[int, int]] = []
        self.history: dict[str, list[float]] = {"step": [0.0], "team": [float(env.team_coverage)],
                                                "d_shared": [float(env.d_shared)]}
        for a in agents:
            self.history[a] = [collaborative_coverage(env, a)]
        poses = robot_poses(env, agents)
        self.pose_trails = None if poses is None else {a: [p] for a, p in poses.items()}

    def record(self, env: ExplorationWorld, actions: dict[str, int], rewards: dict, terms: dict, truncs: dict,
               infos: dict) -> None:
        """The step just taken in `env` with `actions` and what env.step returned."""
        agents = self.agents
        self.rewards = np.array([float(rewards.get(a, 0.0)) for a in agents])
        self.returns += self.rewards
        taken = [int(infos.get(a, {}).get("action", actions[a])) for a in agents]
        self.last_actions = [ACTION_NAMES[k] for k in taken]
        self.comm_actions += sum(k == COMM for k in taken)
        idx = {a: i for i, a in enumerate(agents)}
        pairs = {tuple(sorted((idx[a], idx[b]))) for a in agents for b in infos.get(a, {}).get("merged_with", [])}
        self.merge_pairs = sorted(pairs)
        self._count_comm(env)
        self.done = all(terms.get(a, False) or truncs.get(a, False) for a in agents)
        if self.done and self.done_step is None:
            self.done_step = int(env.step_count)
        h = self.history
        h["step"].append(float(env.step_count))
        h["team"].append(float(env.team_coverage))
        h["d_shared"].append(float(env.d_shared))
        for a in agents:
            h[a].append(float(infos.get(a, {}).get("coverage", collaborative_coverage(env, a))))
        poses = robot_poses(env, agents)
        if poses is not None and self.pose_trails is not None:
            for a, p in poses.items():
                self.pose_trails[a].append(p)

    def _count_comm(self, env: ExplorationWorld) -> None:
        self.lost_links += int(np.count_nonzero(np.triu(np.asarray(env.failed_links), 1)))
        self.late_sent += env.messages_sent_now()
