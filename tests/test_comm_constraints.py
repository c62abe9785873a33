"""Communication that can fail (EnvConfig comm_loss / comm_latency / comm_bandwidth), hand-worked
cases, the state copy, and --env parsing."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from explore_viz.env import BatchedExplorationEnv, EnvConfig, ExplorationEnv
from explore_viz.env.config import parse_env_overrides
from explore_viz.env.core import COMM_STREAM
from explore_viz.env.grid import (TM_FAILED_LINK, TM_LINKED_AGENT, UNKNOWN, bandwidth_cells, direct_links,
                                  merge_maps, transmission_map)
from explore_viz.errors import UserError

STAY, COMM = 8, 9
OPEN = np.zeros((20, 20), dtype=np.uint8)


def masked_random(rng: np.random.Generator, masks: np.ndarray) -> np.ndarray:
    return (rng.random(masks.shape) * masks).argmax(axis=-1)


def fingerprint(config: EnvConfig, seed: int = 11, steps: int = 120, B: int = 3) -> str:
    """sha256 of every observation, mask, reward, flag, exchange and critic state of a seeded run."""
    env = BatchedExplorationEnv(config, num_envs=B, autoreset=True)
    obs, masks = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    for _ in range(steps):
        a = masked_random(rng, masks)
        a[rng.random(a.shape) < 0.4] = COMM
        obs, masks, r, term, trunc, info = env.step(a)
        for x in (obs, masks, r, term, trunc, info["comm_gain"], info["exchange"], info["network"], env.state()):
            h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


class FixedDraws:
    """Stands in for an env's link-failure stream: hands out the given uniforms, pair by pair
    in the order (0,1), (0,2), ..., (1,2), ..."""

    def __init__(self, *draws: list[float]) -> None:
        self.draws = [np.asarray(d, dtype=float) for d in draws]

    def random(self, size: int) -> np.ndarray:
        d = self.draws.pop(0)
        assert d.shape == (size,)
        return d


def pz(config: EnvConfig, starts, arena=OPEN) -> ExplorationEnv:
    env = ExplorationEnv(config)
    env.reset(seed=0, options={"arena": arena, "starts": starts})
    return env


def act(env: ExplorationEnv, *actions: int):
    return env.step({a: actions[k] for k, a in enumerate(env.possible_agents)})


# -------------------------------------------------------------------------------------------------
# all knobs off: the paper's env, bit for bit

# Recorded with the code before the communication constraints existed; a change means the default
# env's trajectories changed (regenerate only for a deliberate change of the model).
DEFAULT_FINGERPRINTS = {
    1: "dbfea0244e8a1a048ff269d63c092dfe4997d9367591985ee0b5eef45772673a",
    2: "08c4b4e656006a7726c40773046f868b5d2fe0bc02d5144b9bb3f2a024fb41a2",
    3: "d2ebc68cab9256b04cb27ca8c0fb160b1a18dec7999afe94c7a5d32d21332dbb",
    4: "a1fb8bfadcb688e37c134b1091a8f97e020e4adeb441d37174b42becb7ad9d47",
}


@pytest.mark.parametrize("case", [1, 2, 3, 4])
def test_knobs_off_is_the_default_env_bit_for_bit(case):
    cfg = EnvConfig(grid_size=20, n_agents=4, study_case=case, max_steps=40,
                    comm_loss=0.0, comm_latency=0, comm_bandwidth=0)
    assert fingerprint(cfg) == DEFAULT_FINGERPRINTS[case]


@pytest.mark.parametrize("knob", [{"comm_loss": 1e-300}, {"comm_bandwidth": 400}])
def test_constrained_paths_that_change_nothing_equal_the_default_path(knob):
    """Links that never fail, and a bandwidth above any message, run the constrained code paths
    (link-failure draws; composed messages) and must give the default env's every step."""
    base = EnvConfig(grid_size=20, n_agents=4, study_case=2, max_steps=40)
    assert fingerprint(base.replace(**knob)) == fingerprint(base)


# -------------------------------------------------------------------------------------------------
# comm_loss


