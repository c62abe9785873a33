"""Hand-worked cases for every rule of the grid model (docs/design.md "Grid model", "Rewards").

Arenas are small and empty unless a test places obstacles; every expected number is derived
in the comment next to it.
"""

from __future__ import annotations

import numpy as np
import pytest

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.env.grid import COMM, FREE, OCCUPIED, STAY, UNKNOWN

UP, UP_RIGHT, RIGHT, DOWN_RIGHT, DOWN, DOWN_LEFT, LEFT, UP_LEFT = range(8)


def make(starts, n=10, case=1, arena=None, **kw) -> ExplorationEnv:
    cfg = EnvConfig(grid_size=n, n_agents=len(starts), study_case=case, **kw)
    env = ExplorationEnv(cfg)
    grid = np.zeros((n, n), dtype=np.uint8) if arena is None else np.asarray(arena, dtype=np.uint8)
    env.reset(seed=0, options={"arena": grid, "starts": starts})
    return env


def step(env, *actions):
    acts = {a: int(x) for a, x in zip(env.possible_agents, actions)}
    return env.step(acts)


# --- detection -----------------------------------------------------------------------------


def test_detection_window_in_the_middle_and_at_the_edge():
    env = make([(5, 5), (0, 0)])
    spec0 = env.agent_specific_map("agent_0")
    known0 = np.argwhere(spec0 != UNKNOWN)
    # padding 2 -> rows 3..7, cols 3..7: 25 cells
    assert len(known0) == 25
    assert known0.min(axis=0).tolist() == [3, 3] and known0.max(axis=0).tolist() == [7, 7]
    spec1 = env.agent_specific_map("agent_1")
    # clipped at the corner: rows 0..2, cols 0..2 = 9 cells
    assert int((spec1 != UNKNOWN).sum()) == 9
    assert (spec1[:3, :3] == FREE).all()
    assert env.coverage["agent_1"] == pytest.approx(9 / 100)


def test_detection_reveals_true_values():
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[6, 5] = 1
    env = make([(5, 5), (0, 9)], arena=arena)
    co = env.collaborative_map("agent_0")
    assert co[6, 5] == OCCUPIED and co[5, 5] == FREE and co[8, 5] == UNKNOWN


# --- moves ---------------------------------------------------------------------------------


@pytest.mark.parametrize("action,expected", [
    (UP, (6, 5)), (UP_RIGHT, (6, 6)), (RIGHT, (5, 6)), (DOWN_RIGHT, (4, 6)),
    (DOWN, (4, 5)), (DOWN_LEFT, (4, 4)), (LEFT, (5, 4)), (UP_LEFT, (6, 4)),
    (STAY, (5, 5)), (COMM, (5, 5)),
])
def test_each_action_moves_as_named(action, expected):
    env = make([(5, 5), (0, 0)])
    _, _, _, _, infos = step(env, action, STAY)
    assert env.positions["agent_0"] == expected  # "up" is +y: row index grows
    assert infos["agent_0"]["collided"] is False


def test_move_into_obstacle_fails():
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[6, 5] = 1
    env = make([(5, 5), (0, 0)], arena=arena)
    _, rewards, _, _, infos = step(env, UP, STAY)
    assert env.positions["agent_0"] == (5, 5)
    assert infos["agent_0"]["collided"] is True
    assert rewards["agent_0"] == -10.0  # r_col and nothing else


def test_move_out_of_bounds_fails():
    env = make([(9, 0), (0, 9)])
    _, rewards, _, _, infos = step(env, UP_LEFT, DOWN)
    assert env.positions == {"agent_0": (9, 0), "agent_1": (0, 9)}
    assert infos["agent_0"]["collided"] and infos["agent_1"]["collided"]
    assert rewards["agent_0"] == rewards["agent_1"] == -10.0


def test_move_onto_a_staying_agent_fails():
    env = make([(5, 5), (6, 5)])
    _, _, _, _, infos = step(env, UP, STAY)
    assert env.positions["agent_0"] == (5, 5) and infos["agent_0"]["collided"]
    assert not infos["agent_1"]["collided"]


