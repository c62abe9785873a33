"""Server-side logic of the live app (no browser): edits, refusals, comm overrides, files.

Hand-worked layout used throughout: a 50x50 arena whose only obstacles are the outer ring,
agents starting on row y=1. Detection padding is 2 cells, comm padding 10.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from explore_viz.app.geometry import ray_to_cell
from explore_viz.app.layout import EditRefused, check_layout, free_components
from explore_viz.app.session import Session
from explore_viz.env import EnvConfig
from explore_viz.errors import UserError

N = 50


def ring_arena() -> np.ndarray:
    g = np.zeros((N, N), np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    return g


def write_arena(path: Path, grid: np.ndarray, starts: list[tuple[int, int]] | None) -> Path:
    rows = ["".join("#" if v else "." for v in row) for row in grid[::-1]]  # first row = top
    d: dict = {"name": path.stem, "cell_size": 0.5, "rows": rows}
    if starts is not None:
        d["starts"] = [list(s) for s in starts]
    path.write_text(json.dumps(d))
    return path


@pytest.fixture
def session(tmp_path: Path) -> Session:
    s = Session(policy="manual", seed=0)
    s.editor.load_arena_file(write_arena(tmp_path / "ring.json", ring_arena(), [(1, 1), (1, 3), (40, 40), (40, 44)]))
    return s


def test_loaded_layout(session: Session) -> None:
    assert session.env.arena.sum() == 4 * N - 4
    assert session.starts == [(1, 1), (1, 3), (40, 40), (40, 44)]
    assert [tuple(session.env.positions[a]) for a in session.agents] == session.starts
    assert session.snapshot().step == 0


def test_toggle_cell_and_back(session: Session) -> None:
    assert session.editor.toggle_cell(10, 10) == 1
    assert session.env.arena[10, 10] == 1 and session.env.arena.sum() == 4 * N - 4 + 1
    assert session.edits == 2  # the load counted as one edit
    assert session.editor.toggle_cell(10, 10) == 0
    assert session.env.arena.sum() == 4 * N - 4


def test_brush_sets_square_to_the_clicked_cells_opposite(session: Session) -> None:
    session.editor.toggle_cell(10, 10, brush=3)
    assert session.env.arena[9:12, 9:12].sum() == 9
    assert session.env.arena[8, 10] == 0 and session.env.arena[12, 10] == 0
    # Clicking inside the block again clears all nine cells (set to the clicked cell's opposite).
    session.editor.toggle_cell(10, 10, brush=3)
    assert session.env.arena[9:12, 9:12].sum() == 0


def test_edit_restarts_episode_on_the_new_arena(session: Session) -> None:
    session.steering.set_manual_action("agent_0", 2)  # right
    session.step()
    assert tuple(session.env.positions["agent_0"]) == (1, 2)
    session.editor.toggle_cell(20, 20)
    assert session.snapshot().step == 0
    assert tuple(session.env.positions["agent_0"]) == (1, 1)


def test_refuse_split_keeps_everything(session: Session, tmp_path: Path) -> None:
    g = ring_arena()
    g[1:48, 25] = 1  # wall across the arena, gap only at y=48
    session.editor.load_arena_file(write_arena(tmp_path / "wall.json", g, [(1, 1), (1, 3), (40, 40), (40, 44)]))
    assert free_components(session.env.arena) == 1
    session.steering.set_manual_action("agent_0", 0)  # up
    session.step()
    session.step()
    before = session.env.arena.copy()
    with pytest.raises(EditRefused, match="split into 2 disconnected parts"):
        session.editor.toggle_cell(48, 25)
    assert np.array_equal(session.env.arena, before)
    assert session.snapshot().step == 2  # the running episode was not touched
    assert tuple(session.env.positions["agent_0"]) == (3, 1)


def test_refuse_obstacle_on_a_start(session: Session) -> None:
    with pytest.raises(EditRefused, match=r"agent_0's start \(1, 1\) would be on an obstacle"):
        session.editor.toggle_cell(1, 1)
    with pytest.raises(EditRefused, match="agent_1's start"):
        session.editor.toggle_cell(2, 4, brush=3)  # the 3x3 brush covers (1, 3)..(3, 5)
    assert session.env.arena[1:4, 3:6].sum() == 0


def test_set_start(session: Session) -> None:
    session.editor.set_start("agent_2", 10, 12)
    assert tuple(session.env.positions["agent_2"]) == (10, 12)
    assert session.starts[2] == (10, 12)
    with pytest.raises(EditRefused, match=r"agent_2's start \(0, 5\) would be on an obstacle"):
        session.editor.set_start("agent_2", 0, 5)
    with pytest.raises(EditRefused, match="same cell"):
        session.editor.set_start("agent_2", 1, 1)
    with pytest.raises(EditRefused, match="outside"):
        session.editor.set_start("agent_2", 50, 3)
    assert session.starts[2] == (10, 12)


def test_check_layout_counts_parts() -> None:
    g = ring_arena()
    g[:, 10] = 1
    g[:, 20] = 1
    with pytest.raises(EditRefused, match="split into 3 disconnected parts"):
        check_layout(g, [(1, 1)], ["agent_0"])


def test_forced_comm_merges_hand_counted_cells(session: Session) -> None:
    # agent_0 at (1,1) knows y 0..3 x 0..3 (16 cells), agent_1 at (1,3) y 0..3 x 1..5 (20);
    # union 24 cells: agent_0 gains 8, agent_1 gains 4 -> D_shared = 12.
    assert session.env.d_shared == 0
    session.steering.force_comm("agent_0")
    session.steering.force_comm("agent_1")
    session.step()
    snap = session.snapshot()
    assert snap.last_actions[:2] == ["comm", "comm"]
    assert snap.last_actions[2:] == ["stay", "stay"]
    assert snap.merge_pairs == [(0, 1)]
    assert snap.d_shared == 12
    assert np.array_equal(snap.maps[0, 1], snap.maps[1, 1])
    assert int((snap.maps[0, 1] != 2).sum()) == 24
    # One-shot: the next step is back to the manual actions, nothing merges.
    session.step()
    snap = session.snapshot()
    assert snap.last_actions == ["stay"] * 4 and snap.merge_pairs == [] and snap.d_shared == 12


def test_single_forced_agent_merges_nothing(session: Session) -> None:
    session.steering.force_comm("agent_0")
    session.step()
    snap = session.snapshot()
    assert snap.last_actions[0] == "comm" and snap.merge_pairs == [] and snap.d_shared == 0


def test_all_communicate_now_and_always(session: Session) -> None:
    assert session.all_communicate_now()
    snap = session.snapshot()
    assert snap.step == 1 and snap.last_actions == ["comm"] * 4
    assert snap.merge_pairs == [(0, 1), (2, 3)]  # two networks, 39 cells apart
    session.steering.set_always_comm(True)
    session.step()
    assert session.snapshot().last_actions == ["comm"] * 4
    session.steering.set_always_comm(False)
    session.step()
    assert session.snapshot().last_actions == ["stay"] * 4


def test_two_agent_jaccard_by_hand(tmp_path: Path) -> None:
    s = Session(policy="manual", seed=0, n_agents=2)
    s.editor.load_arena_file(write_arena(tmp_path / "two.json", ring_arena(), [(1, 1), (1, 3)]))
    # Known sets: 16 and 20 cells, intersection y 0..3 x 1..3 = 12, union 24 -> J = 0.5.
    assert s.snapshot().jaccard == pytest.approx(0.5)


def test_reset_replays_the_episode(tmp_path: Path) -> None:
    s = Session(policy="random", seed=3)
    for _ in range(15):
        s.step()
    first = [tuple(s.env.positions[a]) for a in s.agents]
    s.reset()
    assert s.snapshot().step == 0
    for _ in range(15):
        s.step()
    assert [tuple(s.env.positions[a]) for a in s.agents] == first


def test_new_random_arena(session: Session) -> None:
    session.new_random_arena()
    assert session.seed == 1
    assert free_components(session.env.arena) == 1
    assert all(session.env.arena[y, x] == 0 for y, x in session.starts)
    session.new_random_arena(seed=7)
    assert session.seed == 7


def test_save_load_roundtrip(session: Session, tmp_path: Path) -> None:
    session.editor.toggle_cell(30, 5)
    out = session.editor.save_arena_file(tmp_path / "saved.json")
    d = json.loads(out.read_text())
    assert d["rows"][N - 1 - 30][5] == "#"  # first string is the top row
    assert d["starts"][0] == [1, 1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ring.json", "saved.json"]  # no temp left
    session.editor.toggle_cell(30, 5)
    session.editor.load_arena_file(out)
    assert session.env.arena[30, 5] == 1 and session.starts[0] == (1, 1)


def test_bad_arena_files(session: Session, tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no such arena file"):
        session.editor.load_arena_file(tmp_path / "missing.json")
    small = np.zeros((10, 10), np.uint8)
    with pytest.raises(UserError, match="10x10"):
        session.editor.load_arena_file(write_arena(tmp_path / "small.json", small, None))
    with pytest.raises(UserError):
        session.editor.save_arena_file(tmp_path / "no_such_dir" / "a.json")
    assert session.env.arena.sum() == 4 * N - 4  # nothing lost


def test_manual_action_and_bad_inputs(session: Session) -> None:
    session.steering.set_manual_action("agent_1", 0)  # up: (1,3) -> (2,3)
    session.step()
    assert tuple(session.env.positions["agent_1"]) == (2, 3)
    with pytest.raises(UserError):
        session.steering.set_manual_action("agent_9", 0)
    with pytest.raises(UserError):
        session.steering.set_manual_action("agent_0", 10)
    with pytest.raises(UserError):
        session.set_study_case(5)


def test_study_case_switch_keeps_layout(session: Session) -> None:
    session.set_study_case(2)
    assert session.config.study_case == 2 and session.starts[0] == (1, 1)
    assert session.env.arena.sum() == 4 * N - 4


def test_ray_to_cell() -> None:
    g = np.zeros((N, N), np.uint8)
    assert ray_to_cell(np.array([1.25, 1.25, 10.0]), np.array([0.0, 0.0, -1.0]), g, 0.5) == (2, 2)
    d = np.array([1.0, 0.0, -1.0]) / np.sqrt(2)
    # Hits the block-top plane z=0.5 at x=0.75 (cell x=1), the ground at x=1.25 (cell x=2).
    assert ray_to_cell(np.array([0.25, 0.25, 1.0]), d, g, 0.5) == (0, 2)
    g[0, 1] = 1
    assert ray_to_cell(np.array([0.25, 0.25, 1.0]), d, g, 0.5) == (0, 1)
    assert ray_to_cell(np.array([0.25, 0.25, 1.0]), np.array([0.0, 0.0, 1.0]), g, 0.5) is None


def test_upload_bytes_loads_the_arena(session: Session, tmp_path: Path) -> None:
    g = ring_arena()
    g[10, 10] = 1
    data = write_arena(tmp_path / "up.json", g, [(2, 2), (2, 4), (30, 30), (30, 34)]).read_bytes()
    session.editor.load_arena_bytes("up.json", data)
    assert session.env.arena[10, 10] == 1 and session.starts[0] == (2, 2)
    with pytest.raises(UserError, match="not valid JSON"):
        session.editor.load_arena_bytes("bad.json", b"{nope")
    assert session.starts[0] == (2, 2)


def test_policy_choices_and_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from explore_viz.app.policies import default_policy, policy_choices

    import explore_viz.paths as paths

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(paths, "SHIPPED_POLICIES", tmp_path / "shipped")  # no shipped policies
    assert default_policy() == "frontier"
    assert policy_choices()[-4:] == ["frontier", "coordinated", "random", "manual"]
    (tmp_path / "shipped" / "case1").mkdir(parents=True)
    (tmp_path / "shipped" / "case1" / "policy.json").write_text("{}")
    assert policy_choices()[0] == str(tmp_path / "shipped" / "case1")  # found from anywhere
    (tmp_path / "policies" / "case4").mkdir(parents=True)
    (tmp_path / "policies" / "case4" / "policy.json").write_text("{}")
    assert default_policy() == "policies/case4"
    assert policy_choices()[0] == "policies/case4"
    # another team or arena than the paper's: the general policy, which runs it, else frontier
    assert default_policy(EnvConfig(n_agents=8)) == "frontier"
    (tmp_path / "policies" / "general").mkdir(parents=True)
    (tmp_path / "policies" / "general" / "policy.json").write_text("{}")
    assert default_policy(EnvConfig(n_agents=8)) == "policies/general"
    assert default_policy(EnvConfig(grid_size=80)) == "policies/general"
    assert default_policy(EnvConfig()) == "policies/case4"
    with pytest.raises(UserError, match="nothing"):
        Session(policy="policies/nothing")


def test_a_trained_policy_brings_its_study_case() -> None:
    shipped = Path(__file__).resolve().parents[1] / "policies"
    s = Session(policy=str(shipped / "case2"), seed=0)
    assert s.snapshot().config.study_case == 2 and s.env.config.study_case == 2
    for _ in range(5):
        s.step()
    starts, arena = list(s.starts), s.env.arena.copy()
    s.set_policy(str(shipped / "case3"))  # other rewards: the episode restarts on the same layout
    snap = s.snapshot()
    assert (snap.config.study_case, snap.step, s.env.config.study_case) == (3, 0, 3)
    assert s.starts == starts and np.array_equal(s.env.arena, arena)
    for _ in range(3):
        s.step()
    s.set_policy("frontier")  # a baseline has no case of its own: case and episode go on
    assert (s.snapshot().config.study_case, s.snapshot().step) == (3, 3)
    s.set_study_case(1)  # the user's choice afterwards stands
    assert s.snapshot().config.study_case == 1 and s.policy_spec == "frontier"
    assert Session(policy=str(shipped / "case2"), study_case=4).config.study_case == 4  # as asked


def test_switching_to_a_policy_of_another_case_loads_its_weights_once(monkeypatch) -> None:
    import explore_viz.learn.policy as learn_policy

    shipped = Path(__file__).resolve().parents[1] / "policies"
    s = Session(policy=str(shipped / "case2"), seed=0)
    loads = []
    real = learn_policy.load_policy
    monkeypatch.setattr(learn_policy, "load_policy", lambda *a, **k: loads.append(a[0]) or real(*a, **k))
    s.set_policy(str(shipped / "case3"))
    assert loads == [str(shipped / "case3")] and s.config.study_case == 3 and s.snapshot().step == 0
    first = [s.policy.act(s.runs[0].obs) for _ in range(3)]  # the switch's policy is fresh: its RNG at the start
    s.reset()  # a replay loads afresh
    assert len(loads) == 2 and [s.policy.act(s.runs[0].obs) for _ in range(3)] == first


@pytest.mark.parametrize("bad", [-5, -1, 2.5, float("nan"), float("inf"), "3", True, 2**32])
def test_a_bad_seed_is_refused_and_the_session_goes_on(session: Session, bad) -> None:
    """#20: a seed of -5 used to stick in the session, so Step, Reset and New arena all failed."""
    arena, starts = session.env.arena.copy(), list(session.starts)
    with pytest.raises(UserError, match="seed must be a whole number"):
        session.new_random_arena(bad)
    assert session.seed == 0 and session.snapshot().seed == 0
    assert np.array_equal(session.env.arena, arena) and session.starts == starts  # nothing changed
    assert session.step() and session.snapshot().step == 1
    session.reset()
    assert session.snapshot().step == 0
    session.new_random_arena()
    assert session.seed == 1
    session.new_random_arena(5.0)  # a whole float from the number widget is fine
    assert session.seed == 5


