"""TurtleBot3 world: controller, laser, mapper, contacts, rasterization, world files, env.

Numbers are worked by hand in the comments; every test runs in well under a second or two.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from explore_viz.env.grid import FREE, OCCUPIED, UNKNOWN
from explore_viz.errors import UserError
from explore_viz.robots import Box, TurtleBotEnv, World, load_world, rasterize, save_world
from explore_viz.robots.bridge import detection_update
from explore_viz.robots.controller import ControllerConfig, control
from explore_viz.robots.laser import Laser, LaserConfig
from explore_viz.robots.mapper import MapperConfig, OccupancyMapper
from explore_viz.robots.robot import BurgerSpec, RobotSim, limit_command
from explore_viz.robots.world import validate_world, world_from_dict

R = 0.105
SETUP = {1: [(1.25, 1.25), (6.25, 1.25), (1.25, 6.25), (6.25, 6.25)]}


def empty_world(boxes: list[Box] | None = None) -> World:
    return World("test", boxes or [], 25.0, 0.5, {k: list(v) for k, v in SETUP.items()})


# ---------------------------------------------------------------------------------------------
# controller (Algorithm 4)


def test_controller_hand_values() -> None:
    c = ControllerConfig()
    # 1 m straight ahead: v = K_v * 1 = 1, clamped to 0.22; no turn.
    assert control(0, 0, 0, 1.0, 0.0, c) == (0.22, 0.0, False)
    # Goal to the left: e_theta = pi/2 > gamma -> turn in place, omega = 0.4 * pi/2.
    v, w, done = control(0, 0, 0, 0.0, 1.0, c)
    assert v == 0.0 and w == pytest.approx(0.4 * math.pi / 2) and not done
    # 0.1 m ahead: v = 0.1 (proportional, under the limit).
    assert control(0, 0, 0, 0.1, 0.0, c)[0] == pytest.approx(0.1)
    # Within zeta: stop.
    assert control(0, 0, 1.0, 0.005, 0.005, c) == (0.0, 0.0, True)
    # Limits: a huge gain would exceed 2.84 rad/s; the command is clamped.
    big = ControllerConfig(k_omega=100.0)
    assert control(0, 0, 0, -1.0, 0.01, big)[1] == pytest.approx(2.84)


@pytest.mark.parametrize("heading", np.linspace(-math.pi, math.pi, 9)[:-1].tolist())
def test_controller_reaches_every_neighbour_within_zeta_and_limits(heading: float) -> None:
    """Unicycle integration at 25 Hz from 8 headings to all 8 neighbouring cell centres."""
    c = ControllerConfig()
    dt = 0.04
    for dx, dy in [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]:
        gx, gy = 0.5 * dx, 0.5 * dy
        x = y = 0.0
        th = heading
        for _ in range(int(c.timeout / dt)):
            v, w, done = control(x, y, th, gx, gy, c)
            assert 0.0 <= v <= 0.22 and abs(w) <= 2.84
            if done:
                break
            x += v * math.cos(th) * dt
            y += v * math.sin(th) * dt
            th += w * dt
        assert done and math.hypot(gx - x, gy - y) <= c.zeta


def test_limit_command_wheels() -> None:
    spec = BurgerSpec()
    assert limit_command(1.0, 0.0, spec) == pytest.approx((0.22, 0.0))
    assert limit_command(0.0, -9.0, spec) == pytest.approx((0.0, -2.84), abs=1e-9)
    # Full speed and a turn saturate the outer wheel (limit 2.84 * 0.08 = 0.2272 m/s): both
    # wheels scale, the curvature w / v = 5 is kept.
    v, w = limit_command(0.2, 1.0, spec)
    assert w / v == pytest.approx(5.0)
    assert v + w * 0.08 == pytest.approx(2.84 * 0.08)


def test_controller_drives_pymunk_robot_to_cell_centre() -> None:
    sim = RobotSim(empty_world(), 1, dt=0.04)
    sim.reset([(1.25, 1.25, 2.5)])
    c = ControllerConfig()
    for _ in range(2000):
        x, y, th = sim.pose_list()[0]
        v, w, done = control(x, y, th, 1.75, 1.75, c)
        if done:
            break
        sim.set_command(0, v, w)
        sim.tick()
    assert done and math.hypot(1.75 - x, 1.75 - y) <= 0.01 and not sim.contacts


# ---------------------------------------------------------------------------------------------
# laser


def scan_one(world: World, pose: tuple[float, float, float], others: list[tuple[float, float, float]] = ()) -> np.ndarray:
    laser = Laser(LaserConfig(noise_std=0.0, mount_x=0.0), world.segments(), R)  # centred: hand-worked ranges
    return laser.scan(np.array([pose, *others]))[0].astype(np.float64)


def test_laser_walls_exact() -> None:
    r = scan_one(empty_world(), (1.0, 1.0, 0.0))
    assert r[180] == pytest.approx(1.0, abs=1e-6)  # wall x = 0
    assert r[270] == pytest.approx(1.0, abs=1e-6)  # wall y = 0
    assert r[225] == pytest.approx(math.sqrt(2), abs=1e-6)  # the corner
    assert r[0] == np.inf and r[90] == np.inf  # 24 m away: beyond 3.5 m
    # Yaw shifts the beams: facing +y, beam 90 looks at -x.
    r2 = scan_one(empty_world(), (1.0, 2.0, math.pi / 2))
    assert r2[90] == pytest.approx(1.0, abs=1e-6) and r2[180] == pytest.approx(2.0, abs=1e-6)


def test_laser_boxes_exact() -> None:
    # Axis-aligned box x in [2.5, 3.5]: beam 0 from (1, 1) -> 1.5 m.
    r = scan_one(empty_world([Box(3.0, 1.0, 1.0, 2.0, 0.0)]), (1.0, 1.0, 0.0))
    assert r[0] == pytest.approx(1.5, abs=1e-6)
    # A unit box turned 45 deg: left vertex at x = 3 - s (s = sqrt(2)/2); its lower-left edge
    # runs from (3 - s, 1) to (3, 1 - s), on the line x + y = 4 - s.
    s = math.sqrt(2) / 2
    r = scan_one(empty_world([Box(3.0, 1.0, 1.0, 1.0, math.pi / 4)]), (1.0, 1.0, 0.0))
    assert r[0] == pytest.approx(2.0 - s, abs=1e-6)
    a = math.radians(-10)  # beam 350: (1 + t cos a) + (1 + t sin a) = 4 - s
    assert r[350] == pytest.approx((2 - s) / (math.cos(a) + math.sin(a)), abs=1e-6)


def test_laser_sees_other_robots_not_itself() -> None:
    r = scan_one(empty_world(), (1.0, 1.0, 0.0), [(2.0, 2.0, 0.0)])
    assert r[45] == pytest.approx(math.sqrt(2) - R, abs=1e-6)
    finite = r[np.isfinite(r)]
    assert (finite >= 0.12).all()  # never its own body (radius 0.105)


def test_laser_noise_is_gaussian_and_seeded() -> None:
    w = empty_world()
    pose = np.array([[1.0, 1.0, 0.0]])
    las = Laser(LaserConfig(noise_std=0.01), w.segments(), R, rng=np.random.default_rng(3))
    # Beam 180 looks back at the wall x = 0 from the laser, mounted 0.032 m behind the base: 0.968 m.
    samples = np.stack([las.scan(pose)[0, 180] for _ in range(400)])
    assert abs(samples.mean() - 0.968) < 0.003 and 0.008 < samples.std() < 0.012
    a = Laser(LaserConfig(noise_std=0.01), w.segments(), R, rng=np.random.default_rng(5)).scan(pose)
    b = Laser(LaserConfig(noise_std=0.01), w.segments(), R, rng=np.random.default_rng(5)).scan(pose)
    assert np.array_equal(a, b)


# ---------------------------------------------------------------------------------------------
# mapper


def test_mapper_marks_obstacle_and_free_path() -> None:
    # Box face at x = 3.5; robot at (2.25, 2.25) looking along +x: hit at (3.5, 2.25).
    world = empty_world([Box(4.0, 2.25, 1.0, 1.0, 0.0)])
    las = Laser(LaserConfig(noise_std=0.0), world.segments(), R)
    m = OccupancyMapper(MapperConfig(), 1, 25.0, 0.5, 3.5, R)
    pose = np.array([[2.25, 2.25, 0.0]])
    m.integrate(pose, las.config.beam_angles, las.scan(pose), 0.12)
    fine = m.fine_occupancy(0)
    row = 22  # y = 2.25 lies in fine row 22 ([2.2, 2.3])
    assert fine[row, 35] >= 50  # the end cell [3.5, 3.6]
    assert ((fine[row, 23:35] >= 0) & (fine[row, 23:35] < 50)).all()  # the beam's path is free
    assert fine[row, 36] == -1  # behind the face: never seen
    occ = m.occupancy(0)  # RL cells: y = 4; x = 7 holds the face, x = 6 touches it
    assert occ[4, 7] >= 50 and occ[4, 6] >= 50
    assert 0 <= occ[4, 5] < 50 and 0 <= occ[4, 4] < 50
    # The same cells as the world's rasterization.
    grid = rasterize(world)
    assert grid[4, 7] == 1 and grid[4, 6] == 1 and grid[4, 5] == 0
    # Walls lie on the grid's border: the cells along it stay free.
    pose = np.array([[0.75, 0.75, 0.0]])
    m.reset()
    m.integrate(pose, las.config.beam_angles, las.scan(pose), 0.12)
    assert 0 <= m.occupancy(0)[0, 0] < 50 and m.fine_occupancy(0)[7, 0] >= 50


def test_mapper_ignores_hits_on_other_robots() -> None:
    world = empty_world()
    las = Laser(LaserConfig(noise_std=0.0), world.segments(), R)
    m = OccupancyMapper(MapperConfig(), 2, 25.0, 0.5, 3.5, R)
    poses = np.array([[2.25, 2.25, 0.0], [3.25, 2.25, 0.0]])
    m.integrate(poses, las.config.beam_angles, las.scan(poses), 0.12)
    assert (m.occupancy(0) < 50).all()  # the other robot is not an obstacle


def test_bridge_algorithm3() -> None:
    occ = np.full((6, 6), -1, dtype=np.int8)
    occ[1:4, 1:4] = 10
    occ[2, 3] = 80  # obstacle
    occ[3, 1] = 65  # "obstacle" where another robot stands -> free
    occ[1, 1] = 49  # just under the threshold: free
    win, values, known = detection_update(occ, (2, 2), 1, np.array([[3, 1]]))
    assert win == (slice(1, 4), slice(1, 4))
    assert values[1, 2] == OCCUPIED and values[2, 0] == FREE and values[0, 0] == FREE
    assert known.all()
    win, values, known = detection_update(occ, (0, 0), 2, np.zeros((0, 2)))
    assert win == (slice(0, 3), slice(0, 3)) and values[0, 0] == UNKNOWN and not known[0, 0]


# ---------------------------------------------------------------------------------------------
# contacts


def test_robot_driven_into_wall_collides_never_passes() -> None:
    sim = RobotSim(empty_world(), 1, dt=0.04)
    sim.reset([(1.0, 12.5, math.pi)])  # facing the wall x = 0
    sim.set_command(0, 1.0, 0.0)  # clamped to 0.22 m/s
    xs = []
    for _ in range(200):
        sim.tick()
        xs.append(sim.pose_list()[0][0])
        if sim.contacts:
            break
    assert sim.contacts == [(0, None)]
    # Contact starts at x = r: caught within one tick's travel (0.22 * 0.04 m), never beyond.
    assert min(xs) >= R - 0.22 * 0.04 - 1e-3 and min(xs) > 0


def test_fast_robot_does_not_tunnel_through_thin_wall() -> None:
    # 75 m/s at 25 Hz jumps 3 m per tick, clean over a 5 cm wall: the swept check catches it.
    fast = BurgerSpec(max_linear=75.0)
    sim = RobotSim(empty_world([Box(4.0, 12.5, 0.05, 5.0, 0.0)]), 1, spec=fast, dt=0.04)
    sim.reset([(2.0, 12.5, 0.0)])
    sim.set_command(0, 75.0, 0.0)
    sim.tick()
    assert sim.contacts == [(0, None)]


def test_env_contact_ends_run() -> None:
    env = TurtleBotEnv(empty_world(), setup=1, seed=0)
    starts = [(10, 0), (20, 5), (30, 5), (40, 5)]
    env.reset(seed=0, options={"starts": starts})
    obs, rew, term, trunc, infos = env.step({"agent_0": 6, "agent_1": 8, "agent_2": 8, "agent_3": 8})  # left: wall
    assert env.collided_robot == "agent_0" and all(term.values()) and not any(trunc.values())
    assert infos["agent_0"]["contact"] and infos["agent_0"]["collided"] and rew["agent_0"] == -10.0
    assert env.robot_poses["agent_0"][0] > 0.0  # still inside the arena
    assert not env.agents
    with pytest.raises(RuntimeError):
        env.step({a: 8 for a in env.possible_agents})


def test_env_robot_conflicts_fail_like_grid() -> None:
    env = TurtleBotEnv(empty_world(), setup=1, seed=0)
    env.reset(seed=0, options={"starts": [(5, 5), (5, 7), (20, 20), (30, 30)]})
    # agent_0 -> (5, 6) and agent_1 -> (5, 6): both fail and stay; no physical contact.
    _, rew, term, _, infos = env.step({"agent_0": 2, "agent_1": 6, "agent_2": 8, "agent_3": 8})
    assert infos["agent_0"]["collided"] and infos["agent_1"]["collided"] and not infos["agent_0"]["contact"]
    assert env.positions["agent_0"] == (5, 5) and env.positions["agent_1"] == (5, 7)
    assert env.collided_robot is None and not any(term.values())
    # Following and diagonal crossing are sequenced, not crashed: agent_0 follows agent_1 right;
    # agent_2 (20, 20) -> (21, 21) crosses agent_3 placed at (20, 21) -> (21, 20).
    env.reset(seed=0, options={"starts": [(5, 5), (5, 6), (20, 20), (20, 21)]})
    _, _, term, _, infos = env.step({"agent_0": 2, "agent_1": 2, "agent_2": 1, "agent_3": 7})
    assert env.collided_robot is None and not any(i["collided"] for i in infos.values())
    assert env.positions == {"agent_0": (5, 6), "agent_1": (5, 7), "agent_2": (21, 21), "agent_3": (21, 20)}


# ---------------------------------------------------------------------------------------------
# world files and rasterization


def test_rasterize_known_boxes() -> None:
    # 0.5 x 0.5 box centred on a grid corner (5, 5): covers cells 9, 10 in x and y; the next
    # cells are 0.25 m away (> 0.105): 4 cells.
    g = rasterize(empty_world([Box(5.0, 5.0, 0.5, 0.5, 0.0)]))
    assert set(map(tuple, np.argwhere(g))) == {(9, 9), (9, 10), (10, 9), (10, 10)}
    # 0.6 box turned 45 deg: vertices 0.424 m from the centre, 0.076 m (< 0.105) into the next
    # cells on each side: 4 + 4 * 2 = 12 cells; the diagonal cells are 0.41 m away.
    g = rasterize(empty_world([Box(5.0, 5.0, 0.6, 0.6, math.pi / 4)]))
    expected = {(9, 9), (9, 10), (10, 9), (10, 10), (9, 8), (10, 8), (9, 11), (10, 11),
                (8, 9), (8, 10), (11, 9), (11, 10)}
    assert set(map(tuple, np.argwhere(g))) == expected


def test_paper_world_valid() -> None:
    w = load_world("paper")
    assert w.size == 25.0 and w.grid_size == 50 and len(w.boxes) == 6 and sorted(w.setups) == [1, 2, 3, 4]
    assert w.setups[1] == [(1.25, 1.25), (1.25, 23.75), (23.75, 1.25), (23.75, 23.75)]  # Table 4
    assert w.start_cells(4)[1] == (15, 1)  # (0.75, 7.75) m -> x cell 1, y cell 15
    g = validate_world(w)
    from scipy import ndimage

    assert ndimage.label(g == 0)[1] == 1
    for k in range(1, 5):
        assert all(g[c] == 0 for c in w.start_cells(k))


def test_world_save_load_roundtrip(tmp_path: Path) -> None:
    w = empty_world([Box(5.0, 6.0, 1.0, 2.0, 0.3)])
    p = tmp_path / "w.json"
    save_world(w, p)
    back = load_world(p)
    assert back.boxes == w.boxes and back.setups == w.setups and back.name == w.name
    assert [f.name for f in tmp_path.iterdir()] == ["w.json"]  # no temp file left
    with pytest.raises(UserError):  # an invalid world is not written
        save_world(empty_world([Box(24.9, 5.0, 1.0, 1.0, 0.0)]), tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()


@pytest.mark.parametrize("text, needle", [
    ("{not json", "not valid JSON"),
    ('{"boxes": 3}', "'boxes' must be a list"),
    ('{"boxes": [{"x": 1, "y": 1, "w": -1, "h": 1}]}', "'w' must be positive"),
    ('{"boxes": [{"x": 1, "y": 1, "w": 1}]}', "'h' must be a finite number"),
    ('{"boxes": [{"x": 24.8, "y": 5, "w": 1, "h": 1}]}', "reaches outside"),
    ('{"boxes": [{"x": 5, "y": 5, "w": 2, "h": 2}], "setups": {"1": [[5, 5]]}}', "stands on an obstacle"),
    ('{"boxes": [], "setups": {"1": [[1, 1], [1.2, 1.2]]}}', "share cell"),
    ('{"boxes": [{"x": 12.5, "y": 2, "w": 25, "h": 0.5}]}', "disconnected"),
    ('{"boxes": [], "setups": {"a": [[1, 1]]}}', "must be an integer"),
])
def test_world_errors_are_one_line(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "w.json"
    p.write_text(text)
    with pytest.raises(UserError) as e:
        load_world(p)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and str(p) in msg


def test_missing_world_file(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no such world file"):
        load_world(tmp_path / "nope.json")


# ---------------------------------------------------------------------------------------------
# the environment


def run_fixed(seed: int, steps: int = 6) -> TurtleBotEnv:
    env = TurtleBotEnv("paper", setup=1, seed=seed)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    for _ in range(steps):
        acts = {}
        for a, o in obs.items():
            m = o["action_mask"][:8]
            acts[a] = int(rng.choice(np.flatnonzero(m)))
        obs, *_ = env.step(acts)
    return env


def test_env_interface_and_starts() -> None:
    env = TurtleBotEnv("paper", setup=2, seed=0)
    obs, infos = env.reset()
    # Table 4, setup 2, tb_1 at (16.75, 6.25) m -> cell (y 12, x 33).
    assert env.positions["agent_0"] == (12, 33)
    assert env.robot_poses["agent_0"][:2] == pytest.approx((16.75, 6.25))
    o = obs["agent_0"]
    assert o["observation"].shape == (3, 50, 50) and o["observation"].dtype == np.uint8
    assert o["action_mask"].shape == (10,) and o["action_mask"].dtype == np.int8
    assert env.arena.shape == (50, 50) and env.scans["agent_0"].shape == (360,)
    assert env.occupancy("agent_0").dtype == np.int8 and env.occupancy("agent_0").shape == (50, 50)
    # The first scan reveals the detection window: the robot's own cell is known free.
    assert env.agent_specific_map("agent_0")[12, 33] == FREE
    obs, rew, term, trunc, infos = env.step({a: 2 for a in env.agents})
    assert env.step_count == 1 and env.sim_time > 0
    assert set(infos["agent_0"]) >= {"coverage", "discovered", "comm_gain", "network", "collided",
                                     "action", "merged_with", "reward_terms", "contact", "pose"}


def test_env_same_seed_same_run() -> None:
    a, b = run_fixed(7), run_fixed(7)
    assert a.positions == b.positions and a.robot_poses == b.robot_poses
    for ag in a.possible_agents:
        assert np.array_equal(a.scans[ag], b.scans[ag])
        assert np.array_equal(a.collaborative_map(ag), b.collaborative_map(ag))
    c = run_fixed(8)
    assert not all(np.array_equal(a.scans[ag], c.scans[ag]) for ag in a.possible_agents)  # noise differs


def test_env_comm_merges_collaborative_maps() -> None:
    env = TurtleBotEnv(empty_world(), setup=1, seed=0)
    env.reset(seed=0)  # SETUP 1: all within 10 cells of each other
    before = env.collaborative_map("agent_0").copy()
    _, _, _, _, infos = env.step({a: 9 for a in env.possible_agents})
    after = env.collaborative_map("agent_0")
    assert infos["agent_0"]["comm_gain"] > 0 and (after != UNKNOWN).sum() > (before != UNKNOWN).sum()
    assert sorted(infos["agent_0"]["merged_with"]) == ["agent_1", "agent_2", "agent_3"]
    assert env.d_shared == sum(i["comm_gain"] for i in infos.values())


def test_world_from_dict_json_contract() -> None:
    d = json.loads(Path(__file__).resolve().parents[1].joinpath("static/worlds/paper.json").read_text())
    w = world_from_dict(d)
    assert w.to_dict()["boxes"] == d["boxes"]


def test_world_runs_in_grid_env() -> None:
    from explore_viz.env import ExplorationEnv
    from explore_viz.robots import world_to_arena

    arena = world_to_arena(load_world("paper"), setup=3)
    env = ExplorationEnv()
    env.reset(seed=0, options={"arena": arena.grid, "starts": arena.starts})
    assert np.array_equal(env.arena, TurtleBotEnv("paper").core.grid)
    assert env.positions["agent_0"] == (41, 20)  # Table 4 setup 3 tb_1 (10.25, 20.75) m


def test_pettingzoo_parallel_api() -> None:
    from pettingzoo.test import parallel_api_test

    parallel_api_test(TurtleBotEnv("paper", setup=1, seed=0), num_cycles=3)


def test_scan_callback_and_simulate_files(tmp_path: Path) -> None:
    from explore_viz.robots.simulate import SimulateArgs, run_simulate

    env = TurtleBotEnv("paper", setup=1, seed=0)
    env.reset()
    seen: list[float] = []
    env.scan_callback = lambda: seen.append(env.sim_time)
    env.step({a: 0 for a in env.agents})  # up: every robot drives 0.5 m (and turns 90 deg first)
    assert len(seen) > 10 and np.allclose(np.diff(seen), 0.2)  # 5 Hz of simulated time
    out = tmp_path / "run.json"
    assert run_simulate(SimulateArgs(setup=2, policy="random", out=out, max_steps=2)) == 0
    m = json.loads(out.read_text())
    assert m["steps"] == 2 and m["outcome"] in ("max_steps", "collision") and len(m["jaccard"]) == 6
    assert set(m["jaccard"]) == {"J_1_2", "J_1_3", "J_1_4", "J_2_3", "J_2_4", "J_3_4"}
    assert (tmp_path / "run.png").stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json", "run.png"]
    with pytest.raises(UserError, match="--setup"):
        run_simulate(SimulateArgs(setup=9, policy="random", max_steps=2))