def test_loss_one_never_merges_and_marks_every_link_failed():
    env = pz(EnvConfig(grid_size=20, n_agents=3, comm_loss=1.0), [(5, 5), (5, 9), (9, 5)])
    for t in range(30):
        _, _, _, _, infos = act(env, COMM, COMM, COMM) if t % 2 else act(env, 2, 6, 4)
        assert all(i["comm_gain"] == 0 and i["merged_with"] == [] for i in infos.values())
        assert len(set(env.networks.values())) == 3 and not env.links.any()
        in_range = direct_links(env.core.positions[0], env.config.comm_pad)
        assert (env.failed_links == in_range).all() and in_range.any()
        pos = env.core.positions[0]
        for k, a in enumerate(env.possible_agents):
            tm = env.transmission_map(a)
            for j in np.flatnonzero(in_range[k]):
                assert tm[pos[j, 0], pos[j, 1]] == TM_FAILED_LINK
    assert env.d_shared == 0


def test_a_relay_chain_loses_the_far_agent_when_the_middle_link_fails():
    # 0 -- 1 -- 2 in a row, 8 cells apart: 0 and 2 (16 apart) reach each other only through 1.
    env = pz(EnvConfig(grid_size=20, n_agents=3, comm_loss=0.5), [(10, 1), (10, 9), (10, 17)])
    env.core._comm_rngs[0] = FixedDraws([0.9, 0.9, 0.1])  # pairs (0,1) ok, (0,2) ok, (1,2) fails
    before = [env.collaborative_map(a).copy() for a in env.possible_agents]
    _, _, _, _, infos = act(env, COMM, STAY, COMM)
    assert env.failed_links[1, 2] and env.failed_links[2, 1] and env.links[0, 1] and not env.links[1, 2]
    assert not env.failed_links[0, 2]  # out of range: neither linked nor failed
    assert env.networks == {"agent_0": 0, "agent_1": 0, "agent_2": 2}
    assert infos["agent_0"]["comm_gain"] == 0 and infos["agent_2"]["comm_gain"] == 0
    assert (env.collaborative_map("agent_2") == before[2]).all()
    tm1 = env.transmission_map("agent_1")
    assert tm1[10, 1] == TM_LINKED_AGENT and tm1[10, 17] == TM_FAILED_LINK
    # the same step without the failure relays 0's map to 2
    env2 = pz(EnvConfig(grid_size=20, n_agents=3, comm_loss=0.5), [(10, 1), (10, 9), (10, 17)])
    env2.core._comm_rngs[0] = FixedDraws([0.9, 0.9, 0.9])
    _, _, _, _, infos2 = act(env2, COMM, STAY, COMM)
    assert infos2["agent_2"]["comm_gain"] == 20 and infos2["agent_2"]["merged_with"] == ["agent_0"]


def test_failures_come_from_the_seeded_link_stream_and_leave_the_arena_stream_alone():
    cfg = EnvConfig(grid_size=20, n_agents=4, comm_loss=0.4)
    starts = [(5, 5), (5, 8), (8, 5), (8, 8)]  # every pair in range
    env = ExplorationEnv(cfg)
    env.reset(seed=3, options={"arena": OPEN, "starts": starts})
    stream = np.random.default_rng([3, COMM_STREAM])
    iu, ju = np.triu_indices(4, 1)
    for _ in range(10):
        act(env, STAY, STAY, STAY, STAY)
        fails = stream.random(6) < 0.4
        expect = np.zeros((4, 4), dtype=bool)
        expect[iu, ju] = expect[ju, iu] = fails
        assert (env.failed_links == expect).all() and (env.links == ~expect & ~np.eye(4, dtype=bool)).all()
    # the same seed generates the same arena with or without loss
    a, b = ExplorationEnv(cfg), ExplorationEnv(EnvConfig(grid_size=20, n_agents=4))
    a.reset(seed=9)
    b.reset(seed=9)
    assert (a.arena == b.arena).all() and a.positions == b.positions


