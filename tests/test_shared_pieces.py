"""The pieces several layers share, defined once: masked-random actions, the study-case check,
the coverage-target comparison and the palette of the app and the recordings."""

from __future__ import annotations

import numpy as np
import pytest

from explore_viz.env.config import STUDY_CASES, check_study_case
from explore_viz.env.grid import N_ACTIONS, random_actions, random_agent_actions
from explore_viz.env.metrics import reaches_target, steps_to_target
from explore_viz.errors import UserError


def test_random_actions_pick_only_allowed_ones_uniformly() -> None:
    masks = np.zeros((2, 3, N_ACTIONS), np.int8)
    masks[0, 0, [2, 5]] = 1  # two allowed
    masks[0, 1, 9] = 1  # one allowed
    masks[1, :, :] = 1  # all allowed; masks[0, 2] all zero: any action
    rng = np.random.default_rng(0)
    draws = np.stack([random_actions(masks, rng) for _ in range(4000)])
    assert draws.shape == (4000, 2, 3) and draws.dtype == np.int64
    assert set(np.unique(draws[:, 0, 0])) == {2, 5} and (draws[:, 0, 1] == 9).all()
    assert set(np.unique(draws[:, 0, 2])) == set(range(N_ACTIONS))
    share = (draws[:, 0, 0] == 2).mean()
    assert 0.45 < share < 0.55  # 2000 expected; 5 sigma is about 0.04


def test_random_agent_actions_follow_each_agents_mask() -> None:
    obs = {f"agent_{k}": {"action_mask": np.eye(N_ACTIONS, dtype=np.int8)[k + 3]} for k in range(3)}
    assert random_agent_actions(obs, np.random.default_rng(1)) == {"agent_0": 3, "agent_1": 4, "agent_2": 5}
    assert random_agent_actions({}, np.random.default_rng(1)) == {}


def test_study_case_check_names_the_flag() -> None:
    assert [check_study_case(c) for c in STUDY_CASES] == [1, 2, 3, 4]
    for bad in (0, 5, "2", True, None, 2.5):
        with pytest.raises(UserError, match=r"--case must be 1, 2, 3 or 4, got"):
            check_study_case(bad, "--case")


def test_coverage_target_is_reached_up_to_rounding() -> None:
    assert reaches_target(0.9, 0.9) and reaches_target(0.9 - 1e-13, 0.9) and not reaches_target(0.899, 0.9)
    assert reaches_target(np.array([0.5, 0.95]), 0.9).tolist() == [False, True]
    assert steps_to_target([0.2, 0.6, 0.9 - 1e-13, 1.0], 0.9) == 3


def test_recordings_use_the_apps_palette() -> None:
    from explore_viz.palette import AGENT_COLORS, MAP_COLORS, MERGE_COLOR, TX_COLORS
    from explore_viz.record import style

    assert style.AGENT_COLORS is AGENT_COLORS and style.MERGE_COLOR is MERGE_COLOR
    assert [c for _, _, c in style.MAP_CLASSES] == [tuple(c) for c in MAP_COLORS.tolist()]
    assert [c for _, _, c in style.TRANSMISSION_CLASSES] == [tuple(c) for c in TX_COLORS.tolist()]
