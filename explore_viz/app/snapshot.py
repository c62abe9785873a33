"""What the view draws: a `Snapshot` of the session, copied under its lock, and the env it reads.

No viser here: the scene and panels take a Snapshot and never touch the env.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from explore_viz.app.runs import Run
from explore_viz.env import EnvConfig, metrics
from explore_viz.env.grid import network_ids
from explore_viz.env.interface import ExplorationWorld

WORLD_GRID = "grid"
WORLD_TURTLEBOT = "turtlebot"


SimEnv = ExplorationWorld  # the old name: what the app needs from an env (explore_viz.env.interface)


@dataclasses.dataclass
class Snapshot:
    """Everything the view draws, copied under the lock."""

    world: str
    config: EnvConfig  # the session's: grid size, cell size, study case, ranges, comm knobs
    agents: list[str]
    step: int
    done: bool
    arena: np.ndarray  # uint8 [n, n] 0/1
    arena_version: int
    step_version: int
    positions: np.ndarray  # int [N, 2] (y, x)
    starts: list[tuple[int, int]]
    maps: np.ndarray  # uint8 [N, 3, n, n] specific, collaborative, transmission
    links: np.ndarray  # bool [N, N]
    networks: np.ndarray  # int [N]
    merge_pairs: list[tuple[int, int]]  # agent index pairs that exchanged maps this step
    trajectories: list[np.ndarray]  # per agent int [T, 2]
    coverage: np.ndarray  # float [N] collaborative-map coverage of free cells
    team_coverage: float
    jaccard: float
    d_shared: int
    rewards: np.ndarray  # float [N] last step
    returns: np.ndarray  # float [N] since reset
    last_actions: list[str]
    history: dict[str, np.ndarray]
    playing: bool
    speed: float
    policy: str
    seed: int
    always_comm: bool
    forced: list[str]
    manual_actions: list[int]  # per agent, used when the policy is 'manual'
    edits: int
    robot_poses: dict[str, tuple[float, float, float]] | None
    pose_trails: list[np.ndarray] | None  # per agent float [T, 3] (x, y, yaw), TurtleBot3 world
    boxes: list[tuple[float, float, float, float, float]]  # (x, y, w, h, yaw), TurtleBot3 world
    scans: np.ndarray | None  # float32 [N, 360] laser ranges (m), TurtleBot3 world
    recording: bool  # steps are being recorded now
    record_path: str | None  # where the current or last recording goes (None: in memory)
    recorded: bool  # a current or finished recording can be exported
    run_name: str = "run"  # this run's label (compare / fork)
    estimated_poses: dict[str, tuple[float, float, float]] | None = None  # what robots that localize believe
    comm_actions: int = 0  # comm actions taken so far, all agents
    done_step: int | None = None  # the step this run finished at
    # compare: where its policy runs outside its training ("trained with comm_loss 0.2, running at 0")
    trained_note: str = ""
    # Communication that can fail (config.comm_loss / comm_latency / comm_bandwidth).
    failed_links: np.ndarray | None = None  # bool [N, N]: links in range that failed this step
    in_flight: np.ndarray | None = None  # int [N]: messages on their way to each receiver
    lost_links: int = 0  # failed links summed over this episode's steps
    late_sent: int = 0  # messages sent with latency this episode (landed or still in flight)
    others: list[Snapshot] = dataclasses.field(default_factory=list)  # runs 1.. (compare / fork)
    selected: int = 0  # the run whose agents the per-agent panels show
    world_choice: str = WORLD_GRID  # the World dropdown entry ("turtlebot:rooms"; see worlds)
    comm_knobs: bool = True  # the env honours comm_loss / latency / bandwidth (ExplorationWorld.honours_comm_knobs)

    @property
    def n(self) -> int:
        """Arena side in cells."""
        return self.config.grid_size

    @property
    def comm_knobs_set(self) -> bool:
        """A comm knob is off the paper's instant, lossless exchange."""
        c = self.config
        return bool(c.comm_loss or c.comm_latency or c.comm_bandwidth)

    @property
    def runs(self) -> list[Snapshot]:
        """Every run, this one (run 0) first."""
        return [self, *self.others]


def env_fields(env: ExplorationWorld, agents: list[str]) -> dict[str, Any]:
    """The Snapshot fields read from the env (copies), by name."""
    maps = np.stack([np.stack([env.agent_specific_map(a), env.collaborative_map(a),
                               env.transmission_map(a)]) for a in agents]).astype(np.uint8)
    links = np.asarray(env.links, dtype=bool)
    poses = env.robot_poses
    scans = env.scans
    return {
        "step": int(env.step_count),
        "arena": np.asarray(env.arena, dtype=np.uint8).copy(),
        "positions": np.array([env.positions[a] for a in agents], dtype=int),
        "maps": maps, "links": links, "networks": np.asarray(network_ids(links)),
        "trajectories": [np.array(env.trajectories[a], dtype=int).reshape(-1, 2) for a in agents],
        "team_coverage": float(env.team_coverage),
        "jaccard": float(metrics.mean_jaccard(maps[:, 0])), "d_shared": int(env.d_shared),
        "robot_poses": dict(poses) if poses is not None else None,
        "estimated_poses": None if env.estimated_poses is None else dict(env.estimated_poses),
        "scans": None if scans is None else np.stack([np.asarray(scans[a], dtype=np.float32) for a in agents]),
        "failed_links": failed_links_of(env), "in_flight": in_flight_of(env),
        "comm_knobs": bool(env.honours_comm_knobs),
    }


def run_fields(run: Run, agents: list[str]) -> dict[str, Any]:
    """The Snapshot fields of one run (its env's and its episode's, copies), by name."""
    ep = run.episode
    return {
        **env_fields(run.env, agents), "done": ep.done, "merge_pairs": list(ep.merge_pairs),
        "coverage": np.array([ep.history[a][-1] for a in agents]),
        "rewards": ep.rewards.copy(), "returns": ep.returns.copy(), "last_actions": list(ep.last_actions),
        "history": {k: np.asarray(v, dtype=np.float64) for k, v in ep.history.items()},
        "policy": run.policy_spec, "forced": sorted(run.forced), "run_name": run.name,
        "pose_trails": None if ep.pose_trails is None else
        [np.asarray(ep.pose_trails[a], dtype=np.float64) for a in agents],
        "comm_actions": ep.comm_actions, "done_step": ep.done_step, "lost_links": ep.lost_links,
        "late_sent": ep.late_sent,
    }


def failed_links_of(env: ExplorationWorld) -> np.ndarray:
    """bool [N, N] copy of the links that failed this step (all False without comm_loss)."""
    return np.asarray(env.failed_links, dtype=bool).copy()


def in_flight_of(env: ExplorationWorld) -> np.ndarray | None:
    """int [N]: messages in flight to each receiver, or None without latency."""
    return env.in_flight_per_receiver()
