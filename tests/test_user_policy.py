"""--policy FILE.py:NAME / package.module:NAME: the user's own policy, evaluated exactly as it
steps by hand, and every bad one refused in one line with nothing written."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from explore_viz.cli import main
from explore_viz.env import EnvConfig, ExplorationEnv, load_arena, metrics
from explore_viz.errors import UserError
from explore_viz.learn.episodes import eval_seed
from explore_viz.learn.policy import is_baseline, is_user_policy, load_policy
from explore_viz.learn.user_policy import user_policy_spec

POLICY = '''
import numpy as np

class Wander:
    """Uniform over the allowed actions, from an RNG seeded each episode."""

    def __init__(self, config):
        self.n = config.n_agents
        self.rng = None

    def reset(self, seed):
        self.rng = np.random.default_rng(seed)

    def act(self, observations):
        return {a: int(self.rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in observations.items()}


class Batched(Wander):
    def act_batch(self, obs, masks):
        return np.argmax(masks, axis=-1)


def broken(config):
    raise RuntimeError("no GPU here")


class Raises(Wander):
    def act(self, observations):
        return {a: 1 // 0 for a in observations}


class TooBig(Wander):
    def act(self, observations):
        return {a: 12 for a in observations}


class Missing(Wander):
    def act(self, observations):
        return {a: 0 for a in sorted(observations)[:-1]}
'''

ROWS = ["..........", "..##......", "..##...#..", ".......#..", "..........",
        "....##....", "....##....", "#.........", "#.....###.", ".........."]


@pytest.fixture()
def files(tmp_path: Path) -> Path:
    (tmp_path / "mine.py").write_text(POLICY)
    arena = {"name": "ten", "rows": ROWS, "starts": [[0, 0], [0, 9], [9, 0], [9, 9]]}
    (tmp_path / "ten.json").write_text(json.dumps(arena))
    return tmp_path


def test_specs_are_told_apart() -> None:
    assert user_policy_spec("mine.py:Wander") == ("mine.py", "Wander")
    assert user_policy_spec("pkg.mod:make") == ("pkg.mod", "make")
    assert is_baseline("frontier:comm=2") and not is_user_policy("frontier:comm=2")
    assert not is_user_policy("policies/case4") and not is_user_policy("frontier")
    assert not is_user_policy("dir/with space.txt:x")


def test_evaluate_episodes_equal_the_policy_stepped_by_hand(files: Path, capsys) -> None:
    out = files / "out"
    spec = f"{files / 'mine.py'}:Wander"
    assert main(["evaluate", "--policy", spec, "--arenas", str(files / "ten.json"), "--episodes", "3",
                 "--max-steps", "60", "--seed", "2", "--out", str(out)]) == 0
    with open(out / "episodes.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3
    results = json.loads((out / "results.json").read_text())
    assert results["env_config"]["grid_size"] == 10  # the env took the arena's size
    arena = load_arena(files / "ten.json")
    config = EnvConfig(grid_size=10, max_steps=60)
    sys.path.insert(0, str(files))
    try:
        import mine  # the same class, stepped by hand
    finally:
        sys.path.remove(str(files))
    for j, row in enumerate(rows):
        env = ExplorationEnv(config)
        obs, _ = env.reset(seed=eval_seed(2, j), options={"arena": arena.grid, "starts": arena.starts})
        policy = mine.Wander(config)
        policy.reset(eval_seed(2, j))
        curve = []
        while env.agents:
            obs, *_ = env.step(policy.act(obs))
            curve.append(round(env.team_coverage, 4))
        n_steps = metrics.steps_to_target(curve, config.coverage_target)
        assert int(row["steps_run"]) == env.step_count
        assert row["n_steps"] == ("" if n_steps is None else str(n_steps))
        assert float(row["final_coverage"]) == pytest.approx(env.team_coverage, abs=1e-4)
        assert float(row["jaccard"]) == pytest.approx(metrics.mean_jaccard(env.core.maps[0, :, 0]), abs=1e-4)
        assert int(row["d_shared"]) == env.d_shared
    assert len({r["steps_run"] + r["final_coverage"] for r in rows}) > 1  # the episodes differ


def test_act_batch_is_used_when_present(files: Path) -> None:
    config = EnvConfig(grid_size=10)
    policy = load_policy(f"{files / 'mine.py'}:Batched", config)
    masks = np.zeros((2, 4, 10), dtype=np.int8)
    masks[:, :, 3] = 1
    got = policy.act_batch(np.zeros((2, 4, 3, 10, 10), dtype=np.uint8), masks)
    np.testing.assert_array_equal(got, np.full((2, 4), 3))


def test_a_module_path_spec_loads(files: Path, monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(files))
    policy = load_policy("mine:Wander", EnvConfig(grid_size=10))
    env = ExplorationEnv(EnvConfig(grid_size=10))
    obs, _ = env.reset(seed=0)
    policy.reset()
    actions = policy.act(obs)
    assert sorted(actions) == env.possible_agents and all(0 <= v <= 9 for v in actions.values())


@pytest.mark.parametrize("target,message", [
    ("nowhere.py:Wander", "nowhere.py does not exist"),
    ("mine.py:Absent", "has no 'Absent'"),
    ("mine.py:broken", "broken(config) raised RuntimeError: no GPU here"),
    ("mine.py:Raises", "act raised ZeroDivisionError"),
    ("mine.py:TooBig", "action 12 for agent_0 is not an integer 0-9"),
    ("mine.py:Missing", "no action for agent_3"),
    ("no_such_module_here:Wander", "no module named 'no_such_module_here'"),
])
def test_bad_policies_fail_in_one_line_and_write_nothing(files: Path, capsys, target: str, message: str) -> None:
    spec = str(files / target) if ".py" in target else target
    out = files / "out"
    code = main(["evaluate", "--policy", spec, "--arenas", str(files / "ten.json"), "--episodes", "2",
                 "--max-steps", "20", "--out", str(out)])
    err = capsys.readouterr().err
    lines = [x for x in err.replace("\r", "\n").splitlines() if x.strip() and "ep/s" not in x]  # less the progress bar
    assert code == 2 and len(lines) == 1 and lines[0].startswith("explore-viz: error: "), err
    assert message in lines[0] and (target.split(":")[0] in lines[0])
    assert not out.exists()
    with pytest.raises(UserError, match=message.replace("(", r"\(").replace(")", r"\)")):
        p = load_policy(spec, EnvConfig(grid_size=10))
        env = ExplorationEnv(EnvConfig(grid_size=10))
        obs, _ = env.reset(seed=0)
        p.reset()
        p.act(obs)
