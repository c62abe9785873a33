"""Loop closure (opt-in, issue 31): a robot that drives out and back along a wall with a planted
odometry error at the far end is pulled back when it sees its start area again; the SE(2) graph
by hand; with the option off nothing changes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from explore_viz.env.config import EnvConfig
from explore_viz.errors import UserError
from explore_viz.robots.env import TurtleBotEnv
from explore_viz.robots.laser import Laser, LaserConfig
from explore_viz.robots.likelihood_field import field_score
from explore_viz.robots.localization import Localizer, ScanMatchConfig
from explore_viz.robots.loop_closure import LoopCloser
from explore_viz.robots.pose_graph import compose, optimize, relative_pose
from explore_viz.robots.world import Box, World, load_world, world_from_dict


def corner_room() -> World:
    """A 25 m arena; near the start corner (1.5, 1.5) two boxes, so that a scan there pins x, y
    and the heading; further along the bottom wall only the wall."""
    return World("corner", [Box(3.0, 3.2, 1.0, 0.6), Box(0.8, 4.0, 0.6, 1.0)], 25.0, 0.5, {})


def out_and_back() -> list[np.ndarray]:
    """True poses, one per keyframe: 6 m along +x from (1.5, 1.5), a half turn, 6 m back."""
    out = [np.array([1.5 + 0.1 * i, 1.5, 0.0]) for i in range(61)]
    turn = [np.array([7.5, 1.5, min(0.2 * i, math.pi)]) for i in range(1, 17)]
    back = [np.array([7.5 - 0.1 * i, 1.5, math.pi]) for i in range(1, 61)]
    return out + turn + back


def drive(loop_closure: bool) -> tuple[Localizer, LoopCloser | None, list[np.ndarray], list[float]]:
    """Dead reckoning along :func:`out_and_back` (no scan is matched: as in a stretch the scans
    cannot correct), the odometry exact but for a planted 3° and 0.1 m error at the half turn;
    every pose is a keyframe, a second apart. Returns the localizer, the loop closer, the truth
    and the estimate's position error after each keyframe."""
    world, cfg = corner_room(), LaserConfig()
    laser = Laser(cfg, world.segments(), 0.105, np.random.default_rng(0))
    truth = out_and_back()
    loc = Localizer(ScanMatchConfig(), 1, world.size, cfg.beam_angles, cfg.mount_x, cfg.range_min, 0.105, 0.06,
                    (0.02, 0.02))
    loc.reset(truth[0][None])
    closer = LoopCloser(loc, (0.02, 0.02)) if loop_closure else None
    errors = []
    for i, pose in enumerate(truth):
        if i:
            d = relative_pose(truth[i - 1], pose)
            if i == 70:  # the planted error: the wheels report 3° more turn and 0.1 m sideways
                d = d + np.array([0.0, 0.1, math.radians(3.0)])
            loc.matcher.poses[0] = compose(loc.poses[0], d)
            loc.matcher.unmatched[0] += 1  # the scan was left at odometry
        scan = laser.scan(pose[None])
        loc.add_scans(np.array([0]), scan)
        if closer is not None:
            closer.add_keyframes(np.array([0]), scan, float(i))
        errors.append(math.dist(loc.poses[0, :2], pose[:2]))
    return loc, closer, truth, errors


def test_a_loop_pulls_the_planted_error_back() -> None:
    loc_off, _, truth, err_off = drive(loop_closure=False)
    assert err_off[-1] > 0.3  # without loop closure the error stays: 0.1 m + 6 m at 3°
    loc, closer, _, err = drive(loop_closure=True)
    assert closer is not None and closer.closures[0] >= 1
    assert max(err[:70]) < 1e-9  # before the planted error: the truth (exact odometry, no loop)
    final = loc.poses[0] - truth[-1]
    assert math.hypot(final[0], final[1]) < 0.03
    assert abs(math.degrees((final[2] + math.pi) % (2 * math.pi) - math.pi)) < 0.5
    # the field is redrawn from the corrected keyframes: the last scan, placed where dead
    # reckoning ended, lies on the surfaces the uncorrected run drew there, and not on the
    # corrected field (nothing was drawn there any more)
    laser = Laser(LaserConfig(), corner_room().segments(), 0.105, np.random.default_rng(1))
    ranges = laser.scan(truth[-1][None])[0]
    ok = np.isfinite(ranges) & (ranges >= 0.12)
    ang = LaserConfig().beam_angles[ok]
    lx = LaserConfig().mount_x + ranges[ok] * np.cos(ang)
    ly = ranges[ok] * np.sin(ang)
    wrong = loc_off.poses[0] + np.array([1.0, 1.0, 0.0])  # field coordinates (1 m margin)
    res = loc.matcher.config.fine_resolution
    on_wrong_off = field_score(loc_off.matcher.fine[0], res, lx, ly, wrong)
    on_wrong_closed = field_score(loc.matcher.fine[0], res, lx, ly, wrong)
    assert on_wrong_off > 0.8 * len(lx)
    assert on_wrong_closed < 0.5 * on_wrong_off, (on_wrong_closed, on_wrong_off)


