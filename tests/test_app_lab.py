"""The app as a lab bench, server side: compare runs in lockstep, fork from any step, watch a
training folder. Browser tests of the same are in test_browser_lab.py."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from explore_viz.app.session import Session
from explore_viz.errors import UserError

ROOT = Path(__file__).resolve().parent.parent


def _state(snap) -> tuple:
    return (snap.step, snap.positions.tolist(), snap.maps.tobytes(), snap.links.tolist(), snap.d_shared,
            snap.returns.tolist(), snap.history["team"].tolist())


def test_compare_runs_two_policies_in_lockstep_on_the_same_layout() -> None:
    s = Session(policy="random", seed=3, grid_size=20)
    s.compare(["random", "frontier"])
    snap = s.snapshot()
    assert [r.run_name for r in snap.runs] == ["random", "frontier"]
    assert [r.policy for r in snap.runs] == ["random", "frontier"]
    for _ in range(6):
        assert s.step()
    snap = s.snapshot()
    a, b = snap.runs
    assert a.step == b.step == 6
    assert np.array_equal(a.arena, b.arena) and a.starts == b.starts
    assert len(a.history["team"]) == len(b.history["team"]) == 7
    # same arena and starts, different policies: the two runs went different ways
    assert a.positions.tolist() != b.positions.tolist()
    s.reset()  # applies to every run
    assert [r.step for r in s.snapshot().runs] == [0, 0]
    s.single_run()
    assert s.snapshot().others == []


def test_compare_replays_the_same_run_as_a_plain_session() -> None:
    """Run 1 of a compare steps exactly as a session of that policy alone would."""
    alone = Session(policy="frontier", seed=5, grid_size=20)
    s = Session(policy="random", seed=5, grid_size=20)
    s.compare(["random", "frontier"])
    for _ in range(8):
        alone.step()
        s.step()
    assert _state(s.snapshot().others[0])[1:] == _state(alone.snapshot())[1:]


def test_fork_copies_the_exact_state_and_steps_identically() -> None:
    s = Session(policy="random", seed=1, grid_size=20)
    for _ in range(7):
        s.step()
    k = s.fork()
    assert k == 1 and s.selected == 1
    orig, fork = s.snapshot().runs
    assert fork.run_name == "random fork@7"
    assert _state(fork) == _state(orig)  # the fork's first state is the original's at step 7
    for _ in range(5):
        s.step()
    orig, fork = s.snapshot().runs
    assert fork.step == 12 and _state(fork) == _state(orig)  # same policy object copied: same steps


def test_fork_with_another_policy_starts_from_the_same_state() -> None:
    from explore_viz.env.grid import STAY

    s = Session(policy="random", seed=2, grid_size=20)
    for _ in range(4):
        s.step()
    s.fork(policy="manual")
    orig, fork = s.snapshot().runs
    assert _state(fork) == _state(orig) and fork.policy == "manual"
    at_fork = fork.positions.tolist()
    for a in s.agents:
        s.set_manual_action(a, STAY)
    s.step()
    orig, fork = s.snapshot().runs
    assert fork.step == orig.step == 5
    assert fork.last_actions == ["stay"] * 4 and fork.positions.tolist() == at_fork


def test_force_comm_acts_on_the_selected_run_only() -> None:
    s = Session(policy="manual", seed=0, grid_size=20)
    s.fork()
    s.select_run(1)
    s.force_comm("agent_0")
    s.step()
    orig, fork = s.snapshot().runs
    assert fork.last_actions[0] == "comm" and orig.last_actions[0] != "comm"
    assert fork.comm_actions == 1 and orig.comm_actions == 0


def test_bad_policy_in_compare_changes_nothing(tmp_path: Path) -> None:
    other = tmp_path / "grid30"
    other.mkdir()
    meta = json.loads((ROOT / "policies" / "case4" / "policy.json").read_text())
    meta["grid_size"] = 30
    (other / "policy.json").write_text(json.dumps(meta))
    s = Session(policy="random", seed=0, grid_size=50)
    s.step()
    before = _state(s.snapshot())
    with pytest.raises(UserError, match="30x30 grid"):
        s.compare(["random", str(other)])
    with pytest.raises(UserError, match="2 to 4"):
        s.compare(["random"])
    assert len(s.runs) == 1 and _state(s.snapshot()) == before


def test_fork_limits() -> None:
    s = Session(policy="random", seed=0, grid_size=20)
    for _ in range(3):
        s.fork()
    with pytest.raises(UserError, match="at most 4"):
        s.fork()
    assert len(s.runs) == 4