def test_two_agents_onto_one_cell_both_fail():
    env = make([(5, 4), (5, 6)])
    _, _, _, _, infos = step(env, RIGHT, LEFT)  # both aim at (5, 5)
    assert env.positions == {"agent_0": (5, 4), "agent_1": (5, 6)}
    assert infos["agent_0"]["collided"] and infos["agent_1"]["collided"]


def test_swapping_fails():
    env = make([(5, 5), (5, 6)])
    _, _, _, _, infos = step(env, RIGHT, LEFT)
    assert env.positions == {"agent_0": (5, 5), "agent_1": (5, 6)}
    assert infos["agent_0"]["collided"] and infos["agent_1"]["collided"]


def test_diagonal_corner_cut_fails_on_either_side():
    for blocked in [(6, 5), (5, 6)]:  # the two orthogonal cells passed by an up-right move
        arena = np.zeros((10, 10), dtype=np.uint8)
        arena[blocked] = 1
        env = make([(5, 5), (0, 0)], arena=arena)
        _, _, _, _, infos = step(env, UP_RIGHT, STAY)
        assert env.positions["agent_0"] == (5, 5) and infos["agent_0"]["collided"], blocked


def test_following_into_a_vacated_cell_succeeds_and_a_blocked_leader_blocks_the_follower():
    env = make([(5, 5), (5, 6)])
    step(env, RIGHT, RIGHT)  # agent_1 leaves (5, 6), agent_0 follows into it
    assert env.positions == {"agent_0": (5, 6), "agent_1": (5, 7)}
    env = make([(5, 8), (5, 9)])
    _, _, _, _, infos = step(env, RIGHT, RIGHT)  # leader hits the wall, follower is blocked too
    assert env.positions == {"agent_0": (5, 8), "agent_1": (5, 9)}
    assert infos["agent_0"]["collided"] and infos["agent_1"]["collided"]


def test_diagonal_crossing_and_rotation_succeed():
    env = make([(0, 0), (0, 1)])
    step(env, UP_RIGHT, UP_LEFT)  # paths cross between cells, no cell shared
    assert env.positions == {"agent_0": (1, 1), "agent_1": (1, 0)}
    # three agents rotating around a 2x2 block: (0,0)->(1,0)->(1,1)->(0,0)? use a cycle of moves
    env = make([(0, 0), (1, 0), (1, 1)])
    step(env, UP, RIGHT, DOWN_LEFT)  # (0,0)->(1,0), (1,0)->(1,1), (1,1)->(0,0)
    assert env.positions == {"agent_0": (1, 0), "agent_1": (1, 1), "agent_2": (0, 0)}


# --- communication -------------------------------------------------------------------------


def test_link_at_distance_10_and_none_at_11():
    env = make([(0, 0), (0, 10), (10, 11)], n=12)
    links = env.links
    assert links[0, 1] and links[1, 0]  # Chebyshev 10
    assert not links[0, 2]  # Chebyshev 11
    assert links[1, 2]  # Chebyshev max(10, 1) = 10


def test_transmission_map_values():
    env = make([(0, 0), (0, 10), (0, 20)], n=25)
    tm = env.transmission_map("agent_0")
    assert tm[0, 0] == 3  # own cell
    assert tm[0, 10] == 2  # directly linked agent
    assert tm[0, 20] == 0  # not linked, outside the square
    assert tm[10, 10] == 1 and tm[5, 3] == 1  # inside the square
    assert tm[11, 0] == 0 and tm[0, 11] == 0  # just outside
    # square rows 0..10 x cols 0..10 = 121 cells; one is 3, one is 2
    assert int((tm > 0).sum()) == 121 and set(np.unique(tm)) == {0, 1, 2, 3}
    tm1 = env.transmission_map("agent_1")
    assert tm1[0, 0] == 2 and tm1[0, 20] == 2 and tm1[0, 10] == 3


