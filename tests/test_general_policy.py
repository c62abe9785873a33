"""The ``general`` architecture: one shared actor for any team size, arena size and range;
training over a distribution of configurations; evaluate --grid (hand-worked cases)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.errors import UserError
from explore_viz.learn.checkpoint import load_tensors
from explore_viz.learn.configs import (ConfigDistribution, FieldRange, parse_distribution, scaled_max_steps,
                                       training_shape)
from explore_viz.learn.evaluate import EvaluateArgs, run_evaluate
from explore_viz.learn.networks import build_actor, build_critic, general_vector
from explore_viz.learn.policy import NetworkPolicy, load_policy, save_policy_folder
from explore_viz.learn.train import TrainArgs, run_train


def _obs_of(config: EnvConfig, arena: np.ndarray, starts: list[tuple[int, int]]) -> dict:
    env = ExplorationEnv(config)
    obs, _ = env.reset(seed=0, options={"arena": arena, "starts": starts})
    return obs


def _logits(actor: torch.nn.Module, ob: dict) -> torch.Tensor:
    o = torch.from_numpy(ob["observation"][None])
    m = torch.from_numpy(ob["action_mask"][None])
    with torch.no_grad():
        return actor(o, m)


def test_scaled_budget_hand_numbers() -> None:
    assert scaled_max_steps(EnvConfig()) == 1000  # the paper's 4 agents on 50 x 50
    assert scaled_max_steps(EnvConfig(n_agents=2, grid_size=80)) == 5120  # 3200 cells each: 1000 * 3200 / 625
    assert scaled_max_steps(EnvConfig(n_agents=8, grid_size=32)) == 250  # 128 cells each -> 205, the floor
    assert scaled_max_steps(EnvConfig(n_agents=16, grid_size=128)) == 1638  # 1024 cells each


def test_training_shape_keeps_an_updates_agent_steps() -> None:
    base = EnvConfig(max_steps=400)
    config, envs = training_shape(EnvConfig(n_agents=4, grid_size=50), base, num_envs=16)
    assert (config.max_steps, envs) == (400, 16)  # the paper's configuration: as given
    config, envs = training_shape(EnvConfig(n_agents=2, grid_size=80), base, num_envs=16)
    assert config.max_steps == 800  # 2048 capped at 2 x 400
    assert envs == 16  # 16 * 4 * 400 / (2 * 800)
    config, envs = training_shape(EnvConfig(n_agents=8, grid_size=32), base, num_envs=16)
    assert config.max_steps == 100  # 82 -> the floor
    assert envs == 32  # 25600 / 800


def test_distribution_parsing_and_membership() -> None:
    d = parse_distribution(["n_agents=2:8", "grid_size=32:80", "comm_range=2.5,5,10", "comm_loss=0.1"], EnvConfig())
    assert d.base.comm_loss == 0.1 and d.varied
    assert d.to_dict() == {"n_agents": {"range": [2, 8]}, "grid_size": {"range": [32, 80]},
                           "comm_range": {"choices": [2.5, 5.0, 10.0]}}
    assert d.contains(EnvConfig(n_agents=8, grid_size=32, comm_range=10.0, comm_loss=0.1))
    outside = d.outside(EnvConfig(n_agents=12, grid_size=128, comm_range=5.0, comm_loss=0.1))
    assert outside == ["n_agents=12 (trained on 2:8)", "grid_size=128 (trained on 32:80)"]
    assert d.outside(EnvConfig(n_agents=4, grid_size=50, comm_range=7.5, comm_loss=0.1)) == [
        "comm_range=7.5 (trained on 2.5,5,10)"]
    again = ConfigDistribution.from_dict(d.base, d.to_dict())
    assert again == d
    drawn = [d.for_update(0, u) for u in range(40)]
    assert drawn == [d.for_update(0, u) for u in range(40)]  # --resume draws the same ones
    assert {c.n_agents for c in drawn} <= set(range(2, 9)) and len({c.n_agents for c in drawn}) > 3
    assert {c.comm_range for c in drawn} == {2.5, 5.0, 10.0}
    assert FieldRange("n_agents", low=2, high=3).values() == [2, 3]


def test_base_share_trains_that_share_of_updates_at_the_base_configuration() -> None:
    items = ["n_agents=2:8", "grid_size=32:80"]
    plain = parse_distribution(items, EnvConfig())
    assert parse_distribution(items, EnvConfig(), 0.0) == plain  # 0: the draws of a run without it
    always = parse_distribution(items, EnvConfig(), 1.0)
    assert all(always.for_update(0, u) == EnvConfig() for u in range(20))
    half = parse_distribution(items, EnvConfig(), 0.5)
    drawn = [half.for_update(7, u) for u in range(400)]
    at_base = sum(c == EnvConfig() for c in drawn)
    # the base itself is 1 of 7 x 49 draws of the distribution: about 200 of 400, not ~1
    assert 150 <= at_base <= 250 and len({(c.n_agents, c.grid_size) for c in drawn}) > 50
    assert half.to_dict()["base_share"] == 0.5 and "base_share" not in plain.to_dict()
    assert ConfigDistribution.from_dict(EnvConfig(), half.to_dict()) == half
    with pytest.raises(UserError, match=r"--base-share must be in \[0, 1\]"):
        parse_distribution(items, EnvConfig(), 1.5)
    with pytest.raises(UserError, match="--base-share needs a distribution"):
        parse_distribution(["comm_loss=0.1"], EnvConfig(), 0.5)
    with pytest.raises(ValueError, match="base_share must be a number"):
        ConfigDistribution.from_dict(EnvConfig(), {"base_share": "half"})


@pytest.mark.parametrize("items, message", [
    (["n_agents=8:2"], "low must not exceed high"),
    (["n_agents=a:b"], "expected low:high"),
    (["comm_range=2.5,2.7"], "whole number of cells"),
    (["study_case=1,2"], "only n_agents"),
    (["n_agents=2:8", "n_agents=3,4"], "names a field twice"),
])
def test_bad_distributions_are_one_line(items, message) -> None:
    with pytest.raises(UserError, match=message):
        parse_distribution(items, EnvConfig())


def test_weights_do_not_depend_on_grid_or_team() -> None:
    small, large = build_actor("general", 32), build_actor("general", 80)
    assert {k: v.shape for k, v in small.state_dict().items()} == {k: v.shape for k, v in large.state_dict().items()}
    critic = build_critic("general", 50)
    for n, N in ((32, 2), (80, 8)):  # the same critic weights take any state
        env = ExplorationEnv(EnvConfig(grid_size=n, n_agents=N))
        env.reset(seed=1)
        assert critic(torch.from_numpy(env.state()[None])).shape == (1, 1)


def test_same_actor_weights_run_at_32_and_80_within_the_mask() -> None:
    torch.manual_seed(0)
    actor = build_actor("general", 50)
    policy = NetworkPolicy([actor], "general", seed=0)
    for n, N in ((32, 3), (80, 8)):
        env = ExplorationEnv(EnvConfig(grid_size=n, n_agents=N))
        obs, _ = env.reset(seed=2)
        policy.reset()
        for _ in range(5):
            actions = policy.act(obs)
            assert sorted(actions) == sorted(env.agents)
            for agent, a in actions.items():
                assert obs[agent]["action_mask"][a] == 1
            obs, *_ = env.step(actions)


def test_an_agent_out_of_comm_range_does_not_change_the_action_distribution() -> None:
    """agent_0 at (2, 2) on an empty 32 x 32 arena, comm range 2.5 m (5 cells): an agent at
    (29, 29) is outside its comm square, so agent_0's observation, and so its logits, are those
    of agent_0 alone; an agent at (2, 6) is linked (Chebyshev 4 <= 5) and does change them."""
    torch.manual_seed(0)
    actor = build_actor("general", 32)
    arena = np.zeros((32, 32), dtype=np.int8)
    alone = _obs_of(EnvConfig(grid_size=32, n_agents=1, comm_range=2.5), arena, [(2, 2)])["agent_0"]
    far = _obs_of(EnvConfig(grid_size=32, n_agents=2, comm_range=2.5), arena, [(2, 2), (29, 29)])["agent_0"]
    near = _obs_of(EnvConfig(grid_size=32, n_agents=2, comm_range=2.5), arena, [(2, 2), (2, 6)])["agent_0"]
    assert torch.equal(_logits(actor, alone), _logits(actor, far))
    assert not torch.equal(_logits(actor, alone), _logits(actor, near))


def test_general_vector_reads_links_and_the_comm_range() -> None:
    arena = np.zeros((32, 32), dtype=np.int8)
    for comm_range, pad in ((2.5, 5), (5.0, 10)):
        obs = _obs_of(EnvConfig(grid_size=32, n_agents=3, comm_range=comm_range), arena, [(16, 16), (16, 19), (18, 16)])
        raw = obs["agent_0"]["observation"][None]
        v = general_vector(raw, np.zeros(1, dtype=np.uint8))[0]
        assert v[8] == 1.0 and v[9] == pytest.approx(2 / 3)  # two linked agents: 2 / (1 + 2)
        assert v[13] == pytest.approx(pad / 20)


def test_policy_folder_of_a_shared_actor_runs_any_team_and_warns_outside(tmp_path) -> None:
    actor = build_actor("general", 50)
    save_policy_folder(tmp_path / "g", [actor], "general", EnvConfig(),
                       train_configs={"n_agents": {"range": [2, 8]}, "grid_size": {"range": [32, 80]}})
    meta = json.loads((tmp_path / "g" / "policy.json").read_text())
    assert meta["shared_actor"] is True and sorted(p.name for p in (tmp_path / "g").iterdir()) == [
        "agent_0.safetensors", "policy.json"]
    inside = load_policy(tmp_path / "g", EnvConfig(n_agents=8, grid_size=32))
    assert inside.warning is None and inside.n_agents == 8
    outside = load_policy(tmp_path / "g", EnvConfig(n_agents=12, grid_size=50))
    assert outside.warning == (f"warning: policy {tmp_path / 'g'} runs outside its training configurations: "
                               "n_agents=12 (trained on 2:8)")
    with pytest.raises(UserError, match="at least 8x8"):
        load_policy(tmp_path / "g", EnvConfig(grid_size=5, n_agents=2))


def _general_args(out, episodes: int, **kw) -> TrainArgs:
    args = TrainArgs(case=4, out=out, episodes=episodes, seed=0, arch="general", num_envs=2, max_steps=20,
                     grid_size=16, agents=2, eval_episodes=0, progress=False, checkpoint_every=1, ppo_epochs=1,
                     critic_epochs=1, actor_minibatches=1,
                     env=["n_agents=2:3", "grid_size=12:16", "comm_range=2.5,5"])
    for k, v in kw.items():
        setattr(args, k, v)
    return args


@pytest.mark.slow
def test_training_over_a_distribution_resumes_exactly(tmp_path) -> None:
    assert run_train(_general_args(tmp_path / "full", 6)) == 0  # 3 updates
    assert run_train(_general_args(tmp_path / "part", 4)) == 0
    assert run_train(_general_args(tmp_path / "part", 6, resume=True)) == 0
    a = load_tensors(tmp_path / "full" / "checkpoint" / "state.safetensors")
    b = load_tensors(tmp_path / "part" / "checkpoint" / "state.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    meta = json.loads((tmp_path / "part" / "policy.json").read_text())
    assert meta["arch"] == "general" and meta["shared_actor"] is True
    assert meta["train_configs"]["n_agents"] == {"range": [2, 3]}
    assert "MAPPO" in meta["training"]["algorithm"]
    assert "--env n_agents=2:3 grid_size=12:16 comm_range=2.5,5" in meta["training"]["command"]
    other = _general_args(tmp_path / "part", 8, resume=True, env=["n_agents=2:4", "grid_size=12:16", "comm_range=2.5,5"])
    with pytest.raises(UserError, match="env"):
        run_train(other)


def test_a_distribution_needs_a_shared_architecture(tmp_path) -> None:
    with pytest.raises(UserError, match="shared architecture"):
        run_train(_general_args(tmp_path / "x", 2, arch="compact"))
    assert not (tmp_path / "x").exists()


def test_evaluate_grid_writes_every_cell_and_marks_what_cannot_run(tmp_path, capsys) -> None:
    fixed = tmp_path / "fixed"
    save_policy_folder(fixed, [build_actor("compact", 16)] * 2, "compact", EnvConfig(grid_size=16, n_agents=2))
    args = EvaluateArgs(policy=["frontier", str(fixed)], episodes=2, seed=0, grid=True, out=tmp_path / "out",
                        env=["n_agents=2,3", "grid_size=16,20"])
    assert run_evaluate(args) == 0
    grid = json.loads((tmp_path / "out" / "env_grid.json").read_text())["grid"]
    assert grid["policies"] == ["frontier", str(fixed), "coordinated"]  # the reference joins
    cells = {(c["values"]["n_agents"], c["values"]["grid_size"]): c for c in grid["cells"]}
    assert sorted(cells) == [(2, 16), (2, 20), (3, 16), (3, 20)]
    assert cells[(2, 20)]["max_steps"] == 320  # 1000 * 200 / 625
    assert "error" not in cells[(2, 16)]["policies"][str(fixed)]  # its own configuration runs
    assert "error" in cells[(3, 20)]["policies"][str(fixed)]
    table = (tmp_path / "out" / "env_grid.md").read_text()
    assert "n/a" in table and (tmp_path / "out" / "env_grid.png").stat().st_size > 0
    with pytest.raises(UserError, match="--grid needs"):
        run_evaluate(EvaluateArgs(policy=["frontier"], episodes=1, grid=True))