@pytest.mark.parametrize("loss", [0.0, 1.0])
def test_render_draws_failed_links_in_grey(loss):
    from explore_viz.env.render import FAILED_LINK_COLOR, LINK_COLOR

    env = ExplorationEnv(EnvConfig(grid_size=20, n_agents=2, comm_loss=loss), render_mode="rgb_array")
    env.reset(seed=0, options={"arena": OPEN, "starts": [(10, 2), (10, 8)]})
    act(env, STAY, STAY)
    img = env.render()  # +y up: row (n - 1 - y) * 10 + 5; the link's middle is at x = 5
    assert (img[95, 55] == (FAILED_LINK_COLOR if loss else LINK_COLOR)).all()


def test_transmission_maps_with_failures_match_the_reference_rule():
    cfg = EnvConfig(grid_size=24, n_agents=4, comm_loss=0.5)
    env = BatchedExplorationEnv(cfg, num_envs=3, seed=4)
    obs, masks = env.reset(seed=4)
    rng = np.random.default_rng(4)
    failures = 0
    for _ in range(80):
        obs, masks, *_ = env.step(masked_random(rng, masks))
        for b in range(3):
            pos = env.positions[b]
            failures += int(env.failed_links[b].sum())
            assert ((env.links[b] | env.failed_links[b]) == direct_links(pos, cfg.comm_pad)).all()
            for k in range(cfg.n_agents):
                tm = transmission_map(cfg.grid_size, pos, k, env.links[b], cfg.comm_pad, env.failed_links[b])
                assert (tm == obs[b, k, 2]).all()
    assert failures > 20


# -------------------------------------------------------------------------------------------------
# comm_latency


def test_latency_two_delivers_the_union_of_step_t_at_t_plus_two_and_not_before():
    cfg = EnvConfig(grid_size=20, n_agents=2, comm_latency=2)
    env = pz(cfg, [(10, 4), (10, 10)])
    _, _, _, _, infos = act(env, COMM, COMM)  # step 1: exchange
    sent = merge_maps(np.stack([env.collaborative_map(a) for a in env.possible_agents]))
    own0 = env.collaborative_map("agent_0").copy()
    assert infos["agent_0"]["merged_with"] == ["agent_1"] and infos["agent_0"]["comm_gain"] == 0
    assert (env.state()[2] == (sent != UNKNOWN) * 2).all()  # in flight counts as known to the receiver
    _, rew, _, _, infos = act(env, STAY, 2)  # step 2: agent_1 moves right, sees new cells
    assert infos["agent_0"]["comm_gain"] == 0 and (env.collaborative_map("agent_0") == own0).all()
    assert infos["agent_0"]["reward_terms"]["r_com"] == 0
    _, rew, _, _, infos = act(env, STAY, 2)  # step 3: step 1's union lands, not agent_1's new cells
    assert (env.collaborative_map("agent_0") == sent).all()
    assert infos["agent_0"]["comm_gain"] == 25 and infos["agent_1"]["comm_gain"] == 25
    # r_com is counted when the merge lands, w = 1 although neither took comm at step 3 (case 4: c / e_max)
    assert infos["agent_0"]["reward_terms"]["r_com"] == pytest.approx(25 / cfg.e_max)
    assert rew["agent_0"] == pytest.approx(infos["agent_0"]["reward_terms"]["p"] * 25 / cfg.e_max - 1.0)
    assert env.d_shared == 25 + 25
    _, _, _, _, infos = act(env, STAY, STAY)
    assert infos["agent_0"]["comm_gain"] == 0 and (env.state()[2] <= 2).all()


def test_critic_state_counts_cells_in_flight_as_known_to_their_receivers():
    env = BatchedExplorationEnv(EnvConfig(grid_size=20, n_agents=4, comm_latency=4), num_envs=3, seed=5)
    _, masks = env.reset(seed=5)
    rng = np.random.default_rng(5)
    live = 0
    for _ in range(60):
        a = masked_random(rng, masks)
        a[rng.random(a.shape) < 0.5] = COMM
        _, masks, *_ = env.step(a)
        pending = ((env.inflight != UNKNOWN) & env.inflight_valid[..., None, None]).any(axis=1)
        assert (env.state()[:, 2] == ((env.maps[:, :, 1] != UNKNOWN) | pending).sum(axis=1)).all()
        live += int(env.inflight_valid.sum())
    assert live > 20


