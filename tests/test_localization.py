"""Scan-matching localization (issue 31): a corridor where a known odometry offset is
corrected, a featureless room where matching cannot help, and the option off changing nothing."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from explore_viz.env.config import EnvConfig
from explore_viz.errors import UserError
from explore_viz.robots.env import SimConfig, TurtleBotEnv
from explore_viz.robots.laser import Laser, LaserConfig
from explore_viz.robots.localization import Localizer, ScanMatchConfig
from explore_viz.robots.world import Box, World, load_world, world_from_dict


def corridor() -> World:
    """A 5 m arena holding a corridor 1 m wide along x (y in [2, 3]), closed at x = 4 by a box:
    from (1.5, 2.5) the laser sees both side walls and both ends."""
    return World("corridor", [Box(2.5, 1.0, 5.0, 2.0), Box(2.5, 4.0, 5.0, 2.0), Box(4.5, 2.5, 1.0, 1.0)],
                 5.0, 0.5, {})


def localizer_for(world: World, laser: LaserConfig, n: int = 1) -> Localizer:
    return Localizer(ScanMatchConfig(), n, world.size, laser.beam_angles, laser.mount_x, laser.range_min,
                     0.105, 0.06)


def test_corridor_offset_is_corrected_in_a_few_scans() -> None:
    world, cfg = corridor(), LaserConfig()
    laser = Laser(cfg, world.segments(), 0.105, np.random.default_rng(0))
    truth = np.array([[1.5, 2.5, 0.3]])
    loc = localizer_for(world, cfg)
    loc.reset(truth)
    loc.add_scans(np.array([0]), laser.scan(truth))  # the map, drawn from the true pose
    # Odometry says the robot moved 0.2 m further and turned 5 degrees more than it did.
    loc.predict((np.array([0.2]), np.array([math.radians(5.0)]), np.array([True])))
    assert math.dist(loc.poses[0, :2], truth[0, :2]) == pytest.approx(0.2, abs=0.01)
    for _ in range(3):
        loc.correct(laser.scan(truth))  # a fresh scan each time (fresh range noise)
        loc.moved[:] = True
    err = loc.poses[0] - truth[0]
    assert math.hypot(err[0], err[1]) < 0.02
    assert abs(math.degrees(err[2])) < 0.5
    assert loc.matcher.matched[0] == 3 and loc.matcher.unmatched[0] == 0


def featureless_room() -> dict:
    """25 m of empty floor: robots near the middle, 4.5 m apart, see nothing within 3.5 m."""
    starts = [[10.25, 10.25], [14.75, 10.25], [10.25, 14.75], [14.75, 14.75]]
    return {"name": "featureless", "size": 25.0, "cell_size": 0.5, "boxes": [],
            "setups": {"1": starts},
            "realism": {"odometry_noise": [0.05, 0.05], "localization": "scan_matching"}}


def test_featureless_room_keeps_the_odometry() -> None:
    env = TurtleBotEnv(world_from_dict(featureless_room()), EnvConfig(max_steps=50), setup=1, seed=0)
    env.reset(seed=0)
    for action in (2, 2, 0):  # right, right, up: 1.5 m of driving and a turn
        env.step({a: action for a in env.possible_agents})
    core = env.core
    assert np.isinf(np.stack(list(env.scans.values()))).all()  # nothing to match against
    # The estimate is the dead reckoning, bit for bit: no correction, no divergence.
    assert np.array_equal(core.mapping_poses(), core.odometry.poses)
    assert core.localizer.matcher.matched.sum() == 0 and core.localizer.matcher.unmatched.sum() > 0
    drift = [math.dist(env.mapping_poses[a][:2], env.robot_poses[a][:2]) for a in env.possible_agents]
    assert 0 < max(drift) < 0.5  # sigma 0.05 * sqrt(1.5 m) = 6 cm
    errors = env.pose_errors
    assert all(e["position_m"] == pytest.approx(e["odometry_position_m"]) for e in errors.values())
    # Controller and RL cells go by the estimate: each robot's cell is the one its estimate is in.
    for k, a in enumerate(env.possible_agents):
        x, y = env.mapping_poses[a][:2]
        assert tuple(core.positions[0][k]) == (int(y // 0.5), int(x // 0.5))


def test_scan_matching_on_the_paper_world_tracks_the_truth() -> None:
    """paper-slam, frontier, a few steps: the estimate stays within a few cm of the truth while
    the dead reckoning beside it drifts further."""
    env = TurtleBotEnv("paper-slam", EnvConfig(max_steps=50), setup=1, seed=0)
    from explore_viz.learn.policy import load_policy

    policy = load_policy("frontier", env.config, seed=0)
    obs, _ = env.reset(seed=0)
    policy.reset()
    for _ in range(6):
        obs, *_ = env.step(policy.act(obs))
    errors = env.pose_errors
    assert max(e["position_m"] for e in errors.values()) < 0.05
    assert max(e["heading_deg"] for e in errors.values()) < 2.0
    est = np.mean([e["position_m"] for e in errors.values()])
    odo = np.mean([e["odometry_position_m"] for e in errors.values()])
    assert est < odo


def _digest(world: str, steps: int, sim: SimConfig | None = None) -> str:
    from explore_viz.learn.policy import load_policy

    env = TurtleBotEnv(world, EnvConfig(max_steps=100), setup=1, seed=3, sim=sim)
    policy = load_policy("frontier", env.config, seed=3)
    obs, _ = env.reset(seed=3)
    policy.reset()
    h = hashlib.sha256()
    for _ in range(steps):
        obs, rewards, *_ = env.step(policy.act(obs))
        for a in env.possible_agents:
            h.update(np.asarray(env.robot_poses[a]).tobytes())
            h.update(np.asarray(env.mapping_poses[a]).tobytes())
            h.update(env.scans[a].tobytes())
            h.update(env.fine_occupancy(a).tobytes())
            h.update(env.collaborative_map(a).tobytes())
            h.update(np.float64(rewards[a]).tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("world, expected", [("paper", "6a46bec3ca6932e9"), ("paper-noisy", "4fe2db86db02d568")])
def test_option_off_is_bit_identical_to_before(world: str, expected: str) -> None:
    # Digests of 4 frontier steps taken with the code before localization existed (commit
    # 017d684): poses, believed poses, scans, fine maps, collaborative maps and rewards.
    assert _digest(world, 4) == expected


def test_scan_matching_run_is_bit_identical_to_before_the_speed_work() -> None:
    # Digest of 4 frontier steps on paper-slam (odometry noise + scan matching) taken at commit
    # 3f71949, before the per-tick odometry and the matcher were made cheaper; a change meant to
    # alter the estimates must say so and update it. Without the odometry prior's gate (gate=0)
    # the matcher is still that one; with it (the default since session 35) the estimates differ.
    ungated = SimConfig(scan_match=ScanMatchConfig(gate=0.0))
    assert _digest("paper-slam", 4, ungated) == "b6195d6d0a35e8df"
    assert _digest("paper-slam", 4) == "e359f3c5ef27d0f6"


def test_realism_localization_is_checked() -> None:
    d = featureless_room()
    assert world_from_dict(d).realism["localization"] == "scan_matching"
    with pytest.raises(UserError, match="localization"):
        world_from_dict({**d, "realism": {"localization": "amcl"}})
    assert load_world("paper-slam").realism == {"odometry_noise": [0.02, 0.02], "localization": "scan_matching"}
    assert SimConfig().with_realism(load_world("paper-slam").realism).localization == "scan_matching"
    with pytest.raises(ValueError, match="localization"):
        SimConfig(localization="amcl")


def test_driving_along_a_long_wall_the_estimate_does_not_stick() -> None:
    """A 25 m room, a robot driving 6 m along its bottom wall 2 m away with exact odometry: the
    wall constrains only the distance to it and the heading; the direction along it must stay at
    odometry. (The matcher once let the mapped wall's end, where the laser's range left off,
    pull each newly seen stretch back: the estimate lagged, 2.7 cm after these 6 m, and the lag
    grew over a run.)"""
    world = World("hall", [], 25.0, 0.5, {})
    cfg = LaserConfig()
    laser = Laser(cfg, world.segments(), 0.105, np.random.default_rng(1))
    truth = np.array([[8.0, 2.0, 0.0]])
    loc = localizer_for(world, cfg)
    loc.reset(truth)
    loc.add_scans(np.array([0]), laser.scan(truth))
    last = truth.copy()
    step = 0.044  # m per scan: 0.22 m/s at 5 Hz
    for _ in range(int(6.0 / step)):
        truth = truth + [[step, 0.0, 0.0]]
        loc.predict((np.array([step]), np.array([0.0]), np.array([True])))
        loc.correct(laser.scan(truth))
        if loc.poses[0, 0] - last[0, 0] >= 0.1:  # the mapper's rule: a scan every 0.1 m
            loc.add_scans(np.array([0]), laser.scan(truth))
            last = loc.poses.copy()
    err = loc.poses[0] - truth[0]
    assert abs(err[0]) < 0.002  # along the wall: the odometry's (exact) distance (before: 2.7 cm behind)
    assert abs(err[1]) < 0.01 and abs(math.degrees(err[2])) < 0.5
    assert loc.matcher.matched[0] > 0


def test_bench_robots_measures_the_world_it_is_given() -> None:
    from explore_viz.bench.robots import bench_robots

    on = bench_robots(steps=1, world="paper-slam")
    off = bench_robots(steps=1)
    assert (on["world"], off["world"]) == ("paper-slam", "paper")
    assert on["profile_shares"]["localization (scan matching)"] > 0
    assert on["profile_shares"]["odometry noise"] > 0
    assert "localization (scan matching)" not in off["profile_shares"]
