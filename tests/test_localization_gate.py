"""The odometry prior's gate on scan matches (prediction_gate.py): a hand-worked Kalman update,
a jump beyond the bound turned down, and a corridor whose best match is a wrong 3° rotation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from explore_viz.robots.laser import Laser, LaserConfig
from explore_viz.robots.localization import Localizer, ScanMatchConfig
from explore_viz.robots.prediction_gate import PredictionGate
from explore_viz.robots.world import Box, World


def test_covariance_of_a_straight_drive_by_hand() -> None:
    # 0.25 m straight along x, noise (0.02, 0.02): var(distance) = 0.02² · 0.25 = 1e-4 along x,
    # var(turn) = 0.02² · 0.25 = 1e-4; half the turn bends the step: y gets (0.25/2)² · 1e-4.
    gate = PredictionGate(1, 0.02, 0.02, point_sigma=0.02, bound=30.0)
    gate.grow(0, 0.0, 0.25, 0.0)
    expected = np.array([[1e-4, 0.0, 0.0], [0.0, 0.125**2 * 1e-4, 0.125 * 1e-4], [0.0, 0.125 * 1e-4, 1e-4]])
    assert np.allclose(gate.covariance(0), expected, rtol=1e-12, atol=1e-15)


def test_a_match_is_fused_by_information_and_a_jump_is_refused() -> None:
    gate = PredictionGate(1, 0.02, 0.02, point_sigma=0.02, bound=30.0)
    gate.grow(0, 0.0, 0.25, 0.0)  # P_xx = 1e-4 (1 cm), x uncorrelated with y and θ
    info = np.diag([100.0, 0.0, 0.0])  # 100 points' worth of surface facing x, nothing else
    # the match measures x with variance 0.02² / 100 = 4e-6: gain 1e-4 / (1e-4 + 4e-6)
    kept = gate.fuse(0, np.array([0.01, 0.05, 0.1]), info, min_information=10.0)
    assert kept == pytest.approx([0.01 * 1e-4 / 1.04e-4, 0.0, 0.0], abs=1e-12)
    assert gate.covariance(0)[0, 0] == pytest.approx(1e-4 * 4e-6 / 1.04e-4)
    # 10 cm along x where the prediction and the match allow ~1.4 mm: (0.1² / S) far beyond 30
    before = gate.covariance(0)
    assert gate.fuse(0, np.array([0.1, 0.0, 0.0]), info, 10.0) is None
    assert np.array_equal(gate.covariance(0), before)  # a refused match leaves the prediction as it was
    assert (gate.admitted[0], gate.refused[0]) == (1, 1)


def corridor() -> World:
    """A 5 m arena holding a corridor 1 m wide along x (y in [2, 3]), closed at x = 4 by a box."""
    return World("corridor", [Box(2.5, 1.0, 5.0, 2.0), Box(2.5, 4.0, 5.0, 2.0), Box(4.5, 2.5, 1.0, 1.0)],
                 5.0, 0.5, {})


def wrong_by_three_degrees(odometry_noise: tuple[float, float] | None) -> tuple[np.ndarray, np.ndarray, Localizer]:
    """The corridor's map drawn from a pose 3° off the truth (an error already in the map), then
    4.4 cm of driving (one scan at 0.22 m/s) that the odometry measures exactly: the best match of
    the next scan is the wrong 3° rotation. Returns (truth, prediction, localizer after it)."""
    world, cfg = corridor(), LaserConfig()
    laser = Laser(cfg, world.segments(), 0.105, np.random.default_rng(0))
    truth = np.array([[1.5, 2.5, 0.0]])
    loc = Localizer(ScanMatchConfig(gate=30.0), 1, world.size, cfg.beam_angles, cfg.mount_x, cfg.range_min,
                    0.105, 0.06, odometry_noise)
    loc.reset(truth + [[0.0, 0.0, math.radians(3.0)]])
    loc.add_scans(np.array([0]), laser.scan(truth))  # the truth's scan, drawn 3° rotated
    loc.matcher.poses[:] = truth  # the estimate is right, the map is not
    truth = truth + [[0.044, 0.0, 0.0]]
    loc.predict((np.array([0.044]), np.array([0.0]), np.array([True])))
    prediction = loc.poses.copy()
    loc.correct(laser.scan(truth))
    return truth, prediction, loc


def test_a_wrong_three_degree_match_is_not_applied() -> None:
    # Without the odometry's noise model there is no gate: the match's 3° jump is applied.
    _, prediction, ungated = wrong_by_three_degrees(None)
    assert ungated.matcher.gate is None
    jump = math.degrees(ungated.poses[0, 2] - prediction[0, 2])
    assert jump == pytest.approx(3.0, abs=0.5)
    # With it (noise (0.02, 0.02): σ of the turn after 4.4 cm is 0.24°), 3° is ~12 σ: refused,
    # the estimate stays at the prediction, bit for bit.
    _, prediction, gated = wrong_by_three_degrees((0.02, 0.02))
    assert np.array_equal(gated.poses, prediction)
    assert (gated.matcher.gate.refused[0], gated.matcher.matched[0], gated.matcher.unmatched[0]) == (1, 0, 1)
