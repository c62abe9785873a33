"""TurtleBot3 world, second part: rotations, the laser's mount, going on after collisions,
optional realism, the shipped worlds, and the Table 6 command.

Positions and ranges are worked by hand in the comments.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from explore_viz.env import ExplorationEnv
from explore_viz.errors import UserError
from explore_viz.robots import Box, SimConfig, TurtleBotEnv, World, load_world, shipped_worlds, world_from_dict
from explore_viz.robots.laser import Laser, LaserConfig
from explore_viz.robots.motion import lockstep_gap, plan_moves

R = 0.105
SETUPS = {1: [(1.25, 1.25), (6.25, 1.25), (1.25, 6.25), (6.25, 6.25)],
          2: [(3.25, 3.25), (8.25, 3.25), (3.25, 8.25), (8.25, 8.25)]}


def empty_world(boxes: list[Box] | None = None) -> World:
    return World("test", boxes or [], 25.0, 0.5, {k: list(v) for k, v in SETUPS.items()})


def step_both(starts: list[tuple[int, int]], acts: list[int]):
    """The same starts and actions in the grid env (no obstacles) and the robot world."""
    grid = ExplorationEnv()
    grid.reset(seed=0, options={"arena": np.zeros((50, 50), dtype=np.uint8), "starts": starts})
    _, _, _, _, g_info = grid.step({f"agent_{k}": a for k, a in enumerate(acts)})
    robots = TurtleBotEnv(empty_world(), setup=1, seed=0)
    robots.reset(seed=0, options={"starts": starts})
    _, _, term, _, r_info = robots.step({f"agent_{k}": a for k, a in enumerate(acts)})
    return grid, g_info, robots, r_info, term


# ---------------------------------------------------------------------------------------------
# the grid's move rule in the robot world


@pytest.mark.parametrize("starts, acts, moved", [
    # Four robots around a 2 x 2 square, each into the next one's cell: → ↑ ← ↓.
    ([(5, 5), (5, 6), (6, 6), (6, 5)], [2, 0, 6, 4], [(5, 6), (6, 6), (6, 5), (5, 5)]),
    # Three, one of them diagonal: (5,5) → (5,6) → (6,6) ↙ (5,5); the fourth stays far away.
    ([(5, 5), (5, 6), (6, 6), (20, 20)], [2, 0, 5, 8], [(5, 6), (6, 6), (5, 5), (20, 20)]),
    # A chain whose first and third cross diagonals: ordered leader first, not a circle.
    ([(5, 5), (6, 6), (5, 6), (6, 5)], [1, 4, 7, 0], [(6, 6), (5, 6), (6, 5), (7, 5)]),
])
def test_rotations_follow_the_grid_rule(starts, acts, moved) -> None:
    grid, g_info, robots, r_info, term = step_both(starts, acts)
    assert list(grid.positions.values()) == moved  # the grid allows them
    assert list(robots.positions.values()) == moved and robots.collided_robot is None
    assert not any(i["collided"] for i in r_info.values()) and not any(term.values())
    for k, (y, x) in enumerate(moved):  # each robot stands within zeta of its new cell's centre
        px, py, _ = robots.robot_poses[f"agent_{k}"]
        assert math.hypot(px - (x + 0.5) * 0.5, py - (y + 0.5) * 0.5) <= 0.01


def test_rotation_that_would_touch_fails_and_is_not_driven() -> None:
    # (5,5) ↗ (6,6) and (5,6) ↖ (6,5) cross one square's diagonals at the same instant in
    # lockstep (both at its centre halfway): no safe order exists, the four moves fail.
    starts, acts = [(5, 5), (6, 6), (5, 6), (6, 5)], [1, 4, 7, 4]
    plan = plan_moves(np.array(starts), np.array(acts), 50, 0.5, 2 * R + 0.1, 2 * R + 0.01)
    assert plan.failed.all() and plan.groups == []
    _, _, robots, r_info, _ = step_both(starts, acts)
    assert list(robots.positions.values()) == starts and all(i["collided"] for i in r_info.values())
    assert robots.collided_robot is None  # refused before driving: no contact


def test_lockstep_gap_hand_values() -> None:
    # Square rotation: neighbours' gap vector turns from (0.5, 0) to (0, 0.5): smallest halfway,
    # |(0.25, 0.25)| = 0.354.
    s = np.array([(0.0, 0.0), (0.5, 0.0), (0.5, 0.5), (0.0, 0.5)])
    assert lockstep_gap(s, np.roll(s, -1, axis=0)) == pytest.approx(0.25 * math.sqrt(2), abs=1e-6)
    # Two robots crossing a square's diagonals meet in the middle.
    assert lockstep_gap(np.array([(0.0, 0.0), (0.5, 0.0)]), np.array([(0.5, 0.5), (0.0, 0.5)])) == pytest.approx(0.0)


# ---------------------------------------------------------------------------------------------
# the LDS-01 mount


def test_laser_mounted_behind_the_base_centre_reads_from_there() -> None:
    w = empty_world([Box(3.5, 12.5, 1.0, 4.0, 0.0)])  # its face at x = 3.0
    laser = Laser(LaserConfig(noise_std=0.0), w.segments(), R)
    # Base at x = 1.0 facing +x: the laser is at x = 0.968; the face 2.032 m ahead, the wall x = 0
    # 0.968 m behind.
    r = laser.scan(np.array([[1.0, 12.5, 0.0]]))[0]
    assert r[0] == pytest.approx(2.032, abs=1e-5) and r[180] == pytest.approx(0.968, abs=1e-5)
    # Turned to face -x, the laser sits at x = 1.032: beam 0 reads 1.032, beam 180 1.968.
    r = laser.scan(np.array([[1.0, 12.5, math.pi]]))[0]
    assert r[0] == pytest.approx(1.032, abs=1e-5) and r[180] == pytest.approx(1.968, abs=1e-5)
    # In the env, with its mapper: the robot starts at (1.25, 1.25) facing +x, its laser at x = 1.218.
    env = TurtleBotEnv(empty_world(), setup=1, seed=0, sim=SimConfig(laser=LaserConfig(noise_std=0.0)))
    env.reset()
    assert env.scans["agent_0"][180] == pytest.approx(1.218, abs=1e-5)
    assert env.scans["agent_0"][270] == pytest.approx(1.25, abs=1e-5)  # beside the laser: 1.25 to y = 0


# ---------------------------------------------------------------------------------------------
# going on after a collision


def test_continue_after_collision_counts_contacts_and_goes_on() -> None:
    env = TurtleBotEnv(empty_world(), setup=1, seed=0, sim=SimConfig(end_on_contact=False))
    env.reset(seed=0, options={"starts": [(10, 0), (20, 5), (30, 5), (40, 5)]})
    _, rew, term, _, infos = env.step({"agent_0": 6, "agent_1": 8, "agent_2": 8, "agent_3": 8})  # left: the wall
    assert env.collided_robot == "agent_0" and env.first_contact_step == 1 and env.contact_count == 1
    assert infos["agent_0"]["contact"] and rew["agent_0"] == -10.0 and not any(term.values())
    _, _, term, _, infos = env.step({"agent_0": 2, "agent_1": 8, "agent_2": 8, "agent_3": 8})  # away again
    assert not infos["agent_0"]["contact"] and not infos["agent_0"]["collided"] and env.contact_count == 1
    assert env.positions["agent_0"] == (10, 1) and env.step_count == 2


# ---------------------------------------------------------------------------------------------
# optional realism and the shipped worlds


def test_realism_from_the_world_file(tmp_path: Path) -> None:
    d = empty_world().to_dict()
    assert "realism" not in d  # off unless named
    plain = TurtleBotEnv(world_from_dict(d), setup=1, seed=0)
    d["realism"] = {"odometry_noise": [0.05, 0.05], "laser_dropout": 0.25}
    noisy = TurtleBotEnv(world_from_dict(d), setup=1, seed=0)
    for env in (plain, noisy):
        env.reset(seed=0)
        env.step({a: 2 for a in env.possible_agents})  # every robot drives 0.5 m right
    assert plain.mapping_poses == plain.robot_poses
    drift = [math.dist(noisy.mapping_poses[a][:2], noisy.robot_poses[a][:2]) for a in noisy.possible_agents]
    assert all(d_ > 0 for d_ in drift) and max(drift) < 0.2  # sigma 0.05 * sqrt(0.5 m) = 0.035 m
    dropped = np.isnan(np.stack(list(noisy.scans.values()))).mean()
    assert 0.2 < dropped < 0.3 and not np.isnan(np.stack(list(plain.scans.values()))).any()
    with pytest.raises(UserError, match="laser_dropout"):
        world_from_dict({**d, "realism": {"laser_dropout": 1.5}})
    with pytest.raises(UserError, match="unknown realism"):
        world_from_dict({**d, "realism": {"wheel_slip": 1}})


def test_shipped_worlds_have_four_setups() -> None:
    names = shipped_worlds()
    assert names[0] == "paper" and {"rooms", "warehouse"} <= set(names)
    for name in names:
        w = load_world(name)  # validates: connected free space, starts on free cells
        assert sorted(w.setups) == [1, 2, 3, 4] and all(len(v) == 4 for v in w.setups.values())
        assert w.grid_size == 50 and bool(w.realism) == name.endswith(("-noisy", "-slam"))


# ---------------------------------------------------------------------------------------------
# the table command


def test_table_command_writes_every_file_it_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from explore_viz.cli import main

    world = tmp_path / "tiny.json"
    world.write_text(json.dumps(empty_world().to_dict()))
    out = tmp_path / "table"
    argv = ["simulate", "--setup", "1", "2", "--policy", "frontier", "random", "--world", str(world),
            "--episodes", "2", "--max-steps", "2", "--out", str(out)]
    assert main(argv + ["--workers", "1"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "table6.json").read_text())
    named = {"table6.md", "table6.json"} | {r["png"] for r in summary["runs"] if "png" in r}
    named |= set(re.findall(r"fig11_\w+\.png", (out / "table6.md").read_text()))
    assert named == {p.name for p in out.iterdir()}  # every file named is there, and nothing else
    assert {f"fig11_{p}_setup{k}.png" for p in ("frontier", "random") for k in (1, 2)} <= named
    assert all((out / n).stat().st_size > 1000 for n in named if n.endswith(".png"))
    assert "**Setup 1**" in printed and "**Setup 2**" in printed and "| runs ended by collision |" in printed
    assert len(summary["runs"]) == 8 and summary["cells"]["frontier/setup1"]["episodes"] == 2
    # Episode e runs with seed + e, in whatever process: two workers give the same runs.
    again = tmp_path / "again"
    assert main(["simulate", "--setup", "1", "2", "--policy", "random", "--world", str(world),
                 "--max-steps", "2", "--out", str(again), "--workers", "2"]) == 0

    def stable(runs: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in ("wall_time_s", "real_time_factor")} for r in runs]

    first = [r for r in summary["runs"] if r["label"] == "random" and r["episode"] == 0]
    assert stable(json.loads((again / "table6.json").read_text())["runs"]) == stable(first)


def test_table_refuses_bad_output_before_running(tmp_path: Path) -> None:
    from explore_viz.robots.simulate import SimulateArgs, run_simulate

    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(UserError, match="needs a folder"):
        run_simulate(SimulateArgs(setup=(1, 2), policy=("random",), out=f, max_steps=1))
    with pytest.raises(UserError, match="give --out DIR"):
        run_simulate(SimulateArgs(setup=(1, 2), policy=("random",), max_steps=1))
    with pytest.raises(UserError, match="--record records one run"):
        run_simulate(SimulateArgs(setup=(1, 2), policy=("random",), out=tmp_path / "t", record=tmp_path / "r.rrd"))
