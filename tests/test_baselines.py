"""The classical baselines: coordinated frontier exploration and the comm-period specs."""

from __future__ import annotations

import numpy as np
import pytest

from explore_viz.env import EnvConfig
from explore_viz.env.grid import COMM, FREE, MOVES, OCCUPIED, TM_INSIDE, TM_LINKED_AGENT, TM_SELF, UNKNOWN
from explore_viz.errors import UserError
from explore_viz.learn.baselines import (CoordinatedBatch, FrontierBatch, _coordinated_moves, _first_moves,
                                        coordinated_first_moves)
from explore_viz.learn.policy import BUILTIN, available_policies, baseline_spec, is_baseline, load_policy

from episode_helpers import targets_reached


def corridor_observation() -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Two linked agents side by side in a known corridor (rows 6-8, x 2..12 free), unknown beyond
    both ends: frontier cells at x = 2 (4 moves away) and x = 12 (6 moves away) for both."""
    n = 15
    coll = np.full((n, n), OCCUPIED, dtype=np.uint8)
    coll[6:9, 2:13] = FREE
    coll[6:9, :2] = UNKNOWN
    coll[6:9, 13:] = UNKNOWN
    agents = [(6, 6), (7, 6)]
    obs = np.zeros((1, 2, 3, n, n), dtype=np.uint8)
    for k, (y, x) in enumerate(agents):
        obs[0, k, 0] = coll
        obs[0, k, 1] = coll
        obs[0, k, 2] = TM_INSIDE
        other = agents[1 - k]
        obs[0, k, 2][other] = TM_LINKED_AGENT
        obs[0, k, 2][y, x] = TM_SELF
    masks = np.ones((1, 2, 10), dtype=np.int8)
    return obs, masks, agents


def heading(actions: np.ndarray) -> list[int]:
    """dx of each agent's move (-1 west, +1 east)."""
    return [int(MOVES[a, 1]) for a in actions]


def test_frontier_sends_both_one_way_and_coordinated_splits_them() -> None:
    obs, masks, _ = corridor_observation()
    for seed in range(5):
        frontier = FrontierBatch(1, 2, seed=seed).act(obs, masks)[0]
        assert heading(frontier) == [-1, -1]
        coordinated = CoordinatedBatch(1, 2, seed=seed).act(obs, masks)[0]
        # robots in cell-index order: (6, 6) takes the nearer west frontier, (7, 6) the east one
        assert heading(coordinated) == [-1, 1]


def test_the_experts_action_distribution_is_what_they_draw_from() -> None:
    obs, masks, _ = corridor_observation()
    expert = CoordinatedBatch(1, 2, seed=0, comm_every=2)
    actions = expert.act(obs, masks)[0]
    dist = expert.last_distribution[0]
    assert np.allclose(dist.sum(axis=1), 1.0)
    for k, dx in enumerate([-1, 1]):  # its target's side (see the test above)
        support = np.flatnonzero(dist[k])
        assert dist[k, actions[k]] > 0 and all(a < 8 and MOVES[a, 1] == dx for a in support)
        assert np.allclose(dist[k, support], 1.0 / support.size)
    # (6, 6) in the corridor's top row: W and SW both start 4-move paths; NW is a wall
    assert set(np.flatnonzero(dist[0])) == {a for a in range(8) if tuple(MOVES[a]) in ((0, -1), (1, -1))}
    assert expert.act(obs, masks)[0].tolist() == [COMM, COMM]  # comm is due on the 2nd step
    assert np.array_equal(expert.last_distribution[0], np.eye(10)[[COMM, COMM]])
    trans = obs[0, :, 2]
    assert np.array_equal(coordinated_first_moves(obs[0, :, 1], trans),
                          _coordinated_moves(np.ascontiguousarray(obs[0, :, 1]), trans, MOVES, 0.05, 10.0))


def test_coordinated_without_comm_still_splits_and_never_communicates() -> None:
    obs, masks, _ = corridor_observation()
    policy = CoordinatedBatch(1, 2, comm_every=None)
    for _ in range(12):
        actions = policy.act(obs, masks)[0]
        assert COMM not in actions.tolist()
    periodic = FrontierBatch(1, 2, comm_every=2)
    assert [int(periodic.act(obs, masks)[0, 0]) == COMM for _ in range(4)] == [False, True, False, True]
    with pytest.raises(ValueError, match="comm_every"):
        FrontierBatch(1, 2, comm_every=0)


