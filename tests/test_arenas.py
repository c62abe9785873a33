"""Generated arenas: the rectangles generator unchanged, the structured rooms generator, the mix."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from explore_viz.env import BatchedExplorationEnv, EnvConfig, ExplorationEnv, generate_arena
from explore_viz.env.arena import free_components, obstacle_grid, rectangles_grid, repair_connectivity
from explore_viz.env.structured import rooms_grid

from episode_helpers import targets_reached

ROOMS = EnvConfig(arena_generator="rooms")


def test_rectangles_is_bit_identical_to_before() -> None:
    # Digests computed with the generator before arena_generator existed: every seed of every
    # earlier test, training run and evaluation keeps its arena and starts.
    c = EnvConfig()
    assert c.arena_generator == "rectangles"
    h = hashlib.sha256()
    for s in range(20):
        g, st = generate_arena(np.random.default_rng(s), c)
        h.update(g.tobytes())
        h.update(np.array(st).tobytes())
    g, st = generate_arena(np.random.default_rng(7), c, starts=[(0, 0), (49, 49), (25, 25), (3, 40)])
    h.update(g.tobytes())
    h.update(np.array(st).tobytes())
    assert h.hexdigest() == "2d81a19ca8f50fc6e743cfa894fa096480847a6fafcfb262a2cf498fa0bd63c1"
    env = BatchedExplorationEnv(c, num_envs=3)
    env.reset(seed=5)
    digest = hashlib.sha256(env.arena.tobytes() + env.positions.tobytes() + env.maps.tobytes()).hexdigest()
    assert digest == "1475cc3712835ba92b021fad5b40ad067c2ebe833033a991a9d478ae128c6d22"


def test_config_names_the_generator() -> None:
    with pytest.raises(ValueError, match="arena_generator must be one of rectangles, rooms, mix"):
        EnvConfig(arena_generator="maze")
    c = EnvConfig(arena_generator="mix")
    assert EnvConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize("generator", ["rooms", "mix"])
@pytest.mark.parametrize("grid_size", [50, 20, 7])
def test_generated_free_space_is_connected(generator: str, grid_size: int) -> None:
    c = EnvConfig(arena_generator=generator, grid_size=grid_size, n_agents=4)
    for s in range(150):
        grid, starts = generate_arena(np.random.default_rng(s), c)
        assert grid.shape == (grid_size, grid_size) and set(np.unique(grid)) <= {0, 1}
        assert free_components(grid)[1] == 1, s
        assert len(set(starts)) == 4 and all(grid[y, x] == 0 for y, x in starts)


def test_given_starts_stay_free_and_connected() -> None:
    starts = [(0, 0), (49, 49), (25, 25), (12, 31)]
    for s in range(40):
        grid, got = generate_arena(np.random.default_rng(s), ROOMS, starts=starts)
        assert got == starts
        assert free_components(grid)[1] == 1
        assert all(grid[y, x] == 0 for y, x in starts)


def test_rooms_are_connected_by_their_doors_not_by_repair() -> None:
    # Doors and openings join every room; the repair may fill only pockets that furniture encloses
    # (a missing door would make it fill whole rooms).
    filled = []
    for s in range(200):
        raw = rooms_grid(np.random.default_rng(s), 50)
        filled.append(int((repair_connectivity(raw) != raw).sum()))
    assert max(filled) <= 20
    assert np.mean(filled) < 2


def test_rooms_density_and_structure() -> None:
    densities = []
    for s in range(200):
        grid, _ = generate_arena(np.random.default_rng(s), ROOMS)
        densities.append(grid.mean())
        # a wall across the arena: some row or column is occupied but for its doors (rectangle
        # arenas reach 0.75 in about 2 % of seeds)
        assert max(grid.mean(axis=0).max(), grid.mean(axis=1).max()) >= 0.75, s
    assert 0.08 <= min(densities) and max(densities) <= 0.6
    assert 0.15 <= np.mean(densities) <= 0.35


def test_rooms_are_deterministic_per_seed_and_shared_by_both_envs() -> None:
    a, sa = generate_arena(np.random.default_rng(3), ROOMS)
    b, sb = generate_arena(np.random.default_rng(3), ROOMS)
    assert (a == b).all() and sa == sb
    c, _ = generate_arena(np.random.default_rng(4), ROOMS)
    assert (a != c).any()
    batched = BatchedExplorationEnv(ROOMS, num_envs=2)
    batched.reset(seed=3)
    single = ExplorationEnv(ROOMS)
    single.reset(seed=4)
    assert (batched.arena[1] == single.arena).all()
    assert [tuple(p) for p in batched.positions[1].tolist()] == [single.positions[a] for a in single.possible_agents]


def test_mix_draws_one_generator_per_episode_from_the_env_rng() -> None:
    mix = EnvConfig(arena_generator="mix")
    kinds = []
    for s in range(30):
        rng = np.random.default_rng(s)
        rooms = rng.random() < 0.5
        expected = rooms_grid(rng, 50) if rooms else rectangles_grid(rng, mix)
        assert (obstacle_grid(np.random.default_rng(s), mix) == expected).all()
        kinds.append(rooms)
    assert 5 <= sum(kinds) <= 25


def test_frontier_explores_generated_rooms() -> None:
    # VMAS-style heuristic check: the frontier baseline reaches the target on rooms arenas.
    assert targets_reached("frontier", ROOMS.replace(max_steps=1000), [2_000_000 + j for j in range(4)]).all()