def test_messages_in_flight_are_dropped_by_a_reset():
    env = pz(EnvConfig(grid_size=20, n_agents=2, comm_latency=1), [(10, 4), (10, 10)])
    act(env, COMM, COMM)
    assert env.core.inflight_valid.any()
    env.reset(seed=1, options={"arena": OPEN, "starts": [(10, 4), (10, 10)]})
    assert not env.core.inflight_valid.any()
    _, _, _, _, infos = act(env, STAY, STAY)
    assert infos["agent_0"]["comm_gain"] == 0


# -------------------------------------------------------------------------------------------------
# comm_bandwidth


def test_bandwidth_delivers_the_nearest_unknown_cells_first_by_hand():
    # detection 3x3 (pad 1): agent_0 at (5, 2) knows y 4..6, x 1..3; agent_1 at (5, 6) y 4..6, x 5..7.
    # From (5, 2) the cells of column x=5 are 3 away, x=6 4 away, x=7 5 away; ties by index y*n + x.
    cfg = EnvConfig(grid_size=12, n_agents=2, detection_range=0.5, comm_bandwidth=4)
    env = pz(cfg, [(5, 2), (5, 6)], arena=np.zeros((12, 12), dtype=np.uint8))
    before = env.collaborative_map("agent_0").copy()
    _, _, _, _, infos = act(env, COMM, COMM)
    got = (before == UNKNOWN) & (env.collaborative_map("agent_0") != UNKNOWN)
    assert sorted(zip(*np.nonzero(got))) == [(4, 5), (4, 6), (5, 5), (6, 5)]
    assert infos["agent_0"]["comm_gain"] == 4 and infos["agent_1"]["comm_gain"] == 4
    env = pz(cfg.replace(comm_bandwidth=100), [(5, 2), (5, 6)], arena=np.zeros((12, 12), dtype=np.uint8))
    _, _, _, _, infos = act(env, COMM, COMM)
    assert infos["agent_0"]["comm_gain"] == 9  # min(B, unknown)


@pytest.mark.parametrize("bandwidth", [1, 7, 60])
def test_bandwidth_delivers_min_of_b_and_unknown_cells_as_the_reference_rule(bandwidth):
    # no episode ends within the 100 steps (full coverage needed, 200 steps)
    cfg = EnvConfig(grid_size=24, n_agents=4, study_case=2, comm_bandwidth=bandwidth, max_steps=200,
                    coverage_target=1.0)
    env = BatchedExplorationEnv(cfg, num_envs=2, seed=2)
    obs, masks = env.reset(seed=2)
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(100):
        before = env.maps[:, :, 1].copy()
        actions = masked_random(rng, masks)
        actions[rng.random(actions.shape) < 0.4] = COMM
        obs, masks, _, _, _, info = env.step(actions)
        after_detection = before.copy()
        for b in range(2):  # rebuild each map as it was after this step's detection, before the merge
            for k in range(cfg.n_agents):
                spec = env.maps[b, k, 0]
                seen = np.zeros_like(spec, dtype=bool)
                y, x = env.positions[b, k]
                seen[max(0, y - 2): y + 3, max(0, x - 2): x + 3] = True
                after_detection[b, k][seen] = spec[seen]
        for b in range(2):
            grp = info["exchange"][b]
            for k in np.flatnonzero(grp.any(axis=1)):
                members = [k, *np.flatnonzero(grp[k])]
                union = merge_maps(after_detection[b, members])
                want = bandwidth_cells(union, after_detection[b, k], *env.positions[b, k], bandwidth)
                got = (after_detection[b, k] == UNKNOWN) & (obs[b, k, 1] != UNKNOWN)
                assert (got == want).all()
                assert info["comm_gain"][b, k] == min(bandwidth, int(((after_detection[b, k] == UNKNOWN)
                                                                      & (union != UNKNOWN)).sum()))
                checked += 1
    assert checked > 10


# -------------------------------------------------------------------------------------------------
# batched vs PettingZoo, the state copy, the observation space