def test_pose_graph_spreads_a_loop_by_the_edges_information() -> None:
    # Three nodes on a line, odometry edges 1 m each (information 1); a loop edge (information
    # 2) says node 2 is 1.9 m from node 0. By hand: the two odometry edges give alike,
    # x1 = 1 - d, x2 = 2 - 2d; minimize d² + d² + 2 (0.1 - 2d)²: 20 d = 0.8, d = 0.04 (a linear
    # problem along x: Gauss-Newton is exact).
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    eye = np.eye(3)
    a, b = np.array([0, 1, 0]), np.array([1, 2, 2])
    z = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.9, 0.0, 0.0]])
    info = np.stack([eye, eye, 2 * eye])
    x = optimize(poses, a, b, z, info, np.array([False, False, False]))
    assert x[0] == pytest.approx([0.0, 0.0, 0.0])
    assert x[1] == pytest.approx([0.96, 0.0, 0.0], abs=1e-9)
    assert x[2] == pytest.approx([1.92, 0.0, 0.0], abs=1e-9)


def test_loop_closure_is_a_checked_opt_in() -> None:
    base = {"name": "w", "size": 10.0, "cell_size": 0.5, "boxes": [], "setups": {"1": [[1.25, 1.25]]}}
    with pytest.raises(UserError, match="loop_closure' needs"):
        world_from_dict({**base, "realism": {"loop_closure": True}})
    with pytest.raises(UserError, match="true or false"):
        world_from_dict({**base, "realism": {"localization": "scan_matching", "loop_closure": "yes"}})
    on = world_from_dict({**base, "realism": {"localization": "scan_matching", "loop_closure": True,
                                               "odometry_noise": [0.02, 0.02]}})
    env = TurtleBotEnv(on, EnvConfig(max_steps=5, n_agents=1, grid_size=20), setup=1, seed=0)
    assert env.core.loop_closer is not None
    assert TurtleBotEnv(load_world("paper-slam"), EnvConfig(max_steps=5), setup=1, seed=0).core.loop_closer is None


def test_rebuilding_a_map_from_unmoved_keyframes_gives_it_bit_for_bit() -> None:
    # The map a loop closure re-integrates from the keyframes is the map the scans built as they
    # came, when no keyframe moved: same scans, same poses, same order, one robot's rows alone.
    base = {"name": "w", "size": 10.0, "cell_size": 0.5, "setups": {"1": [[1.25, 1.25], [8.75, 1.25]]},
            "boxes": [{"x": 3.0, "y": 3.0, "w": 1.0, "h": 2.0}, {"x": 7.0, "y": 6.0, "w": 2.0, "h": 1.0}],
            "realism": {"localization": "scan_matching", "loop_closure": True, "odometry_noise": [0.02, 0.02]}}
    from explore_viz.learn.policy import load_policy

    env = TurtleBotEnv(world_from_dict(base), EnvConfig(max_steps=20, n_agents=2, grid_size=20), setup=1, seed=0)
    policy = load_policy("frontier", env.config, seed=0)
    obs, _ = env.reset(seed=0)
    policy.reset()
    for _ in range(6):
        obs, *_ = env.step(policy.act(obs))
    core = env.core
    assert core.loop_closer.closures.sum() == 0 and len(core.loop_closer.frames[1].poses) > 5
    logodds, seen = core.mapper.logodds.copy(), core.mapper.seen.copy()
    maps = core.maps.copy()
    core.rebuild_map(1)
    assert np.array_equal(core.mapper.logodds, logodds) and np.array_equal(core.mapper.seen, seen)
    assert np.array_equal(core.maps, maps)
