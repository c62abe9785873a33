"""The app and ROS maps / user policies, server side (no browser): Load a map YAML, Save one by
extension, Upload refused, user code only from the command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import explore_viz.app.policies as app_policies
from explore_viz.app.session import Session
from explore_viz.env import Arena, load_arena, save_arena
from explore_viz.errors import UserError

POLICY = '''
class Still:
    def __init__(self, config):
        self.agents = config.agent_names

    def reset(self, seed):
        pass

    def act(self, observations):
        return {a: 0 for a in observations}


class Bad(Still):
    def act(self, observations):
        return {a: 12 for a in observations}
'''


def lab_map(folder: Path, n: int = 12) -> Path:
    grid = np.zeros((n, n), dtype=np.uint8)
    grid[3:9, 6] = 1
    save_arena(Arena("lab", grid, 0.5, starts=[(1, 1), (1, 10), (10, 1), (10, 10)]), folder / "lab.yaml")
    return folder / "lab.yaml"


def test_load_a_map_yaml_and_save_one_by_extension(tmp_path: Path) -> None:
    path = lab_map(tmp_path)
    s = Session(policy="frontier", seed=0, grid_size=12)  # serve --arena sizes the session from the map
    s.editor.load_arena_file(path)
    np.testing.assert_array_equal(s.env.arena, load_arena(path).grid)
    assert [tuple(p) for p in s.starts] == [(1, 1), (1, 10), (10, 1), (10, 10)]
    out = s.editor.save_arena_file(tmp_path / "saved.yaml")
    assert yaml.safe_load(out.read_text())["image"] == "saved.pgm" and (tmp_path / "saved.pgm").is_file()
    np.testing.assert_array_equal(load_arena(out).grid, s.env.arena)
    with pytest.raises(UserError, match="not Upload"):
        s.editor.load_arena_bytes("lab.yaml", path.read_bytes())
    big = Session(policy="frontier", seed=0)  # 50x50: the 12x12 map does not fit, one line, nothing changes
    before = big.env.arena.copy()
    with pytest.raises(UserError, match="12x12, the app runs 50x50"):
        big.editor.load_arena_file(path)
    np.testing.assert_array_equal(big.env.arena, before)


def test_user_code_runs_only_when_named_on_the_command_line(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "mine.py").write_text(POLICY)
    spec = f"{tmp_path / 'mine.py'}:Still"
    monkeypatch.setattr(app_policies, "_command_line_code", [])
    s = Session(policy="frontier", seed=0)
    with pytest.raises(UserError, match="only when named on the command line"):
        s.set_policy(spec)  # what a browser could send
    assert s.policy_spec == "frontier"
    app_policies.allow_command_line_code([spec, "frontier", "policies/case4"])
    assert app_policies.policy_choices()[-2:] == [spec, "manual"]
    s.set_policy(spec)
    assert s.policy_spec == spec
    s.step()
    assert s.snapshot().step == 1


def test_a_failing_user_policy_is_one_message_and_no_run_moves(tmp_path: Path, monkeypatch) -> None:
    (tmp_path / "mine.py").write_text(POLICY)
    bad = f"{tmp_path / 'mine.py'}:Bad"
    monkeypatch.setattr(app_policies, "_command_line_code", [])
    app_policies.allow_command_line_code([bad])
    s = Session(policy="frontier", seed=0)
    s.runs.compare(["frontier", bad])
    before = [r.env.step_count for r in s.runs]
    with pytest.raises(UserError, match="action 12 for agent_0 is not an integer 0-9") as err:
        s.step()
    assert "\n" not in str(err.value) and "mine.py:Bad" in str(err.value)
    assert [r.env.step_count for r in s.runs] == before == [0, 0]