KNOBS = [{"comm_loss": 0.3}, {"comm_latency": 3}, {"comm_bandwidth": 12},
         {"comm_loss": 0.2, "comm_latency": 2, "comm_bandwidth": 30}]


@pytest.mark.parametrize("knob", KNOBS)
def test_parallel_api_under_each_knob(knob):
    parallel_api_test(ExplorationEnv(EnvConfig(grid_size=16, n_agents=3, max_steps=30, **knob)), num_cycles=60)


@pytest.mark.parametrize("knob", KNOBS)
def test_a_restored_state_steps_identically(knob):
    cfg = EnvConfig(grid_size=20, n_agents=4, study_case=3, max_steps=80, **knob)
    env = BatchedExplorationEnv(cfg, num_envs=2, seed=6, autoreset=False)
    _, masks = env.reset(seed=6)
    rng = np.random.default_rng(6)
    for _ in range(15):
        a = masked_random(rng, masks)
        a[rng.random(a.shape) < 0.5] = COMM
        _, masks, *_ = env.step(a)
    saved = env.state_dict()
    actions = []
    for _ in range(20):
        a = masked_random(rng, masks)
        a[rng.random(a.shape) < 0.5] = COMM
        actions.append(a)
    def run(e):
        out = []
        for a in actions:
            obs, m, r, term, trunc, info = e.step(a)
            out.append((obs.copy(), m.copy(), r.copy(), info["comm_gain"].copy(), e.state()))
        return out
    first = run(env)
    other = BatchedExplorationEnv(cfg, num_envs=2, seed=99, autoreset=False)
    other.reset(seed=99)
    other.load_state_dict(saved)
    for x, y in zip(first, run(other)):
        for u, v in zip(x, y):
            assert (u == v).all()
    with pytest.raises(ValueError, match="EnvConfig"):
        BatchedExplorationEnv(cfg.replace(study_case=4), num_envs=2).load_state_dict(saved)


def test_pettingzoo_state_copy_continues_the_episode():
    cfg = EnvConfig(grid_size=20, n_agents=2, comm_latency=2, comm_loss=0.3)
    env = pz(cfg, [(4, 4), (4, 9)])
    act(env, COMM, COMM)
    d = env.state_dict()
    copy = ExplorationEnv(cfg)
    copy.load_state_dict(d)
    for acts in [(COMM, COMM), (0, 2), (STAY, COMM)]:
        o1, r1, *_, i1 = act(env, *acts)
        o2, r2, *_, i2 = act(copy, *acts)
        assert r1 == r2 and i1 == i2 and all((o1[a]["observation"] == o2[a]["observation"]).all() for a in o1)
    assert copy.trajectories == env.trajectories


# -------------------------------------------------------------------------------------------------
# configuration and --env


@pytest.mark.parametrize("kwargs,match", [
    ({"comm_loss": -0.1}, "comm_loss"), ({"comm_loss": 1.5}, "comm_loss"), ({"comm_loss": True}, "comm_loss"),
    ({"comm_latency": -1}, "comm_latency"), ({"comm_latency": 1.5}, "comm_latency"),
    ({"comm_latency": 300}, "comm_latency"), ({"comm_bandwidth": -3}, "comm_bandwidth"),
    ({"comm_bandwidth": 2.0}, "comm_bandwidth"),
])
def test_out_of_range_constraints_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EnvConfig(**kwargs)


def test_env_overrides_parse_typed_values():
    assert parse_env_overrides(["comm_loss=0.2", "comm_latency=3", "use_action_mask=false"]) == {
        "comm_loss": 0.2, "comm_latency": 3, "use_action_mask": False}
    assert parse_env_overrides(["comm_loss=0,0.3,0.6"], several=True) == {"comm_loss": [0.0, 0.3, 0.6]}
    assert parse_env_overrides(["obstacle_density=0.1:0.2"]) == {"obstacle_density": (0.1, 0.2)}
    cfg = EnvConfig().replace(**parse_env_overrides(["comm_bandwidth=50"]))
    assert EnvConfig.from_dict(cfg.to_dict()) == cfg and cfg.comm_bandwidth == 50