def test_merge_needs_both_sides_to_communicate():
    env = make([(2, 2), (2, 7)])  # windows x 0..4 and x 5..9, rows 0..4: disjoint
    _, _, _, _, infos = step(env, COMM, STAY)
    assert infos["agent_0"]["comm_gain"] == 0 and infos["agent_0"]["merged_with"] == []
    assert int((env.collaborative_map("agent_0") != UNKNOWN).sum()) == 25
    _, _, _, _, infos = step(env, COMM, COMM)
    assert infos["agent_0"]["comm_gain"] == 25 and infos["agent_1"]["comm_gain"] == 25
    assert infos["agent_0"]["merged_with"] == ["agent_1"]
    assert int((env.collaborative_map("agent_0") != UNKNOWN).sum()) == 50
    # agent-specific maps stay the agent's own
    assert int((env.agent_specific_map("agent_0") != UNKNOWN).sum()) == 25
    assert env.d_shared == 50


def test_relay_through_an_idle_agent():
    # 0 -- 1 -- 2 in a chain: 0 and 2 are not linked directly, 1 relays but does not comm.
    env = make([(2, 2), (2, 12), (2, 22)], n=25)
    assert not env.links[0, 2] and env.links[0, 1] and env.links[1, 2]
    assert len(set(env.networks.values())) == 1
    _, _, _, _, infos = step(env, COMM, STAY, COMM)
    assert infos["agent_0"]["comm_gain"] == 25 and infos["agent_2"]["comm_gain"] == 25
    assert infos["agent_1"]["comm_gain"] == 0  # an idle relay receives nothing
    assert int((env.collaborative_map("agent_1") != UNKNOWN).sum()) == 25
    co0 = env.collaborative_map("agent_0")
    assert (co0[0:5, 20:25] == FREE).all() and (co0[0:5, 10:15] == UNKNOWN).all()


def test_separate_networks_do_not_exchange():
    env = make([(2, 2), (2, 20)], n=25)
    assert env.networks["agent_0"] != env.networks["agent_1"]
    _, _, _, _, infos = step(env, COMM, COMM)
    assert infos["agent_0"]["comm_gain"] == 0 and infos["agent_1"]["comm_gain"] == 0


# --- rewards -------------------------------------------------------------------------------


def test_case1_move_stay_boundary_and_collision_rewards():
    env = make([(5, 5), (1, 2)], case=1)
    _, rewards, _, _, infos = step(env, UP, DOWN)
    # agent_0: (5,5)->(6,5) reveals row 8, cols 3..7 = 5 cells; r_exp = 5/9 >= 0.3 so no r_ndi
    assert infos["agent_0"]["discovered"] == 5
    assert rewards["agent_0"] == pytest.approx(5 / 9)
    # agent_1: (1,2)->(0,2) onto the outer ring, reveals nothing new: 0 - 1 (bou) - 0.2 (ndi)
    assert infos["agent_1"]["discovered"] == 0
    assert rewards["agent_1"] == pytest.approx(-1.2)
    _, rewards, _, _, _ = step(env, STAY, LEFT)
    assert rewards["agent_0"] == pytest.approx(-1.0 - 0.2)  # r_rep + r_ndi
    # agent_1 (0,2)->(0,1): reveals column x=-1? no: window x -1..3 -> col 0 already known -> 0 new
    assert rewards["agent_1"] == pytest.approx(-1.0 - 0.2)
    _, rewards, _, _, _ = step(env, STAY, DOWN)  # out of bounds
    assert rewards["agent_1"] == -10.0


def test_case1_ignores_communication():
    env = make([(2, 2), (2, 7)], case=1)
    _, rewards, _, _, infos = step(env, COMM, COMM)
    assert infos["agent_0"]["comm_gain"] == 25
    assert rewards["agent_0"] == pytest.approx(-0.2)  # only r_ndi: comm is not a "stay"


def test_case2_communication_reward():
    env = make([(2, 2), (2, 7)], case=2)
    _, rewards, _, _, _ = step(env, COMM, COMM)
    # gain 25 of 75 unknown: r_com = 1/3; plus r_ndi = -0.2
    assert rewards["agent_0"] == pytest.approx(25 / 75 - 0.2)
    assert rewards["agent_1"] == pytest.approx(25 / 75 - 0.2)


