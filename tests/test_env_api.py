"""The PettingZoo API, determinism, batched-vs-single equality, arenas, bad input, metrics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from explore_viz.env import (
    Arena,
    BatchedExplorationEnv,
    EnvConfig,
    ExplorationEnv,
    generate_arena,
    load_arena,
    repair_connectivity,
    save_arena,
)
from explore_viz.env import metrics
from explore_viz.env.arena import free_components
from explore_viz.env.grid import (
    UNKNOWN,
    action_mask_from_map,
    direct_links,
    merge_maps,
    network_ids,
    own_position,
    transmission_map,
)

WALLED = np.zeros((10, 10), dtype=np.uint8)
WALLED[:, 4] = 1  # a wall from bottom to top splits the free space in two

SHARED_ARENAS = Path(__file__).resolve().parents[2] / "shared" / "arenas" / "explore-bench"


def masked_random(rng: np.random.Generator, masks: np.ndarray) -> np.ndarray:
    return (rng.random(masks.shape) * masks).argmax(axis=-1)


def test_parallel_api_test():
    parallel_api_test(ExplorationEnv(EnvConfig()), num_cycles=300)


def test_small_config_api_test():
    parallel_api_test(ExplorationEnv(EnvConfig(grid_size=12, n_agents=2, max_steps=20)), num_cycles=60)


def test_metadata_and_render():
    env = ExplorationEnv(EnvConfig(grid_size=10, n_agents=2), render_mode="rgb_array")
    assert env.metadata["render_modes"] == ["rgb_array"]
    env.reset(seed=0, options={"arena": np.zeros((10, 10)), "starts": [(9, 0), (0, 9)]})
    img = env.render()
    assert img.dtype == np.uint8 and img.shape == (100, 100, 3)
    # agent_0 sits at y = 9 (top row): its colour is in the TOP-left cell of the image
    from explore_viz.env.render import agent_color

    assert (img[5, 5] == agent_color(0)).all()
    assert (img[95, 95] == agent_color(1)).all()
    assert ExplorationEnv(EnvConfig()).render() is None


def run_episode(env: ExplorationEnv, seed: int, steps: int = 60):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        acts = {a: int(masked_random(rng, obs[a]["action_mask"])) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        trace.append(({a: o["observation"].copy() for a, o in obs.items()}, rew, infos))
    return trace


def test_determinism_same_seed_same_episode():
    a = run_episode(ExplorationEnv(EnvConfig(study_case=4)), seed=3)
    b = run_episode(ExplorationEnv(EnvConfig(study_case=4)), seed=3)
    assert len(a) == len(b) == 60
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b):
        assert ra == rb and ia == ib
        for agent in oa:
            assert (oa[agent] == ob[agent]).all()
    c = run_episode(ExplorationEnv(EnvConfig(study_case=4)), seed=4)
    assert any((c[0][0][ag] != a[0][0][ag]).any() for ag in a[0][0])


@pytest.mark.parametrize("case,knob", [
    (1, {}), (2, {}), (3, {}), (4, {}),
    (4, {"comm_loss": 0.3}), (2, {"comm_latency": 3}), (3, {"comm_bandwidth": 12}),
    (4, {"comm_loss": 0.2, "comm_latency": 2, "comm_bandwidth": 30}),
])
def test_batched_equals_single_envs_over_whole_episodes(case, knob):
    """B envs stepped together equal B PettingZoo envs stepped alone, resets included, also under
    each communication constraint."""
    cfg = EnvConfig(grid_size=20, n_agents=4, study_case=case, max_steps=25, coverage_target=0.5, **knob)
    B, seed = 3, 100 * case
    batched = BatchedExplorationEnv(cfg, num_envs=B, autoreset=True)
    bobs, bmasks = batched.reset(seed=seed)
    singles = [ExplorationEnv(cfg) for _ in range(B)]
    sobs = [s.reset(seed=seed + b)[0] for b, s in enumerate(singles)]
    rng = np.random.default_rng(case)
    names = cfg.agent_names
    ends = 0
    for t in range(80):
        # comm often, so merges happen
        actions = masked_random(rng, bmasks)
        actions[rng.random(actions.shape) < 0.3] = 9
        bobs, bmasks, brew, bterm, btrunc, info = batched.step(actions)
        for b, s in enumerate(singles):
            o, r, term, trunc, inf = s.step({a: int(actions[b, k]) for k, a in enumerate(names)})
            assert [r[a] for a in names] == pytest.approx(brew[b].tolist(), abs=1e-6)
            assert term[names[0]] == bool(bterm[b]) and trunc[names[0]] == bool(btrunc[b])
            for k, a in enumerate(names):
                assert inf[a]["comm_gain"] == info["comm_gain"][b, k]
                assert inf[a]["discovered"] == info["discovered"][b, k]
                assert inf[a]["collided"] == bool(info["collided"][b, k])
                assert inf[a]["network"] == info["network"][b, k]
                assert inf[a]["coverage"] == pytest.approx(info["coverage"][b, k])
            if term[names[0]] or trunc[names[0]]:
                ends += 1
                # the batched env reset itself with its own rng; bring the single one along
                o, _ = s.reset(options={"arena": batched.arena[b].copy(),
                                        "starts": [tuple(p) for p in batched.positions[b].tolist()]})
            for k, a in enumerate(names):
                assert (o[a]["observation"] == bobs[b, k]).all(), (t, b, a)
                assert (o[a]["action_mask"] == bmasks[b, k]).all()
    assert ends >= 3


def test_vectorized_core_matches_reference_rules():
    """The vectorized links, transmission maps, masks and merges equal the scalar rules."""
    cfg = EnvConfig(grid_size=24, n_agents=4, study_case=2)
    env = BatchedExplorationEnv(cfg, num_envs=4, seed=7)
    obs, masks = env.reset(seed=7)
    rng = np.random.default_rng(7)
    merges = 0
    for _ in range(120):
        before = env.maps[:, :, 1].copy()
        actions = masked_random(rng, masks)
        actions[rng.random(actions.shape) < 0.4] = 9
        obs, masks, _, _, _, info = env.step(actions)
        for b in range(env.num_envs):
            if info["step"][b] == 0:
                continue
            pos = env.positions[b]
            links = direct_links(pos, cfg.comm_pad)
            assert (links == env.links[b]).all()
            assert (network_ids(links) == info["network"][b]).all()
            for k in range(cfg.n_agents):
                tm = transmission_map(cfg.grid_size, pos, k, links, cfg.comm_pad)
                assert (tm == obs[b, k, 2]).all()
                assert own_position(obs[b, k, 2]) == tuple(pos[k])
                ref_mask = action_mask_from_map(obs[b, k, 1], *pos[k])
                assert (ref_mask == masks[b, k]).all()
            if info["exchange"][b].any():
                merges += 1
                grp = info["exchange"][b]
                for k in np.flatnonzero(grp.any(axis=1)):
                    members = [k, *np.flatnonzero(grp[k])]
                    # each member's post-detection map is at least its pre-step map
                    union = merge_maps(obs[b, members, 1])
                    assert (union == obs[b, k, 1]).all()
                    assert info["comm_gain"][b, k] == int(((before[b, k] == UNKNOWN) & (obs[b, k, 1] != UNKNOWN)).sum()) - info["discovered"][b, k]
    assert merges > 10


def test_reset_options_arena_and_starts():
    env = ExplorationEnv(EnvConfig(grid_size=10, n_agents=2))
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[5, :8] = 1
    obs, infos = env.reset(seed=1, options={"arena": arena, "starts": [(0, 0), (9, 9)], "other": 1})
    assert (env.arena == arena).all()
    assert env.positions == {"agent_0": (0, 0), "agent_1": (9, 9)}
    assert set(infos["agent_0"]) >= {"coverage", "discovered", "comm_gain", "network", "collided"}
    # starts without an arena: a generated arena keeps them free and connected
    starts = [(0, 0), (49, 49), (25, 25), (0, 49)]
    env = ExplorationEnv(EnvConfig())
    for seed in range(5):
        env.reset(seed=seed, options={"starts": starts})
        assert list(env.positions.values()) == starts
        labels, count = free_components(env.arena)
        assert count == 1


@pytest.mark.parametrize("options,match", [
    ({"arena": np.zeros((9, 10))}, "square"),
    ({"arena": np.zeros((12, 12))}, "10x10"),
    ({"arena": np.full((10, 10), 3)}, "0 \\(free\\) or 1"),
    ({"arena": np.zeros((10, 10)), "starts": [(0, 0)]}, "expected 2 starts"),
    ({"arena": np.zeros((10, 10)), "starts": [(0, 0), (0, 0)]}, "share the start"),
    ({"arena": np.zeros((10, 10)), "starts": [(0, 0), (10, 3)]}, "outside"),
    ({"starts": [(0, 0), (-1, 3)]}, "outside"),
    ({"arena": WALLED, "starts": [(0, 0), (0, 9)]}, "disconnected"),
])
def test_bad_reset_options_raise_value_error(options, match):
    env = ExplorationEnv(EnvConfig(grid_size=10, n_agents=2))
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


def test_start_on_obstacle_is_refused():
    env = ExplorationEnv(EnvConfig(grid_size=10, n_agents=2))
    arena = np.zeros((10, 10), dtype=np.uint8)
    arena[3, 3] = 1
    with pytest.raises(ValueError, match=r"agent_1 \(3, 3\) is on an obstacle"):
        env.reset(seed=0, options={"arena": arena, "starts": [(0, 0), (3, 3)]})


@pytest.mark.parametrize("kwargs,match", [
    ({"study_case": 5}, "study_case"),
    ({"grid_size": 0}, "grid_size"),
    ({"comm_range": -1.0}, "comm_range"),
    ({"detection_range": 0}, "detection_range"),
    ({"n_agents": 0}, "n_agents"),
    ({"max_steps": -3}, "max_steps"),
    ({"coverage_target": 1.5}, "coverage_target"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EnvConfig(**kwargs)


def test_config_derived_constants_and_round_trip():
    c = EnvConfig()
    assert (c.detection_pad, c.comm_pad, c.e_max) == (2, 10, 9)
    assert EnvConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c


def test_step_errors():
    env = ExplorationEnv(EnvConfig(grid_size=10, n_agents=2))
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"agent_0": 0, "agent_1": 0})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_1"):
        env.step({"agent_0": 0})
    with pytest.raises(ValueError, match="integers"):
        env.step({"agent_0": 0, "agent_1": 10})


# --- arenas --------------------------------------------------------------------------------


def test_generated_arenas_are_seeded_connected_and_dense_as_configured():
    cfg = EnvConfig()
    grids = []
    for seed in range(20):
        grid, starts = generate_arena(np.random.default_rng(seed), cfg)
        labels, count = free_components(grid)
        assert count == 1
        assert len(set(starts)) == 4 and all(grid[y, x] == 0 for y, x in starts)
        density = grid.mean()
        assert 0.08 <= density <= 0.45
        grids.append(grid)
    again, _ = generate_arena(np.random.default_rng(0), cfg)
    assert (again == grids[0]).all()
    assert len({g.tobytes() for g in grids}) == 20
    assert np.mean([g.mean() for g in grids]) == pytest.approx(0.2, abs=0.08)


def test_repair_connectivity_fills_pockets_and_keeps_starts():
    grid = np.zeros((6, 6), dtype=np.uint8)
    grid[:, 2] = 1  # a wall splits columns 0..1 (12 cells) from 3..5 (18 cells)
    fixed = repair_connectivity(grid)
    assert fixed[:, :2].all() and not fixed[:, 3:].any()
    kept = repair_connectivity(grid, keep=[(0, 0)])
    assert free_components(kept)[1] == 1 and kept[0, 0] == 0


def test_arena_json_round_trip_and_orientation(tmp_path):
    grid = np.zeros((4, 4), dtype=np.uint8)
    grid[3, 0] = 1  # top-left cell (largest y, smallest x)
    path = tmp_path / "a.json"
    save_arena(Arena("t", grid, 0.5, [(0, 0), (0, 3)]), path)
    data = json.loads(path.read_text())
    assert data["rows"][0] == "#..." and data["rows"][3] == "...."
    back = load_arena(path)
    assert (back.grid == grid).all() and back.starts == [(0, 0), (0, 3)] and back.name == "t"
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file was renamed away


@pytest.mark.parametrize("text,match", [
    ("{not json", "not valid JSON"),
    ('{"rows": ["..", "."]}', "row 1 has 1 characters"),
    ('{"rows": ["ab", ".."]}', "may only hold"),
    ('{"rows": []}', "non-empty"),
    ('{"rows": ["..#", "###", "#.."]}', "disconnected"),
    ('{"rows": ["...", "...", "..."], "starts": [[5, 5]]}', "outside"),
    ('{"rows": ["...", ".#.", "..."], "starts": [[1, 1]]}', "on an obstacle"),
    ('[1, 2]', "JSON object"),
])
def test_malformed_arena_files(tmp_path, text, match):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        load_arena(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


def test_missing_arena_file():
    with pytest.raises(ValueError, match="no such arena file"):
        load_arena("/nonexistent/arena.json")


@pytest.mark.skipif(not SHARED_ARENAS.exists(), reason="shared explore-bench arenas not present")
def test_explore_bench_arenas_load_and_run():
    files = sorted(SHARED_ARENAS.glob("*.json"))
    assert len(files) == 12
    env = ExplorationEnv(EnvConfig())
    for f in files:
        arena = load_arena(f)
        assert arena.grid.shape == (50, 50)
        env.reset(seed=0, options={"arena": arena.grid})
        env.step({a: 8 for a in env.agents})


# --- metrics -------------------------------------------------------------------------------


def test_jaccard_by_hand():
    maps = np.full((3, 4, 4), UNKNOWN, dtype=np.uint8)
    maps[0, 0, :4] = 0  # cells (0,0..3)
    maps[1, 0, 2:4] = 0  # (0,2),(0,3)
    maps[1, 1, 0:2] = 1  # (1,0),(1,1)
    # |K0 ∩ K1| = 2, |K0 ∪ K1| = 6 -> 1/3; K2 empty -> 0 with both
    j = metrics.jaccard_matrix(maps)
    assert j[0, 1] == pytest.approx(1 / 3) and j[1, 0] == pytest.approx(1 / 3)
    assert j[0, 2] == 0 and j[1, 2] == 0 and j[0, 0] == 1
    assert metrics.mean_jaccard(maps) == pytest.approx((1 / 3) / 3)


def test_steps_to_target_and_summary():
    assert metrics.steps_to_target([0.5, 0.89, 0.9, 0.95], 0.9) == 3
    assert metrics.steps_to_target([0.5, 0.6], 0.9) is None
    eps = [
        metrics.EpisodeResult(True, 100, 100, 0.9, 0.2, 300),
        metrics.EpisodeResult(True, 300, 300, 0.91, 0.4, 500),
        metrics.EpisodeResult(False, None, 1000, 0.7, 0.3, 100),
    ]
    s = metrics.summarize(eps)
    assert s["n_steps_mean"] == 200 and s["n_steps_std"] == 100
    assert s["robustness"] == pytest.approx(2 / 3)
    assert s["jaccard_mean"] == pytest.approx(0.3) and s["d_shared_mean"] == pytest.approx(300)


def test_saved_files_get_ordinary_permissions(tmp_path):
    import os
    import stat

    from explore_viz.fileio import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "x.txt", "hi")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "x.txt").stat().st_mode) == 0o644
    assert (tmp_path / "x.txt").read_text() == "hi"
