"""Geodesic feature planes (explore_viz/learn/features.py) and the ``geodesic`` actor."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from explore_viz.env import BatchedExplorationEnv, EnvConfig
from explore_viz.env.grid import COMM, MOVES
from explore_viz.learn.baselines import FrontierBatch, coordinated_first_moves, frontier_distance
from explore_viz.learn.bench_features import frontier_samples
from explore_viz.learn.memory import CLOCK_CAP, COMM_PHASES, MEMORY_SIZE, CommClock
from explore_viz.learn.policy import NetworkPolicy
from explore_viz.learn.features import (COARSE_GEODESIC_NAMES, DISTANCE_CAP, PLANE_NAMES, UNREACHED, VECTOR_NAMES,
                                        geodesic_codes, geodesic_distances, geodesic_inputs, pooled_value_counts)
from explore_viz.learn.networks import (MASKED_LOGIT, build_actor, build_critic, egocentric_crop, local_planes,
                                        n_parameters, own_positions)
from explore_viz.learn.policy import load_actors, load_policy, save_policy_folder

F, O, U = 0, 1, 2
X = UNREACHED
# Rows are y. Two frontier cells, (0, 3) and (2, 3), next to the unknown columns 4-5; the obstacle
# at (1, 1) blocks the diagonals (1, 0) <-> (0, 1) and (1, 0) <-> (2, 1); the free rows 4-5 are
# walled off by row 3 and have no unknown neighbour.
MAP = np.array([
    [F, F, F, F, U, U],
    [F, O, F, O, U, U],
    [F, F, F, F, U, U],
    [O, O, O, O, O, O],
    [F, F, F, F, F, F],
    [F, F, F, F, F, F],
], dtype=np.uint8)
D_FRONTIER = np.array([
    [3, 2, 1, 0, X, X],
    [4, X, 2, X, X, X],
    [3, 2, 1, 0, X, X],
    [X, X, X, X, X, X],
    [X, X, X, X, X, X],
    [X, X, X, X, X, X],
])
D_SELF_FROM_1_0 = np.array([
    [1, 2, 3, 4, X, X],
    [0, X, 4, X, X, X],
    [1, 2, 3, 4, X, X],
    [X, X, X, X, X, X],
    [X, X, X, X, X, X],
    [X, X, X, X, X, X],
])
UP, DOWN = 0, 4  # MOVES[0] = (+1, 0), MOVES[4] = (-1, 0)


def observation(coll: np.ndarray, agent: tuple[int, int], linked: tuple[tuple[int, int], ...] = ()) -> np.ndarray:
    """One raw observation uint8 [3, n, n]: own map = collaborative map, agent's cell marked 3."""
    n = coll.shape[0]
    obs = np.zeros((3, n, n), dtype=np.uint8)
    obs[0] = coll
    obs[1] = coll
    obs[2, max(0, agent[0] - 2): agent[0] + 3, max(0, agent[1] - 2): agent[1] + 3] = 1
    for y, x in linked:
        obs[2, y, x] = 2
    obs[2, agent[0], agent[1]] = 3
    return obs


def test_hand_worked_distances_and_first_moves() -> None:
    d_front, d_self, bits = geodesic_distances(observation(MAP, (1, 0))[None])
    assert np.array_equal(d_front[0], D_FRONTIER)
    assert np.array_equal(d_self[0], D_SELF_FROM_1_0)
    # Up and down both reach a frontier in 4 moves; the diagonals (1, 0) -> (2, 1) / (0, 1) would
    # be 3 but cut the obstacle's corner; right is the obstacle.
    assert bits[0] == (1 << UP) | (1 << DOWN)


def test_on_a_frontier_and_no_frontier_left() -> None:
    known = np.where(MAP == U, O, MAP).astype(np.uint8)
    obs = np.stack([observation(MAP, (0, 3)), observation(known, (1, 0)), observation(MAP, (4, 2))])
    d_front, d_self, bits = geodesic_distances(obs)
    assert list(bits) == [0, 0, 0]  # on a frontier / none left / none reachable
    assert np.array_equal(d_front[0], D_FRONTIER)
    assert (d_front[1] == X).all()
    assert d_self[2, 4:].min() == 0 and (d_self[2, :4] == X).all()  # the walled-off rows only
    _, vector = geodesic_inputs(obs, 5)
    v = {name: vector[:, k] for k, name in enumerate(VECTOR_NAMES)}
    assert list(v["on_frontier"]) == [1, 0, 0] and list(v["no_frontier"]) == [0, 1, 1]
    assert list(v["d_nearest"]) == [0, DISTANCE_CAP, DISTANCE_CAP]


