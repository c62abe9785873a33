"""The typed env interface (explore_viz.env.interface): both worlds implement all of it, the app
and the recorder use it without probing, and the TurtleBot3 world's step is the grid world's
communication phase, so the comm knobs act there too."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.env.grid import COMM
from explore_viz.env.interface import ExplorationWorld
from explore_viz.robots import TurtleBotEnv

PACKAGE = Path(__file__).resolve().parents[1] / "explore_viz"
MEMBERS = [name for name in dir(ExplorationWorld) if not name.startswith("_")]


def _worlds(config: EnvConfig) -> list[ExplorationWorld]:
    return [ExplorationEnv(config), TurtleBotEnv("paper", config, setup=1, seed=0)]


def test_both_worlds_implement_every_member():
    for env in _worlds(EnvConfig(max_steps=5)):
        assert isinstance(env, ExplorationWorld)
        env.reset(seed=0)
        for name in MEMBERS:
            getattr(env, name)  # every property answers (None where the world has no robots)
        n = env.config.n_agents
        assert env.failed_links.shape == (n, n) and not env.failed_links.any()
        assert env.messages_in_flight == 0 and env.messages_sent_now() == 0
        assert env.in_flight_per_receiver() is None  # no latency
        assert env.honours_comm_knobs


def test_the_grid_world_has_no_robots_and_the_turtlebot_world_has():
    grid, robots = _worlds(EnvConfig(max_steps=5))
    for env in (grid, robots):
        env.reset(seed=0)
    assert grid.robot_poses is None and grid.scans is None and grid.sim_time is None
    assert grid.estimated_poses is None and grid.collided_robot is None
    assert set(robots.robot_poses) == set(robots.possible_agents) and robots.sim_time == 0.0
    assert robots.estimated_poses is None  # the paper world uses the true pose


def test_app_and_recorder_do_not_probe_the_env():
    """app/ and record/ read the env through ExplorationWorld, never getattr(env, ...)."""
    probe = re.compile(r"getattr\(\s*(getattr\()?\s*(self\.)?(env|core|world)\b")
    hits = [f"{p.relative_to(PACKAGE)}:{i}" for folder in ("app", "record") for p in (PACKAGE / folder).glob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1) if probe.search(line)]
    assert hits == []


CLOSE = [(2, 2), (2, 5), (5, 2), (5, 5)]  # free cells of the paper world, within r_c (10 cells) of each other


def _all_comm(env: TurtleBotEnv, steps: int) -> list[int]:
    """Every robot takes comm (no robot moves) for `steps` steps; D_shared after each."""
    env.reset(seed=0, options={"starts": CLOSE})
    out = []
    for _ in range(steps):
        env.step({a: COMM for a in env.possible_agents})
        out.append(env.d_shared)
    return out


def _in_range_pairs(env: TurtleBotEnv) -> int:
    """Pairs within r_c (Chebyshev distance <= comm_pad cells), from the positions alone."""
    p = np.array([env.positions[a] for a in env.possible_agents])
    d = np.abs(p[:, None, :] - p[None, :, :]).max(axis=2)
    return int(np.triu(d <= env.config.comm_pad, 1).sum())


def test_turtlebot_world_merges_without_loss_and_never_with_loss_one():
    """Four robots started within r_c of each other: with every robot
    taking comm, step 1 merges their maps (D_shared > 0); with comm_loss 1 every link in range
    fails, so nothing is ever shared and each step's failed links are exactly the pairs in range."""
    plain = TurtleBotEnv("paper", EnvConfig(max_steps=10), setup=1, seed=0)
    assert _all_comm(plain, 3)[0] > 0
    lossy = TurtleBotEnv("paper", EnvConfig(max_steps=10, comm_loss=1.0), setup=1, seed=0)
    lossy.reset(seed=0, options={"starts": CLOSE})
    for _ in range(3):
        lossy.step({a: COMM for a in lossy.possible_agents})
        assert lossy.d_shared == 0
        assert not np.triu(lossy.links, 1).any()
        assert np.triu(lossy.failed_links, 1).sum() == _in_range_pairs(lossy) > 0


def test_turtlebot_world_delays_messages_by_the_latency():
    """comm_latency 2: the maps sent at step 1 land at step 3, not before."""
    late = TurtleBotEnv("paper", EnvConfig(max_steps=10, comm_latency=2), setup=1, seed=0)
    shared = _all_comm(late, 3)
    assert shared[0] == 0 and shared[1] == 0 and shared[2] > 0
    assert late.messages_in_flight > 0 and late.in_flight_per_receiver() is not None


@pytest.mark.parametrize("loss", [0.3])
def test_turtlebot_link_failures_repeat_with_the_seed(loss):
    """The link-failure stream is the env's own, seeded at reset: the same seed, the same failures."""
    runs = []
    for _ in range(2):
        env = TurtleBotEnv("paper", EnvConfig(max_steps=10, comm_loss=loss), setup=1, seed=0)
        env.reset(seed=5, options={"starts": CLOSE})
        failures = []
        for _ in range(4):
            env.step({a: COMM for a in env.possible_agents})
            failures.append(env.failed_links.copy())
        runs.append(np.stack(failures))
    assert np.array_equal(runs[0], runs[1])
