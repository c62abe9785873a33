"""Independent review cases for the grid model (docs/design.md "Grid model", "Rewards", "Python API";
paper §2–§3.5, §5.1, Table 3, Alg. 5).

Complements tests/test_env_rules.py: relay and network structure with four agents, gains that
include obstacles, edge cases of each study case's reward, the r_ndi threshold, move chains,
transmission-map updates and the infos contract. Every number is worked by hand next to it.
Defaults used throughout: detection pad 2 (5x5 window), comm pad 10, e_max = 4*2 + 1 = 9.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.env.grid import (
    COMM,
    FREE,
    OCCUPIED,
    STAY,
    UNKNOWN,
    action_mask_from_map,
    direct_links,
    transmission_map,
)

UP, UP_RIGHT, RIGHT, DOWN_RIGHT, DOWN, DOWN_LEFT, LEFT, UP_LEFT = range(8)
E_MAX = 9


def make(starts: list[tuple[int, int]], n: int = 10, case: int = 1, arena: np.ndarray | None = None,
         **kw: Any) -> ExplorationEnv:
    cfg = EnvConfig(grid_size=n, n_agents=len(starts), study_case=case, **kw)
    env = ExplorationEnv(cfg)
    grid = np.zeros((n, n), dtype=np.uint8) if arena is None else np.asarray(arena, dtype=np.uint8)
    env.reset(seed=0, options={"arena": grid, "starts": starts})
    return env


def step(env: ExplorationEnv, *actions: int) -> tuple:
    return env.step({a: int(x) for a, x in zip(env.possible_agents, actions)})


def known(m: np.ndarray) -> int:
    return int((m != UNKNOWN).sum())


# --- networks and merges with four agents ----------------------------------------------------


def test_four_agent_chain_is_one_network_and_relays_end_to_end() -> None:
    # x = 2, 12, 22, 32 on row 2: neighbours at Chebyshev 10 (linked), others at >= 20.
    # Windows cols 0..4, 10..14, 20..24, 30..34 (rows 0..4): disjoint, 25 cells each.
    env = make([(2, 2), (2, 12), (2, 22), (2, 32)], n=35)
    links = env.links
    assert [(i, j) for i in range(4) for j in range(i + 1, 4) if links[i, j]] == [(0, 1), (1, 2), (2, 3)]
    assert list(env.networks.values()) == [0, 0, 0, 0]
    # Only the two ends communicate; the idle middle agents relay but receive nothing.
    _, _, _, _, infos = step(env, COMM, STAY, STAY, COMM)
    assert [infos[a]["comm_gain"] for a in env.possible_agents] == [25, 0, 0, 25]
    assert infos["agent_0"]["merged_with"] == ["agent_3"]
    assert infos["agent_3"]["merged_with"] == ["agent_0"]
    assert infos["agent_1"]["merged_with"] == [] and infos["agent_2"]["merged_with"] == []
    co0 = env.collaborative_map("agent_0")
    assert (co0[0:5, 30:35] == FREE).all()  # agent_3's window arrived over two hops
    assert (co0[0:5, 10:15] == UNKNOWN).all() and (co0[0:5, 20:25] == UNKNOWN).all()
    assert env.d_shared == 50  # 25 + 25
    assert [infos[a]["network"] for a in env.possible_agents] == [0, 0, 0, 0]


def test_all_communicating_agents_of_one_network_form_a_single_group() -> None:
    # Same chain. 0, 1 and 3 communicate, 2 is idle: M_sh holds the three maps (one network),
    # so there are not two groups {0, 1} and {3}: each gains the other two windows = 50 cells.
    env = make([(2, 2), (2, 12), (2, 22), (2, 32)], n=35)
    _, _, _, _, infos = step(env, COMM, COMM, STAY, COMM)
    assert [infos[a]["comm_gain"] for a in env.possible_agents] == [50, 50, 0, 50]
    assert infos["agent_0"]["merged_with"] == ["agent_1", "agent_3"]
    assert infos["agent_3"]["merged_with"] == ["agent_0", "agent_1"]
    for a in ("agent_0", "agent_1", "agent_3"):
        assert known(env.collaborative_map(a)) == 75  # three windows
    assert known(env.collaborative_map("agent_2")) == 25
    assert env.d_shared == 150


def test_two_networks_exchange_separately() -> None:
    # x = 2, 12, 23, 33: links 0-1 (10) and 2-3 (10) but not 1-2 (11): two networks.
    env = make([(2, 2), (2, 12), (2, 23), (2, 33)], n=36)
    assert list(env.networks.values()) == [0, 0, 2, 2]
    _, _, _, _, infos = step(env, COMM, COMM, COMM, COMM)
    assert [infos[a]["comm_gain"] for a in env.possible_agents] == [25, 25, 25, 25]
    assert infos["agent_0"]["merged_with"] == ["agent_1"]
    assert infos["agent_2"]["merged_with"] == ["agent_3"]
    co0 = env.collaborative_map("agent_0")
    assert (co0[0:5, 10:15] == FREE).all() and (co0[0:5, 21:26] == UNKNOWN).all()
    assert [infos[a]["network"] for a in env.possible_agents] == [0, 0, 2, 2]


def test_network_id_is_the_smallest_member_index_when_members_interleave() -> None:
    # agent_0 (x=12) and agent_2 (x=2) linked (10); agent_1 (x=33) and agent_3 (x=23) linked (10);
    # 12 -> 23 is 11: no link. Ids: min index of each component -> [0, 1, 0, 1].
    env = make([(2, 12), (2, 33), (2, 2), (2, 23)], n=36)
    assert list(env.networks.values()) == [0, 1, 0, 1]


def test_links_are_taken_after_the_moves_of_the_same_step() -> None:
    # A (x=2) and B (x=22) communicate; C at x=13 is out of A's range (11) before the step and
    # moves left to x=12, where it links A (10) and B (10): the relay exists after the moves,
    # so A and B exchange in this very step (docs/design.md: moves, then detection, then merges).
    env = make([(2, 2), (2, 13), (2, 22)], n=25)
    assert not env.links[0, 1]
    _, _, _, _, infos = step(env, COMM, LEFT, COMM)
    assert env.positions["agent_1"] == (2, 12)
    assert infos["agent_0"]["comm_gain"] == 25 and infos["agent_2"]["comm_gain"] == 25
    assert infos["agent_1"]["comm_gain"] == 0
    assert infos["agent_0"]["network"] == infos["agent_1"]["network"] == infos["agent_2"]["network"] == 0


def test_comm_gain_counts_obstacles_and_overlap_once() -> None:
    # agent_0 at (2,2): window rows 0..4, cols 0..4. agent_1 at (2,6): cols 4..8; col 4 shared.
    # Obstacles: (0,4) in the shared column, (3,7) only in agent_1's window. Free cells: 98.
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[0, 4] = 1
    arena[3, 7] = 1
    env = make([(2, 2), (2, 6)], arena=arena, case=2)
    _, rewards, _, _, infos = step(env, COMM, COMM)
    # agent_0 gains cols 5..8 x rows 0..4 = 20 cells, the obstacle (3,7) among them (a known
    # cell gained); agent_1 gains cols 0..3 = 20. Known cells 45 each, free ones 45 - 2 = 43.
    assert infos["agent_0"]["comm_gain"] == 20 and infos["agent_1"]["comm_gain"] == 20
    co0 = env.collaborative_map("agent_0")
    assert co0[3, 7] == OCCUPIED and env.agent_specific_map("agent_0")[3, 7] == UNKNOWN
    assert known(co0) == 45
    assert infos["agent_0"]["coverage"] == pytest.approx(43 / 98)
    assert env.d_shared == 40
    # case 2: n_unknown = 100 - 25 = 75 before the merge; r_com = 20/75; r_exp = 0 -> r_ndi
    assert rewards["agent_0"] == pytest.approx(20 / 75 - 0.2)
    assert infos["agent_0"]["reward_terms"]["r_com"] == pytest.approx(20 / 75)


# --- rewards --------------------------------------------------------------------------------


@pytest.mark.parametrize("case", [2, 3])
def test_r_com_is_zero_when_nothing_is_unknown(case: int) -> None:
    # 3x3 arena: the 5x5 window of either agent covers all 9 cells at reset, so n_unknown = 0
    # at the first step. Both communicate: gain 0, r_com defined as 0 (no division by zero).
    env = make([(1, 1), (0, 0)], n=3, case=case)
    _, rewards, term, _, infos = step(env, COMM, COMM)
    assert infos["agent_0"]["comm_gain"] == 0
    assert infos["agent_0"]["reward_terms"]["r_com"] == 0.0
    # agent_0 at (1,1) is the only interior cell: r_exp 0 -> r_ndi -0.2, comm is no "stay"
    assert rewards["agent_0"] == pytest.approx(-0.2)
    # agent_1 on the corner (0,0): r_bou -1 and r_ndi -0.2
    assert rewards["agent_1"] == pytest.approx(-1.2)
    assert np.isfinite(list(rewards.values())).all()
    assert all(term.values())  # 9/9 free cells known >= 0.9


def test_case3_p_after_a_collision_step_uses_its_zero_discoveries() -> None:
    # Obstacle at (4,2), known from the start (agent_0's window rows 0..4).
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[4, 2] = 1
    env = make([(2, 2), (2, 7)], arena=arena, case=3)
    _, rewards, _, _, infos = step(env, UP, STAY)  # (3,2): row 5, cols 0..4 new = 5 cells
    assert infos["agent_0"]["discovered"] == 5
    _, rewards, _, _, infos = step(env, UP, STAY)  # into the obstacle: fails
    assert infos["agent_0"]["collided"] and env.positions["agent_0"] == (3, 2)
    assert infos["agent_0"]["discovered"] == 0 and rewards["agent_0"] == -10.0
    _, rewards, _, _, infos = step(env, COMM, COMM)
    # agent_0 knows rows 0..5 x cols 0..4 = 30 -> n_unknown 70, gains agent_1's 25.
    # p = (discoveries of the previous, failed step = 0)/9 + 0.6 = 0.6 (not 5/9 + 0.6).
    assert infos["agent_0"]["comm_gain"] == 25
    assert infos["agent_0"]["reward_terms"]["p"] == pytest.approx(0.6)
    assert rewards["agent_0"] == pytest.approx(0.6 * 25 / 70 - 0.2)
    # agent_1 stayed twice: p = 0.6, gains 30 of 75 unknown
    assert rewards["agent_1"] == pytest.approx(0.6 * 30 / 75 - 0.2)


def test_case4_d_kj_accumulates_and_is_zeroed_only_for_the_pair_that_exchanged() -> None:
    # n = 20, n^2 = 400, N - 1 = 2. agent_0 (2,2), agent_1 (2,12), agent_2 (12,2): all pairs at
    # Chebyshev 10 -> one network. Windows: agent_1 rows 0..4 x cols 10..14, agent_2 rows
    # 10..14 x cols 0..4; agent_0 grows upward from rows 0..4 (cols 0..4) and never meets them.
    env = make([(2, 2), (2, 12), (12, 2)], n=20, case=4)
    _, rewards, _, _, _ = step(env, UP, STAY, STAY)  # agent_0 -> (3,2): row 5, 5 cells
    assert rewards["agent_0"] == pytest.approx(5 / 9) and rewards["agent_1"] == pytest.approx(-1.0)
    step(env, UP, STAY, STAY)  # -> (4,2): row 6, 5 cells. d_01 = d_02 = 10
    # Step 3: 0 and 1 exchange, 2 stays (w_2 = 0).
    # p_0 = (w_1 q_1 d_01 + w_2 q_2 d_02) / (2 * 400) + 0.8 = (10 + 0)/800 + 0.8 = 0.8125
    # r_com_0 = 25/9 (agent_1's window); agent_0 knows rows 0..6 = 35 cells -> agent_1 gains 35.
    _, rewards, _, _, infos = step(env, COMM, COMM, STAY)
    assert infos["agent_0"]["comm_gain"] == 25 and infos["agent_1"]["comm_gain"] == 35
    assert infos["agent_0"]["reward_terms"]["p"] == pytest.approx(0.8125)
    assert rewards["agent_0"] == pytest.approx(0.8125 * 25 / 9)
    assert rewards["agent_1"] == pytest.approx(0.8 * 35 / 9)  # d_10 = 0: agent_1 discovered nothing
    assert rewards["agent_2"] == pytest.approx(-1.0)
    # Now d_01 = 0, d_02 = 10 (agent_2 did not exchange).
    step(env, UP, STAY, STAY)  # -> (5,2): row 7, 5 cells. d_01 = 5, d_02 = 15
    assert env.links[0, 1] and env.links[0, 2]  # (5,2)-(2,12): 10; (5,2)-(12,2): 7
    _, rewards, _, _, infos = step(env, COMM, COMM, COMM)
    # p_0 = (5 + 15)/800 + 0.8 = 0.825. Zeroing every pair at step 3 would give 0.80625,
    # never zeroing 0.8375. agent_0 knows 40 + 25 = 65 and gains agent_2's 25.
    assert infos["agent_0"]["reward_terms"]["p"] == pytest.approx(0.825)
    assert infos["agent_0"]["comm_gain"] == 25
    assert rewards["agent_0"] == pytest.approx(0.825 * 25 / 9)
    # agent_1 knows 25 + 35 = 60 of the union 40 + 25 + 25 = 90: gains 30, p = 0.8
    assert infos["agent_1"]["comm_gain"] == 30
    assert rewards["agent_1"] == pytest.approx(0.8 * 30 / 9)
    # agent_2 knows 25, gains 65, p = 0.8
    assert infos["agent_2"]["comm_gain"] == 65
    assert rewards["agent_2"] == pytest.approx(0.8 * 65 / 9)
    # every pair exchanged: a repeat gains nothing and p is back to 0.8 for all
    _, rewards, _, _, infos = step(env, COMM, COMM, COMM)
    assert [infos[a]["reward_terms"]["p"] for a in env.possible_agents] == pytest.approx([0.8] * 3)
    assert list(rewards.values()) == pytest.approx([0.0] * 3)


def test_case4_q_excludes_communicating_agents_of_other_networks() -> None:
    # n = 28, n^2 = 784. agent_0 (2,2) - agent_1 (2,12) linked; agent_2 (2,25) is 13 from
    # agent_1: its own network. Step 1: agent_0 discovers 5 -> d_01 = d_02 = 5.
    env = make([(2, 2), (2, 12), (2, 25)], n=28, case=4)
    step(env, UP, STAY, STAY)
    _, rewards, _, _, infos = step(env, COMM, COMM, COMM)
    # p_0 = (w_1 q_1 5 + w_2 q_2 5) / (2 * 784) + 0.8 with q_2 = 0 -> 5/1568 + 0.8
    assert infos["agent_0"]["reward_terms"]["p"] == pytest.approx(5 / 1568 + 0.8)
    assert infos["agent_2"]["comm_gain"] == 0 and rewards["agent_2"] == pytest.approx(0.0)


def test_r_bou_on_each_edge_of_the_ring_and_not_inside() -> None:
    # Case 1, every agent stays and discovers nothing: r_rep -1, r_ndi -0.2, and r_bou -1 on
    # the outermost ring (bottom y=0, top y=9, left x=0, right x=9; a corner counts once).
    starts = [(0, 5), (9, 5), (5, 0), (5, 9), (0, 0), (9, 9), (1, 1), (8, 8), (1, 5)]
    env = make(starts, case=1)
    _, rewards, _, _, infos = step(env, *([STAY] * len(starts)))
    expected = [-2.2] * 6 + [-1.2] * 3
    assert [rewards[a] for a in env.possible_agents] == pytest.approx(expected)
    assert [infos[a]["reward_terms"]["r_bou"] for a in env.possible_agents] == [-1.0] * 6 + [0.0] * 3


@pytest.mark.parametrize("helper_x,new_cells,expected", [
    (5, 3, 3 / 9),  # 3/9 = 0.333 >= 0.3: no r_ndi
    (4, 2, 2 / 9 - 0.2),  # 2/9 = 0.222 < 0.3: r_ndi = -0.2
])
def test_r_ndi_threshold_at_r_exp_0_3(helper_x: int, new_cells: int, expected: float) -> None:
    # agent_1 at (7, helper_x) knows rows 5..9 x cols helper_x-2..helper_x+2; a merge gives it to
    # agent_0 at (2,2). agent_0 then moves up to (3,2): of row 5 cols 0..4, cols 3..4 (or
    # 2..4) are already known, leaving 3 (or 2) new cells.
    env = make([(2, 2), (7, helper_x)], case=1)
    step(env, COMM, COMM)
    _, rewards, _, _, infos = step(env, UP, STAY)
    assert infos["agent_0"]["discovered"] == new_cells
    assert infos["agent_0"]["reward_terms"]["r_exp"] == pytest.approx(new_cells / E_MAX)
    assert rewards["agent_0"] == pytest.approx(expected)


# --- moves ----------------------------------------------------------------------------------


@pytest.mark.parametrize("starts", [
    [(5, 7), (5, 8), (5, 9)],  # agent_0 follows agent_1 follows agent_2
    [(5, 9), (5, 8), (5, 7)],  # same chain, indices reversed (order of resolution)
])
def test_chain_behind_a_blocked_head_fails_entirely(starts: list[tuple[int, int]]) -> None:
    # All move right; the head at x=9 would leave the map, so it stays, which blocks the next,
    # which blocks the last: three collisions, three r_col.
    env = make(starts)
    _, rewards, _, _, infos = step(env, RIGHT, RIGHT, RIGHT)
    assert list(env.positions.values()) == starts
    assert all(infos[a]["collided"] for a in env.possible_agents)
    assert list(rewards.values()) == [-10.0] * 3


def test_chain_with_a_free_head_moves_and_a_chain_onto_a_stayer_fails() -> None:
    env = make([(5, 5), (5, 6), (5, 7)])
    step(env, RIGHT, RIGHT, RIGHT)  # a conga line: each enters the cell the next one leaves
    assert list(env.positions.values()) == [(5, 6), (5, 7), (5, 8)]
    env = make([(5, 5), (5, 6), (5, 7)])
    _, rewards, _, _, infos = step(env, RIGHT, RIGHT, STAY)
    assert list(env.positions.values()) == [(5, 5), (5, 6), (5, 7)]
    assert [infos[a]["collided"] for a in env.possible_agents] == [True, True, False]
    assert rewards["agent_2"] == pytest.approx(-1.0 - 0.2)  # r_rep + r_ndi, not r_col


def test_two_followers_into_one_vacated_cell_both_fail_while_the_leader_moves() -> None:
    # agent_1 leaves (5,5) upward; agent_0 (from the left) and agent_2 (from below) both aim
    # at (5,5): they end on one cell, so both fail; the leader's move succeeds.
    env = make([(5, 4), (5, 5), (4, 5)])
    _, _, _, _, infos = step(env, RIGHT, UP, UP)
    assert list(env.positions.values()) == [(5, 4), (6, 5), (4, 5)]
    assert [infos[a]["collided"] for a in env.possible_agents] == [True, False, True]


# --- transmission map and masks -------------------------------------------------------------


def test_transmission_map_when_agents_share_neither_square_and_after_links_change() -> None:
    # (0,0) and (0,11): Chebyshev 11 > 10, each outside the other's square.
    env = make([(0, 0), (0, 11)], n=25)
    assert not env.links.any() and env.networks["agent_0"] != env.networks["agent_1"]
    tm0, tm1 = env.transmission_map("agent_0"), env.transmission_map("agent_1")
    assert 2 not in tm0 and 2 not in tm1
    assert tm0[0, 11] == 0 and tm1[0, 0] == 0  # the other is just outside
    assert tm0[0, 0] == 3 and tm1[0, 11] == 3
    assert int((tm0 > 0).sum()) == 11 * 11  # rows 0..10 x cols 0..10
    assert int((tm1 > 0).sum()) == 11 * 21  # rows 0..10 x cols 1..21
    step(env, STAY, LEFT)  # agent_1 -> (0,10): now linked
    tm0 = env.transmission_map("agent_0")
    assert tm0[0, 10] == 2 and env.transmission_map("agent_1")[0, 0] == 2
    step(env, STAY, RIGHT)  # back to (0,11): the old mark must be cleared
    tm0, tm1 = env.transmission_map("agent_0"), env.transmission_map("agent_1")
    assert tm0[0, 10] == 1 and 2 not in tm0
    # agent_1's own square moved right: col 0 left it, col 21 joined it
    assert tm1[0, 0] == 0 and tm1[5, 21] == 1 and tm1[5, 22] == 0
    pos = np.array(list(env.positions.values()))
    for k in range(2):
        ref = transmission_map(25, pos, k, direct_links(pos, 10), 10)
        assert (env.transmission_map(env.possible_agents[k]) == ref).all()


def test_mask_uses_the_merged_map_and_only_adjacent_cells() -> None:
    # An obstacle at (5,5) seen only by agent_1 at (7,7) (window rows 5..9 x cols 5..9).
    # After the merge agent_0 at (2,2) knows it (Chebyshev 3: not adjacent, nothing masked).
    # With a 5x5 window an adjacent obstacle is always in the agent's own window, so a merge
    # can never be the only source of a masked move; the mask must still be the merged map's.
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[5, 5] = 1
    env = make([(2, 2), (7, 7)], arena=arena)
    obs, _, _, _, _ = step(env, COMM, COMM)
    assert env.collaborative_map("agent_0")[5, 5] == OCCUPIED
    assert env.agent_specific_map("agent_0")[5, 5] == UNKNOWN
    assert obs["agent_0"]["action_mask"].tolist() == [1] * 10
    obs, _, _, _, _ = step(env, UP_RIGHT, STAY)  # (3,3)
    obs, _, _, _, _ = step(env, UP_RIGHT, STAY)  # (4,4): (5,5) is the up-right neighbour
    assert env.positions["agent_0"] == (4, 4)
    assert obs["agent_0"]["action_mask"].tolist() == [1, 0, 1, 1, 1, 1, 1, 1, 1, 1]
    ref = action_mask_from_map(env.collaborative_map("agent_0"), 4, 4)
    assert (obs["agent_0"]["action_mask"] == ref).all()


# --- episode end ----------------------------------------------------------------------------


@pytest.mark.parametrize("target", [0.5, 50 / 95])
def test_termination_counts_free_cells_and_fires_exactly_at_the_target(target: float) -> None:
    # Obstacles: row 9, cols 5..9 (5 cells) -> 95 free cells. agent_0 (2,2): 25 free;
    # agent_1 (7,7): window rows 5..9 x cols 5..9 = 25 cells, 5 occupied -> 20 free.
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[9, 5:] = 1
    env = make([(2, 2), (7, 7)], arena=arena, coverage_target=target, max_steps=2)
    _, _, term, trunc, infos = step(env, COMM, COMM)
    # 45 free known of 95 = 0.4737 < 0.5 (the known share of all cells, 50/100 = 0.5, as in
    # Alg. 5's rho, would already end it at target 0.5; docs/design.md follows §5.1: free cells).
    assert infos["agent_0"]["coverage"] == pytest.approx(45 / 95)
    assert not any(term.values()) and not any(trunc.values())
    _, _, term, trunc, infos = step(env, UP, STAY)  # row 5 cols 0..4: 5 free -> 50/95 = 0.526
    assert env.team_coverage == pytest.approx(50 / 95)
    # reaching the target on the max_steps step is a termination, not a truncation
    assert all(term.values()) and not any(trunc.values())
    assert env.agents == []


def test_no_termination_one_cell_below_the_target() -> None:
    # 10x10 empty, target 0.3 = 30 of 100 free cells. agent_0 (2,2) 25 cells, one move up
    # -> 30: terminates; with target 0.31 it must not.
    for target, ends in ((0.3, True), (0.31, False)):
        env = make([(2, 2), (7, 8)], coverage_target=target)  # agent_1 window rows 5..9 x 6..9
        _, _, term, _, _ = step(env, UP, STAY)
        assert env.coverage["agent_0"] == pytest.approx(0.30)
        assert all(term.values()) is ends, target


# --- infos contract -------------------------------------------------------------------------

INFO_KEYS = {"coverage", "discovered", "comm_gain", "network", "collided", "action",
             "merged_with", "reward_terms"}
TERM_KEYS = {"r_exp", "r_com", "p", "r_rep", "r_bou", "r_ndi", "r_col"}


def test_infos_keys_and_types_at_reset_and_step() -> None:
    env = ExplorationEnv(EnvConfig(grid_size=10, n_agents=2, study_case=2))
    _, infos = env.reset(seed=0, options={"arena": np.zeros((10, 10)), "starts": [(5, 9), (2, 2)]})
    assert set(infos) == {"agent_0", "agent_1"}
    for a in infos:
        assert INFO_KEYS <= set(infos[a])
        assert infos[a]["discovered"] == 0 and infos[a]["comm_gain"] == 0
        assert infos[a]["collided"] is False and infos[a]["merged_with"] == []
    assert infos["agent_0"]["coverage"] == pytest.approx(15 / 100)  # cols 7..9 x rows 3..7
    _, rewards, _, _, infos = env.step({"agent_0": RIGHT, "agent_1": COMM})
    for a in infos:
        i = infos[a]
        assert INFO_KEYS <= set(i) and set(i["reward_terms"]) == TERM_KEYS
        assert isinstance(i["collided"], bool) and isinstance(i["action"], int)
        assert isinstance(i["discovered"], int) and isinstance(i["comm_gain"], int)
        assert isinstance(i["network"], int) and isinstance(i["coverage"], float)
        assert isinstance(i["merged_with"], list)
        assert all(isinstance(v, float) for v in i["reward_terms"].values())
    assert infos["agent_0"]["collided"] is True and infos["agent_0"]["action"] == RIGHT
    assert infos["agent_1"]["action"] == COMM
    assert rewards["agent_0"] == -10.0
    # agent_1 communicated alone: w = 1 but no partner -> r_com 0; r_exp 0 -> -0.2
    assert infos["agent_1"]["reward_terms"]["r_com"] == 0.0
    assert rewards["agent_1"] == pytest.approx(-0.2)


# --- global state ---------------------------------------------------------------------------


def test_state_union_lets_occupied_win_a_disagreement() -> None:
    # Grid maps never disagree, but the TurtleBot core (sensed maps) inherits this state():
    # forge a disagreement in one cell and an unknown-vs-free cell next to it.
    from explore_viz.env import BatchedExplorationEnv

    core = BatchedExplorationEnv(EnvConfig(grid_size=10, n_agents=2), num_envs=1, seed=0)
    core.reset(arenas=[np.zeros((10, 10), dtype=np.uint8)], starts=[[(2, 2), (7, 7)]])
    core.maps[0, 0, 1, 9, 0] = FREE
    core.maps[0, 1, 1, 9, 0] = OCCUPIED
    s = core.state()[0]
    assert s[0, 2, 2] == FREE and s[0, 0, 9] == UNKNOWN  # sanity: known free, unknown
    assert s[0, 9, 0] == OCCUPIED  # merge_maps' rule: occupied wins