def test_egocentric_planes_of_the_hand_worked_map() -> None:
    obs = observation(MAP, (1, 0), linked=((2, 2),))
    planes, vector = geodesic_inputs(obs[None], 5)
    p = {name: planes[0, k] for k, name in enumerate(PLANE_NAMES)}
    n = MAP.shape[0]
    # crop cell (i, j) is map cell (1 - 2 + i, 0 - 2 + j): the agent at the centre (2, 2)
    assert p["d_frontier"][2, 2] == pytest.approx(4 / n) and p["d_self"][2, 2] == 0
    assert p["d_frontier"][3, 2] == pytest.approx(3 / n)  # map (2, 0)
    assert p["d_frontier"][2, 3] == DISTANCE_CAP  # map (1, 1), an obstacle
    assert (p["off_map"][:, :2] == 1).all() and (p["off_map"][0] == 1).all() and p["off_map"][1:, 2:].sum() == 0
    assert (p["d_frontier"][p["off_map"] == 1] == DISTANCE_CAP).all()
    assert p["linked_agent"][3, 4] == 1 and p["linked_agent"].sum() == 1  # map (2, 2)
    assert p["frontier"].sum() == 0  # (0, 3) and (2, 3) lie outside this 5x5 window
    planes7, _ = geodesic_inputs(obs[None], 7)
    route = planes7[0, PLANE_NAMES.index("route")]
    # every free cell of the upper region except (1, 2) lies on a shortest route to a frontier
    on_route = np.zeros_like(MAP, dtype=bool)
    on_route[:3, :4] = (D_FRONTIER[:3, :4] >= 0) & (D_FRONTIER[:3, :4] + D_SELF_FROM_1_0[:3, :4] == 4)
    assert on_route.sum() == 9 and not on_route[1, 2]
    assert np.array_equal(route[2:5, 3:7], on_route[:3, :4])
    assert route.sum() == 9
    assert list(vector[0, :8]) == [1, 0, 0, 0, 1, 0, 0, 0]
    # the one-hot map planes are compact's (its self plane aside)
    t = torch.from_numpy(obs[None])
    ys, xs = own_positions(t)
    compact = local_planes(egocentric_crop(t, ys, xs, 5))[0].numpy()
    for name, k in (("free", 0), ("occupied", 1), ("unknown", 2), ("own_known", 3), ("comm_square", 4),
                    ("linked_agent", 5), ("off_map", 7)):
        assert np.array_equal(p[name], compact[k]), name


