"""Scan-matching localization, recorded and shown: the estimated pose beside the true one in the
rerun recording (a ghost arrow, the error line, pose error per robot) and in the app's scene."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from explore_viz.app.scene_run import estimate_segments
from explore_viz.app.snapshot import env_fields
from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.learn.policy import load_policy
from explore_viz.record import Recorder
from explore_viz.record.readback import read_recording
from explore_viz.robots import TurtleBotEnv

STEPS = 6


def _record(world: str, path) -> TurtleBotEnv:
    config = EnvConfig(max_steps=STEPS)
    env = TurtleBotEnv(world, config, setup=1, seed=0)
    policy = load_policy("frontier", config, seed=0)
    rec = Recorder(path)
    obs, infos = env.reset(seed=0)
    policy.reset()
    rec.log_reset(env, infos)
    while env.agents:
        actions = policy.act(obs)
        obs, rewards, terms, truncs, infos = env.step(actions)
        rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs, observations=obs)
    rec.close()
    return env


def test_a_recording_keeps_the_estimate_and_its_error(tmp_path):
    env = _record("paper-slam", tmp_path / "slam.rrd")
    rows = read_recording(tmp_path / "slam.rrd")
    assert "/arena/robots_estimated" in rows and "/arena/pose_error" in rows
    logged = np.asarray(rows["/metrics/pose_error"].latest_at(STEPS, "Scalars:scalars"), dtype=float).ravel()
    true, est = env.robot_poses, env.estimated_poses
    expected = [math.hypot(est[a][0] - true[a][0], est[a][1] - true[a][1]) for a in env.possible_agents]
    assert logged == pytest.approx(expected, abs=1e-5)  # float32 poses in the block
    assert all(v < 0.05 for v in expected)  # six steps of scan matching: centimetres off


def test_a_world_without_localization_records_no_estimate(tmp_path):
    _record("paper", tmp_path / "paper.rrd")
    rows = read_recording(tmp_path / "paper.rrd")
    assert "/arena/robots" in rows
    assert not any(k in rows for k in ("/arena/robots_estimated", "/arena/pose_error", "/metrics/pose_error"))


def test_the_app_snapshot_carries_the_estimate_only_where_robots_localize():
    slam = TurtleBotEnv("paper-slam", EnvConfig(max_steps=5), setup=1, seed=0)
    slam.reset(seed=0)
    fields = env_fields(slam, slam.possible_agents)
    assert fields["estimated_poses"] is not None and set(fields["estimated_poses"]) == set(slam.possible_agents)
    grid = ExplorationEnv(EnvConfig(max_steps=5))
    grid.reset(seed=0)
    assert env_fields(grid, grid.possible_agents)["estimated_poses"] is None


def test_estimate_segments_by_hand():
    """True pose (1, 2) facing +x, estimate 0.1 m to its right facing +y: the error line from
    (1, 2) to (1.1, 2), then a 0.3 m ghost heading from the estimate straight up to (1.1, 2.3)."""
    snap = SimpleNamespace(agents=["agent_0"], robot_poses={"agent_0": (1.0, 2.0, 0.0)},
                           estimated_poses={"agent_0": (1.1, 2.0, math.pi / 2)})
    seg = estimate_segments(snap)
    assert seg.shape == (2, 2, 3)
    assert np.allclose(seg[0], [[1.0, 2.0, 0.3], [1.1, 2.0, 0.3]])
    assert np.allclose(seg[1], [[1.1, 2.0, 0.3], [1.1, 2.3, 0.3]], atol=1e-6)
