"""Every script in examples/ runs (small settings) and does what it says."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import yaml

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def example(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"example_{name.split('_')[0]}", EXAMPLES / name)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_examples_are_numbered() -> None:
    names = sorted(p.name for p in EXAMPLES.glob("[0-9][0-9]_*.py"))
    assert [n[:2] for n in names] == ["01", "02", "03", "04", "05"]


def test_01_steps_the_pettingzoo_env(capsys) -> None:
    assert example("01_step_pettingzoo.py").main(["--grid-size", "12", "--max-steps", "30"]) == 0
    out = capsys.readouterr().out
    assert "observation (3, 12, 12) uint8" in out and "agent_3: return" in out


def test_02_evaluates_a_policy_from_its_own_file(tmp_path: Path, capsys) -> None:
    out = tmp_path / "02"
    assert example("02_my_policy.py").main(["--episodes", "2", "--grid-size", "16", "--max-steps", "60",
                                            "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    mine, frontier, random = results["summary"]
    assert mine.endswith("my_policy.py:NearestUnknown") and (frontier, random) == ("frontier", "random")
    assert results["summary"][mine]["robustness"] >= results["summary"][random]["robustness"]
    assert "explore-viz serve --policy" in capsys.readouterr().out


def test_02s_policy_explores_a_small_arena() -> None:
    from explore_viz.env import EnvConfig, ExplorationEnv

    mine = example("my_policy.py")
    config = EnvConfig(grid_size=12, n_agents=2, max_steps=200)
    env = ExplorationEnv(config)
    obs, _ = env.reset(seed=3)
    policy = mine.NearestUnknown(config)
    policy.reset(3)
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
    assert env.team_coverage >= config.coverage_target  # walks to the unknown until the target is met


def test_03_loads_evaluates_and_saves_a_ros_map(tmp_path: Path, capsys) -> None:
    out = tmp_path / "03"
    assert example("03_ros_map.py").main(["--episodes", "2", "--out", str(out)]) == 0
    assert "20x20 cells of 0.5 m" in capsys.readouterr().out  # 10 m x 8 m, padded to a square
    d = yaml.safe_load((out / "lab-cells.yaml").read_text())
    assert d["image"] == "lab-cells.pgm" and d["resolution"] == 0.5
    results = json.loads((out / "evaluate" / "results.json").read_text())
    assert results["env_config"]["grid_size"] == 20


@pytest.mark.slow
def test_04_reads_a_recording_back(tmp_path: Path, capsys) -> None:
    assert example("04_read_recording.py").main(["--steps", "15", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "/metrics/team_coverage" in out and "... step 15 " in out


@pytest.mark.slow
def test_05_trains_a_small_policy(tmp_path: Path) -> None:
    assert example("05_train_small.py").main(["--episodes", "4", "--out", str(tmp_path)]) == 0
    meta = json.loads((tmp_path / "policy" / "policy.json").read_text())
    assert meta["grid_size"] == 12 and meta["n_agents"] == 2
    assert np.isfinite(meta["training"]["agent_steps"])