def test_frontier_distance_and_first_moves_agree_with_the_frontier_baseline() -> None:
    n, B, N = 20, 4, 3
    env = BatchedExplorationEnv(EnvConfig(grid_size=n, n_agents=N), num_envs=B, autoreset=True)
    obs, masks = env.reset(seed=3)
    expert = FrontierBatch(B, N, seed=0, comm_every=10**9)  # never comm
    checked = 0
    for _ in range(40):
        flat = obs.reshape(B * N, 3, n, n)
        d_front, _, bits = geodesic_distances(flat)
        coll = flat[:, 1]
        # a non-free target is never reached, so the baseline's BFS grows over the whole map
        target = (coll != 0).reshape(B * N, -1).argmax(axis=1)
        assert np.array_equal(d_front, frontier_distance(coll, target // n, target % n))
        # Wherever the baseline moves toward a frontier (a first move is allowed, not onto a linked
        # agent, and its last move did not fail), its move is one of the first moves.
        pos = np.stack(own_positions(torch.from_numpy(flat)), axis=1).reshape(B, N, 2)
        tried = (expert.last_action >= 0) & (expert.last_action < 8)
        stuck = (tried & (pos == expert.last_pos).all(axis=-1)).reshape(-1)
        target_y = np.clip(pos.reshape(-1, 1, 2)[..., 0] + MOVES[:, 0], 0, n - 1)
        target_x = np.clip(pos.reshape(-1, 1, 2)[..., 1] + MOVES[:, 1], 0, n - 1)
        linked = flat[np.arange(B * N)[:, None], 2, target_y, target_x] == 2
        first = ((bits[:, None] >> np.arange(8, dtype=np.uint8)) & 1).astype(bool)
        closer = first & masks.reshape(B * N, 10)[:, :8].astype(bool) & ~linked
        actions = expert.act(obs, masks).reshape(-1)
        toward = closer.any(axis=1) & ~stuck
        assert closer[toward, actions[toward]].all()
        checked += int(toward.sum())
        obs, masks, *_ = env.step(actions.reshape(B, N))
    assert checked > 200


def test_geodesic_actor_masks_saves_and_loads(tmp_path) -> None:
    config = EnvConfig(grid_size=12, n_agents=2, max_steps=10)
    actors = [build_actor("geodesic", 12) for _ in range(2)]
    assert n_parameters(build_actor("geodesic", 50)) < 0.5e6
    assert build_critic("geodesic", 12, 1, 2)(torch.zeros(3, 3, 12, 12, dtype=torch.uint8)).shape == (3, 1)
    env = BatchedExplorationEnv(config, num_envs=3, autoreset=True)
    obs, masks = env.reset(seed=0)
    o = torch.from_numpy(obs[:, 0].copy())
    m = torch.from_numpy(masks[:, 0].copy())
    m[:, 3] = 0
    with torch.no_grad():
        logits = actors[0](o, m)
    assert logits.shape == (3, 10) and (logits[:, 3] == MASKED_LOGIT).all()
    save_policy_folder(tmp_path / "pol", actors, "geodesic", config)
    loaded, meta = load_actors(tmp_path / "pol", config)
    assert meta["arch"] == "geodesic"
    with torch.no_grad():
        assert torch.equal(loaded[0](o, m), logits)
        assert torch.equal(loaded[1](o, m), actors[1](o, m))
    actions = load_policy(tmp_path / "pol", config, deterministic=True).act_batch(obs, masks)
    assert actions.shape == (3, 2) and (masks[np.arange(3)[:, None], np.arange(2), actions] == 1).all()


def test_bad_observation_shape_is_refused() -> None:
    with pytest.raises(ValueError, match=r"uint8 \[B, 3, n, n\]"):
        geodesic_distances(np.zeros((3, 6, 6), dtype=np.uint8))


def test_frontier_samples_count_ties_only_on_steps_toward_a_frontier() -> None:
    data = frontier_samples(EnvConfig(grid_size=12, n_agents=2), num_envs=2, steps=15, seed=1)
    rows = np.arange(len(data["labels"]))
    assert data["correct"][rows, data["labels"]].all()  # the baseline's own action is always right
    toward = data["toward"]
    assert toward.any() and (~toward).any()
    assert (data["correct"][~toward].sum(axis=1) == 1).all()  # comm, random steps: only itself
    assert not data["correct"][toward, 8:].any()  # a tie set holds moves only
    assert (data["distance"][toward] > 0).all()


def test_encoded_geodesic_inputs_give_the_same_actor_outputs() -> None:
    env = BatchedExplorationEnv(EnvConfig(grid_size=20, n_agents=2), num_envs=3)
    obs, masks = env.reset(seed=3)
    for _ in range(5):
        obs, masks, *_ = env.step(np.random.default_rng(1).integers(0, 8, (3, 2)))
    o, m = torch.from_numpy(obs.reshape(6, 3, 20, 20)), torch.from_numpy(masks.reshape(6, 10))
    for arch in ("geodesic", "geodesic_small"):
        actor = build_actor(arch, 20)
        codes, vector, coarse = actor.encode(o)
        planes, vector_ref = geodesic_inputs(obs.reshape(6, 3, 20, 20), actor.spec.window)
        assert codes.dtype == torch.uint8 and torch.equal(vector, torch.from_numpy(vector_ref))
        assert torch.equal(codes.float() / actor.plane_divisor, torch.from_numpy(planes))
        assert torch.allclose(actor.forward_encoded((codes, vector, coarse), m), actor(o, m))
    assigned = build_actor("assigned_small", 20)
    codes, vector, _ = assigned.encode(o)
    bits = coordinated_first_moves(obs.reshape(6, 3, 20, 20)[:, 1], obs.reshape(6, 3, 20, 20)[:, 2])
    assert torch.equal(vector[:, :11], actor.encode(o)[1])  # geodesic_small's vector, then the bits
    assert vector[:, 11:19].tolist() == [[(int(b) >> a) & 1 for a in range(8)] for b in bits]
    linked = (obs.reshape(6, 3, 400)[:, 2] == 2).sum(axis=1)
    assert vector[:, 19].tolist() == (linked > 0).tolist() and vector[:, 20].tolist() == (linked / 4).tolist()
    known = (obs.reshape(6, 3, 400)[:, 1] != 2).mean(axis=1)
    assert np.allclose(vector[:, 23].numpy(), known) and (vector[:, 22] <= vector[:, 23]).all()
    assert assigned(o, m).shape == (6, 10)
    old_layout = build_actor("geodesic", 20)
    assert old_layout.encode(o)[2].shape == (6, 4 * 10 * 10)  # compact's coarse summary, as before


def test_coarse_geodesic_planes_of_the_hand_worked_map() -> None:
    obs = observation(MAP, (1, 0))
    _, _, coarse = geodesic_codes(obs[None], 5, coarse=3)  # 2 x 2 blocks
    c = dict(zip(COARSE_GEODESIC_NAMES, coarse[0]))
    n = MAP.shape[0]
    assert c["occupied"][0, 0] == 0.25 and c["occupied"][1, 0] == 0.5  # (1, 1); (3, 0), (3, 1)
    assert c["unknown"][0, 2] == 1 and c["own_known"][0, 2] == 0 and c["own_known"][0, 0] == 1
    assert c["self"][0, 0] == 0.25 and c["self"].sum() == 0.25
    expected = np.zeros((3, 3))
    expected[0, 1] = expected[1, 1] = 0.25  # the frontier cells (0, 3) and (2, 3)
    assert np.array_equal(c["frontier"], expected)
    d = c["d_self_to_frontier"]
    assert d[0, 1] == pytest.approx(4 / n) and d[1, 1] == pytest.approx(4 / n)
    assert (d[expected == 0] == DISTANCE_CAP).all()
    with pytest.raises(ValueError, match="coarse"):
        geodesic_codes(obs[None], 5, coarse=7)


def test_pooled_value_counts_by_hand() -> None:
    state = np.array([[[[0, 1, 2, 2], [0, 0, 5, 2], [1, 1, 1, 1], [0, 2, 1, 1]]]], dtype=np.uint8)
    counts = pooled_value_counts(state, 3, 2)  # 5 counts as 2 (the last value)
    assert counts.shape == (1, 3, 2, 2)
    assert counts[0, :, 0, 0].tolist() == [3, 1, 0] and counts[0, :, 0, 1].tolist() == [0, 0, 4]
    assert counts[0, :, 1, 0].tolist() == [1, 2, 1] and counts[0, :, 1, 1].tolist() == [0, 4, 0]
    critic = build_critic("geodesic_small", 12, 1, 2)
    s = torch.randint(0, 4, (3, 3, 12, 12), dtype=torch.uint8)
    assert critic.encode(s).shape == (3, 9, 3, 3) and torch.equal(critic(s), critic.forward_encoded(critic.encode(s)))


def test_the_comm_clock_counts_steps_since_each_agents_last_comm() -> None:
    clock = CommClock(2, 2)
    assert clock.since.tolist() == [[CLOCK_CAP] * 2] * 2  # no comm yet
    clock.update(np.array([[COMM, 0], [COMM, COMM]]))
    clock.update(np.array([[3, COMM], [8, COMM]]))
    assert clock.since.tolist() == [[1, 0], [1, 0]]
    for _ in range(10):
        clock.update(np.zeros((2, 2), dtype=np.int64))
    assert clock.since.tolist() == [[CLOCK_CAP] * 2] * 2  # capped
    clock.update(np.array([[COMM, 0], [COMM, 0]]))
    clock.reset(np.array([1]))
    assert clock.since.tolist() == [[0, CLOCK_CAP], [CLOCK_CAP, CLOCK_CAP]]
    assert clock.step.tolist() == [[13, 13], [0, 0]]
    features = clock.features()
    assert np.flatnonzero(features[0, 0]).tolist() == [13 % COMM_PHASES, COMM_PHASES + 0]
    assert np.flatnonzero(features[1, 1]).tolist() == [0, COMM_PHASES + CLOCK_CAP] and features.shape[-1] == MEMORY_SIZE


def test_a_policy_with_memory_feeds_its_actors_its_own_comm_clock() -> None:
    """NetworkPolicy keeps one clock per env and agent: the same actor, given the clock by hand,
    gives the same logits; reset() clears one env's clock."""
    env = BatchedExplorationEnv(EnvConfig(grid_size=20, n_agents=2), num_envs=2)
    obs, masks = env.reset(seed=5)
    actors = [build_actor("assigned_small", 20) for _ in range(2)]
    with torch.no_grad():
        actors[0].head.bias[COMM] = 100.0  # agent 0 always communicates: its clock stays at 0
    policy = NetworkPolicy(actors, "assigned_small", deterministic=True)
    clock = CommClock(2, 2)
    for _ in range(4):
        o, m = torch.from_numpy(obs), torch.from_numpy(masks)
        mem = torch.from_numpy(clock.features())
        with torch.no_grad():
            expected = np.stack([actors[k](o[:, k], m[:, k], mem[:, k]).argmax(-1).numpy() for k in range(2)], 1)
        actions = policy.act_batch(obs, masks)
        assert np.array_equal(actions, expected)
        clock.update(actions)
        assert np.array_equal(policy.clock.since, clock.since) and np.array_equal(policy.clock.step, clock.step)
        obs, masks, *_ = env.step(actions)
    assert policy.clock.since[:, 0].tolist() == [0, 0] and (policy.clock.since[:, 1] > 0).all()
    policy.reset(np.array([0]))
    assert policy.clock.since[0].tolist() == [CLOCK_CAP, CLOCK_CAP] and policy.clock.since[1, 0] == 0
    assert policy.clock.step[:, 0].tolist() == [0, 4]