def test_coordinated_alone_heads_for_a_nearest_frontier() -> None:
    # With no linked agent the assignment is the nearest frontier: its first moves are among the
    # nearest-frontier moves of the frontier baseline's BFS.
    rng = np.random.default_rng(0)
    n, M = 20, 60
    coll = rng.choice([FREE, OCCUPIED, UNKNOWN], p=[0.6, 0.15, 0.25], size=(M, n, n)).astype(np.uint8)
    py, px = rng.integers(0, n, M), rng.integers(0, n, M)
    for m in range(M):  # the agent's own detection window is known, as in the env
        win = coll[m, max(0, py[m] - 2): py[m] + 3, max(0, px[m] - 2): px[m] + 3]
        win[win == UNKNOWN] = FREE
    coll[np.arange(M), py, px] = FREE
    trans = np.full((M, n, n), TM_INSIDE, dtype=np.uint8)
    trans[np.arange(M), py, px] = TM_SELF
    nearest = _first_moves(coll, py, px, MOVES)
    alone = _coordinated_moves(coll, trans, MOVES, 0.05, 10.0)
    assert ((alone & ~nearest) == 0).all()
    assert ((alone == 0) == (nearest == 0)).all()
    assert (alone != 0).sum() > M // 2


@pytest.mark.parametrize("generator", ["rooms", "rectangles"])
def test_coordinated_explores_generated_arenas(generator: str) -> None:
    c = EnvConfig(arena_generator=generator, max_steps=1000)
    assert targets_reached("coordinated", c, [2_100_000 + j for j in range(3)]).all()


def test_baseline_specs() -> None:
    assert "coordinated" in BUILTIN and "coordinated" in available_policies(None)
    assert baseline_spec("coordinated") == ("coordinated", {})
    assert baseline_spec("frontier:comm=2") == ("frontier", {"comm_every": 2})
    assert baseline_spec("coordinated:comm=never") == ("coordinated", {"comm_every": None})
    assert baseline_spec("policies/case4") is None and not is_baseline("policies/case4")
    for bad in ("frontier:comm=0", "frontier:comm=x", "frontier:speed=2", "random:comm=2", "frontier:comm"):
        with pytest.raises(UserError, match="policy"):
            baseline_spec(bad)
    p = load_policy("coordinated:comm=20", EnvConfig())
    assert p.name == "coordinated:comm=20" and p.comm_every == 20
    assert load_policy("coordinated").comm_every == 5 and load_policy("frontier:comm=never").comm_every is None


def test_pareto_front_hand_worked() -> None:
    from explore_viz.env.metrics import pareto_front

    # (comm, steps): (0, 500) and (5, 200) and (20, 180) trade off; (10, 300) is beaten by (5, 200);
    # (30, 180) ties (20, 180) on steps but spends more; a NaN point is never on the front.
    points = [(0, 500), (10, 300), (5, 200), (20, 180), (30, 180), (1, float("nan"))]
    assert pareto_front(points) == [0, 2, 3]
    assert pareto_front([]) == []


class CommOnlyAgent0:
    """agent_0 takes comm every step, the others stay."""

    def reset(self, envs: np.ndarray | None = None) -> None:
        pass

    def act_batch(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        actions = np.full(obs.shape[:2], 8, dtype=np.int64)
        actions[:, 0] = COMM
        return actions


def test_episodes_count_comm_actions_per_agent() -> None:
    from explore_viz.learn.evaluate import Task, run_block

    c = EnvConfig(grid_size=20, max_steps=7)
    rs = run_block(CommOnlyAgent0(), c, [Task(0, 5), Task(1, 6), Task(2, 7)])
    assert [r.steps_run for r in rs] == [7, 7, 7] and not any(r.reached for r in rs)
    assert [r.comm_per_agent for r in rs] == [7 / 4] * 3
    from explore_viz.env.metrics import summarize

    assert summarize(rs)["comm_per_agent_mean"] == 7 / 4


def test_evaluate_writes_the_pareto_plot_with_the_classical_curve(tmp_path) -> None:
    import csv

    from explore_viz.learn.evaluate import EvaluateArgs, run_evaluate
    from explore_viz.learn.pareto import pareto_baseline_specs

    out = tmp_path / "eval"
    args = EvaluateArgs(policy=["random", "coordinated"], episodes=2, seed=1, out=out, max_steps=60,
                        grid_size=12, agents=2, num_envs=2, pareto_baselines=True)
    assert run_evaluate(args) == 0
    assert (out / "pareto.png").stat().st_size > 0
    with open(out / "pareto.csv") as fh:
        rows = {r["policy"]: r for r in csv.DictReader(fh)}
    curve = [s for specs in pareto_baseline_specs().values() for s in specs]
    assert len(curve) == 12 and "frontier:comm=never" in curve and "coordinated:comm=20" in curve
    assert set(rows) == set(curve) | {"random", "coordinated"}
    assert float(rows["frontier:comm=never"]["comm_per_agent_mean"]) == 0
    assert float(rows["coordinated:comm=5"]["comm_per_agent_mean"]) == float(rows["coordinated"]["comm_per_agent_mean"])
    assert float(rows["random"]["comm_per_agent_mean"]) > 0  # comm is one of the allowed actions