def test_case3_weights_by_previous_discoveries():
    env = make([(2, 2), (2, 7)], case=3)
    _, rewards, _, _, _ = step(env, UP, STAY)  # agent_0 reveals row 5, cols 0..4: 5 cells
    assert rewards["agent_0"] == pytest.approx(5 / 9)
    assert rewards["agent_1"] == pytest.approx(-1.2)
    _, rewards, _, _, infos = step(env, COMM, COMM)
    # agent_0 knows 30, gains 25 of 70 unknown, p = 5/9 + 0.6
    assert infos["agent_0"]["comm_gain"] == 25
    assert rewards["agent_0"] == pytest.approx((5 / 9 + 0.6) * 25 / 70 - 0.2)
    # agent_1 knows 25, gains 30 of 75, discovered nothing last step: p = 0.6
    assert infos["agent_1"]["comm_gain"] == 30
    assert rewards["agent_1"] == pytest.approx(0.6 * 30 / 75 - 0.2)


def test_case3_first_step_uses_p_0_6():
    env = make([(2, 2), (2, 7)], case=3)
    _, rewards, _, _, _ = step(env, COMM, COMM)
    assert rewards["agent_0"] == pytest.approx(0.6 * 25 / 75 - 0.2)


def test_case4_rewards_and_discoveries_since_last_exchange():
    env = make([(2, 2), (2, 7)], case=4)
    _, rewards, _, _, _ = step(env, UP, STAY)
    assert rewards["agent_0"] == pytest.approx(5 / 9)  # no r_ndi, no r_bou in case 4
    assert rewards["agent_1"] == pytest.approx(-1.0)
    _, rewards, _, _, _ = step(env, COMM, COMM)
    # r_com = c / e_max; p_0 = (1/(N-1)) * w_1 q_1 d_01 / n^2 + 0.8 = 5/100 + 0.8
    assert rewards["agent_0"] == pytest.approx((5 / 100 + 0.8) * 25 / 9)
    assert rewards["agent_1"] == pytest.approx(0.8 * 30 / 9)  # d_10 = 0
    # d was zeroed by the exchange: a second exchange right away gains nothing, p back to 0.8
    _, rewards, _, _, infos = step(env, COMM, COMM)
    assert infos["agent_0"]["comm_gain"] == 0
    assert rewards["agent_0"] == pytest.approx(0.0)
    assert infos["agent_0"]["reward_terms"]["p"] == pytest.approx(0.8)


def test_case4_boundary_is_not_penalized():
    env = make([(1, 5), (8, 8)], case=4)
    _, rewards, _, _, _ = step(env, DOWN, STAY)
    assert rewards["agent_0"] == pytest.approx(0.0)


# --- episode end ---------------------------------------------------------------------------


def test_termination_at_coverage_target():
    env = make([(2, 2), (2, 7)], coverage_target=0.6)  # both know 25 of 100 free
    _, _, term, trunc, infos = step(env, UP, STAY)  # 30
    assert not any(term.values())
    _, _, term, trunc, infos = step(env, UP, STAY)  # 35
    assert not any(term.values())
    step(env, COMM, COMM)  # agent_0: 35 + 25 = 60 -> 0.6
    assert env.team_coverage == pytest.approx(0.6)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        step(env, STAY, STAY)


def test_coverage_counts_free_cells_only():
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[9, :] = 1  # 90 free cells
    env = make([(7, 5), (0, 0)], arena=arena)
    # window rows 5..9, cols 3..7: 25 cells, 5 occupied -> 20 free of 90
    assert env.coverage["agent_0"] == pytest.approx(20 / 90)


def test_truncation_at_max_steps():
    env = make([(2, 2), (2, 7)], max_steps=3)
    for t in range(3):
        _, _, term, trunc, _ = step(env, STAY, STAY)
    assert all(trunc.values()) and not any(term.values())
    assert env.agents == [] and env.step_count == 3
    with pytest.raises(RuntimeError):
        step(env, STAY, STAY)


# --- action mask ---------------------------------------------------------------------------