def test_a_bad_seed_at_start_is_refused() -> None:
    with pytest.raises(UserError, match="seed"):
        Session(policy="manual", seed=-5)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 0.0, -3.0, 1000.0, "fast", None])
def test_a_bad_speed_is_refused(session: Session, bad) -> None:
    """#20: a speed of NaN used to be taken, and the app then stepped with no throttle."""
    session.set_speed(30)
    with pytest.raises(UserError, match="speed must be"):
        session.set_speed(bad)
    assert session.speed == 30.0 and session.snapshot().speed == 30.0
    session.set_speed(240.0)
    assert session.speed == 240.0


def test_arena_bytes_are_the_saved_file_and_load_back_without_temp_files(session: Session, tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    def no_temp(*args, **kwargs):
        raise AssertionError("a temp file round trip")

    monkeypatch.setattr(tempfile, "TemporaryDirectory", no_temp)
    monkeypatch.setattr(tempfile, "NamedTemporaryFile", no_temp)
    session.editor.toggle_cell(30, 5)
    data = session.editor.arena_json_bytes()
    saved = session.editor.save_arena_file(tmp_path / "explore-viz-seed0.json").read_bytes()
    assert data == saved  # the download is what Save writes (same name: explore-viz-seed0)
    session.editor.toggle_cell(30, 5)
    session.editor.load_arena_bytes("back.json", data)
    assert session.env.arena[30, 5] == 1 and session.starts == [(1, 1), (1, 3), (40, 40), (40, 44)]
    with pytest.raises(UserError, match=r"bad\.json: not valid JSON \(line 1"):
        session.editor.load_arena_bytes("bad.json", b"{nope")
    with pytest.raises(UserError, match="odd.json: not a text file"):
        session.editor.load_arena_bytes("odd.json", b"\xff\xfe")
    with pytest.raises(UserError, match="2 starts for 4 agents"):
        session.editor.load_arena_bytes("two.json", write_arena(tmp_path / "two.json", ring_arena(), [(1, 1), (1, 3)])
                                 .read_bytes())
    assert session.env.arena[30, 5] == 1  # nothing lost


def test_world_bytes_round_trip(tmp_path: Path) -> None:
    s = Session(policy="manual", seed=0)
    s.set_world("turtlebot")
    s.editor.add_box(10.0, 22.5)
    data = s.editor.arena_json_bytes()
    boxes = s.snapshot().boxes
    other = Session(policy="manual", seed=0, world="turtlebot")
    assert other.snapshot().boxes != boxes
    other.editor.load_arena_bytes("world.json", data)
    assert other.snapshot().boxes == boxes  # JSON floats round-trip exactly
    with pytest.raises(UserError, match="world.json: box 0"):
        other.editor.load_arena_bytes("world.json", b'{"boxes": [{"x": 1}]}')
    assert other.snapshot().boxes == boxes  # JSON floats round-trip exactly


def test_world_choice_loads_that_shipped_world() -> None:
    """The World dropdown's "turtlebot:rooms" loads static/worlds/rooms.json (its boxes and
    setup 1 starts); "turtlebot" stays the paper's world; a bad name changes nothing."""
    from explore_viz.paths import STATIC_DIR
    from explore_viz.robots import load_world

    rooms = json.loads((STATIC_DIR / "worlds" / "rooms.json").read_text())
    paper = json.loads((STATIC_DIR / "worlds" / "paper.json").read_text())
    s = Session(policy="manual", seed=0)
    s.set_world("turtlebot:rooms")
    snap = s.snapshot()
    assert (snap.world, snap.world_choice) == ("turtlebot", "turtlebot:rooms")
    assert len(snap.boxes) == len(rooms["boxes"]) == 22
    assert snap.boxes[0][:2] == (rooms["boxes"][0]["x"], rooms["boxes"][0]["y"])
    assert s.starts == load_world("rooms").start_cells(1)
    with pytest.raises(UserError, match="unknown world 'turtlebot:nowhere'"):
        s.set_world("turtlebot:nowhere")
    assert s.snapshot().world_choice == "turtlebot:rooms" and len(s.world_data.boxes) == 22
    s.set_world("turtlebot")
    assert s.snapshot().world_choice == "turtlebot" and len(s.snapshot().boxes) == len(paper["boxes"]) == 6
    s.set_world("grid")
    assert s.snapshot().world_choice == "grid" and s.snapshot().boxes == []
    assert Session(policy="manual", seed=0, world="turtlebot:warehouse").snapshot().world_choice \
        == "turtlebot:warehouse"