@pytest.mark.parametrize("item,match", [
    ("comm_los=0.2", "comm_los"), ("comm_latency=0.5", "comm_latency"), ("comm_loss", "key=value"),
    ("comm_loss=abc", "comm_loss"), ("comm_loss=nan", "comm_loss"),
])
def test_bad_env_overrides_name_the_key(item, match):
    with pytest.raises(UserError, match=match):
        parse_env_overrides([item])


# -------------------------------------------------------------------------------------------------
# evaluate --env (sweeps) and train --env


def test_evaluate_sweeps_env_fields_on_the_same_arenas(tmp_path, capsys):
    import json

    from explore_viz.cli import main

    common = ["--episodes", "3", "--max-steps", "120", "--grid-size", "12", "--agents", "2", "--num-envs", "3"]
    assert main(["evaluate", "--policy", "frontier", "--policy", "random", *common, "--out", str(tmp_path / "plain")]) == 0
    assert main(["evaluate", "--policy", "frontier", "random", *common, "--env", "comm_loss=0,1",
                 "--env", "comm_latency=0,3", "--out", str(tmp_path / "sweep")]) == 0
    assert "comm_loss" in capsys.readouterr().out
    plain = json.loads((tmp_path / "plain" / "results.json").read_text())["summary"]
    data = json.loads((tmp_path / "sweep" / "env_sweep.json").read_text())
    assert data["episodes"] == 3 and (tmp_path / "sweep" / "env_sweep.png").is_file()
    loss = data["sweep"]["comm_loss"]
    assert loss["values"] == [0.0, 1.0] and set(loss["policies"]) == {"frontier", "random"}
    for name in ("frontier", "random"):
        # value 0 is the default env on the same arenas: the plain evaluation's numbers
        for key in ("n_steps_mean", "robustness", "d_shared_mean"):
            assert loss["policies"][name][key][0] == plain[name][key]
        assert loss["policies"][name]["d_shared_mean"][1] == 0  # every link fails: nothing is shared
    assert plain["frontier"]["d_shared_mean"] > 0
    assert data["sweep"]["comm_latency"]["values"] == [0, 3]


@pytest.mark.parametrize("item,match", [("comm_los=0.1", "comm_los"), ("comm_loss=0.5,2", "comm_loss"),
                                        ("comm_latency=x", "comm_latency")])
def test_evaluate_bad_env_is_a_one_line_error(item, match):
    from explore_viz.learn.evaluate import EvaluateArgs, run_evaluate

    with pytest.raises(UserError, match=match):
        run_evaluate(EvaluateArgs(policy=["frontier"], episodes=1, grid_size=12, agents=2, env=[item]))


def test_train_under_a_constraint_records_it_and_evaluates_under_another(tmp_path):
    import json

    from explore_viz.learn.evaluate import EvaluateArgs, run_evaluate
    from explore_viz.learn.train import TrainArgs, run_train

    def args(out=tmp_path / "run", **kw):
        return TrainArgs(case=4, out=out, episodes=2, seed=7, arch="compact", num_envs=2, grid_size=12, agents=2,
                         max_steps=20, checkpoint_every=1, eval_episodes=0, threads=1, progress=False, **kw)

    assert run_train(args(env=["comm_loss=0.2", "comm_latency=2"])) == 0
    meta = json.loads((tmp_path / "run" / "policy.json").read_text())
    assert meta["env_config"]["comm_loss"] == 0.2 and meta["env_config"]["comm_latency"] == 2
    assert "--env comm_loss=0.2 comm_latency=2" in meta["training"]["command"]
    with pytest.raises(UserError, match="env"):  # resuming under another setting is refused
        run_train(args(env=["comm_loss=0.3"], resume=True))
    with pytest.raises(UserError, match="comm_bandwith"):
        run_train(args(env=["comm_bandwith=3"], out=tmp_path / "other"))
    assert run_evaluate(EvaluateArgs(policy=[str(tmp_path / "run")], episodes=2, max_steps=40, num_envs=2,
                                     env=["comm_loss=0,0.5"], out=tmp_path / "ev")) == 0
    assert json.loads((tmp_path / "ev" / "env_sweep.json").read_text())["env_config"]["comm_latency"] == 2