def test_action_mask_at_a_corner_next_to_a_known_obstacle():
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[1, 0] = 1
    env = make([(0, 0), (9, 9)], arena=arena)
    obs, _ = env.reset(seed=0, options={"arena": arena, "starts": [(0, 0), (9, 9)]})
    mask = obs["agent_0"]["action_mask"].tolist()
    # up -> obstacle; up-right -> corner cut past (1,0); right free; every downward/left move
    # leaves the map; stay and comm always allowed
    assert mask == [0, 0, 1, 0, 0, 0, 0, 0, 1, 1]


def test_action_mask_only_uses_known_obstacles():
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[8, 5] = 1  # three rows up: unknown from (5,5)
    env = make([(5, 5), (0, 0)], arena=arena)
    obs = env._observations()
    assert obs["agent_0"]["action_mask"].tolist() == [1] * 10
    step(env, UP, STAY)  # now at (6,5); (8,5) is 2 rows up: known, not adjacent
    step(env, UP, STAY)  # (7,5): obstacle right above; both upward diagonals cut past it
    obs = env._observations()
    assert obs["agent_0"]["action_mask"].tolist() == [0, 0, 1, 1, 1, 1, 1, 0, 1, 1]


def test_mask_can_be_switched_off():
    env = make([(0, 0), (9, 9)], use_action_mask=False)
    assert env._observations()["agent_0"]["action_mask"].tolist() == [1] * 10


# --- observation and state -----------------------------------------------------------------


def test_observation_layout_and_state():
    env = make([(2, 2), (2, 7)])
    obs = env._observations()["agent_0"]["observation"]
    assert obs.shape == (3, 10, 10) and obs.dtype == np.uint8
    assert (obs[0] == env.agent_specific_map("agent_0")).all()
    assert (obs[1] == env.collaborative_map("agent_0")).all()
    assert (obs[2] == env.transmission_map("agent_0")).all()
    s = env.state()
    assert s.shape == (3, 10, 10)
    assert int((s[0] != UNKNOWN).sum()) == 50  # union of the two windows
    assert s[1, 2, 2] == 1 and s[1, 2, 7] == 2 and int((s[1] > 0).sum()) == 2
    assert s[2, 2, 2] == 1 and s[2, 9, 9] == 0


def test_returned_observations_are_snapshots():
    env = make([(5, 5), (0, 0)])
    obs, _ = env.reset(seed=0, options={"arena": np.zeros((10, 10)), "starts": [(5, 5), (0, 0)]})
    before = obs["agent_0"]["observation"].copy()
    step(env, UP, STAY)
    assert (obs["agent_0"]["observation"] == before).all()


def test_reward_terms_are_the_terms_that_enter_the_reward():
    env = make([(1, 5), (5, 5)], case=4)
    _, rewards, _, _, infos = step(env, DOWN, STAY)  # agent_0 onto the ring, nothing new
    t = infos["agent_0"]["reward_terms"]
    assert t["r_bou"] == 0.0 and t["r_ndi"] == 0.0  # case 4 has neither
    env = make([(0, 5), (5, 5)], case=1)
    _, rewards, _, _, infos = step(env, DOWN, COMM)  # agent_0 out of bounds
    t = infos["agent_0"]["reward_terms"]
    assert t["r_col"] == -10.0 and rewards["agent_0"] == -10.0
    assert t["r_exp"] == t["r_rep"] == t["r_bou"] == t["r_ndi"] == t["r_com"] == 0.0
    assert infos["agent_1"]["reward_terms"]["r_com"] == 0.0  # case 1 has no r_com
    for a in env.possible_agents:  # the terms add up to the reward (p weights r_com)
        t = infos[a]["reward_terms"]
        assert rewards[a] == pytest.approx(t["r_exp"] + t["r_rep"] + t["r_bou"] + t["r_ndi"] + t["r_col"])


def test_ranges_must_be_whole_cells():
    with pytest.raises(ValueError, match="whole number of cells"):
        EnvConfig(detection_range=1.25)
    with pytest.raises(ValueError, match="comm_range"):
        EnvConfig(comm_range=5.2)
