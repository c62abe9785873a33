"""Rerun recordings: read back with rerun's own reader (RrdReader) and compared with the run."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from explore_viz.env import EnvConfig, ExplorationEnv, metrics
from explore_viz.env.grid import COMM, N_MOVES, STAY, random_agent_actions
from explore_viz.errors import UserError
from explore_viz.record import Recorder
from explore_viz.record.readback import decode_map, read_recording, scene_to_cell
from explore_viz.record.style import cell_to_scene

BUF = "SegmentationImage:buffer"
SCALARS = "Scalars:scalars"
TEXT = "TextLog:text"
STRIPS = "LineStrips2D:strips"
RERUN_CLI = Path(sys.executable).parent / "rerun"
STARTS = [(10, 10), (10, 13), (13, 10), (40, 40)]
COMM_STEPS = {2, 5}  # 1-based env steps at which every agent takes comm


def _forced_actions(obs: dict, step: int, rng: np.random.Generator) -> dict[str, int]:
    """agent_1/agent_2 stay, agent_0/agent_3 take a random allowed move; at COMM_STEPS all take
    comm. agent_0 stays within comm range of agent_1/2 (<= 3 + 5 cells), agent_3 stays far away,
    so exactly one exchange among agents 0-2 happens at each comm step and none otherwise."""
    if step in COMM_STEPS:
        return {a: COMM for a in obs}
    out = {}
    for a, o in obs.items():
        if a in ("agent_1", "agent_2"):
            out[a] = STAY
        else:
            allowed = np.flatnonzero(o["action_mask"][:N_MOVES])
            out[a] = int(rng.choice(allowed)) if len(allowed) else STAY
    return out


def _run(path: Path | None, steps: int, *, forced: bool, seed: int = 3, rec: Recorder | None = None,
         flush_steps: int = 256):
    """Run one episode while recording; returns (recorder, history) where history[t] holds the
    env's maps, positions, infos and trajectories after step t (t = 0 is the reset)."""
    env = ExplorationEnv(EnvConfig(max_steps=steps))
    rec = rec if rec is not None else Recorder(path, flush_steps=flush_steps)
    rng = np.random.default_rng(seed)
    options = {"starts": STARTS} if forced else {}
    obs, infos = env.reset(seed=seed, options=options)
    rec.log_reset(env, infos)

    def snap(infos: dict, rewards: dict | None) -> dict:
        return {
            "maps": {a: np.stack([env.agent_specific_map(a), env.collaborative_map(a), env.transmission_map(a)])
                     for a in env.possible_agents},
            "pos": dict(env.positions), "infos": infos, "rewards": rewards,
            "team": env.team_coverage, "d_shared": env.d_shared,
            "traj": {a: list(t) for a, t in env.trajectories.items()},
        }

    history = [snap(infos, None)]
    t = 0
    while env.agents:
        t += 1
        actions = _forced_actions(obs, t, rng) if forced else {
            a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, rewards, terms, truncs, infos = env.step(actions)
        rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs)
        history.append(snap(infos, rewards))
    return rec, history, env


@pytest.fixture(scope="module")
def forced_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "forced.rrd"
    rec, history, env = _run(path, 12, forced=True, flush_steps=4)  # several flushes reuse the buffers
    rec.close()
    return path, history, env, read_recording(path)


def test_entity_paths_and_step_count(forced_run):
    path, history, env, data = forced_run
    agents = env.possible_agents
    expected = {"/arena", "/agents", "/arena/ground_truth", "/arena/agents", "/arena/detection",
                "/arena/comm_range", "/arena/trajectories/recent", "/arena/trajectories/frozen",
                "/arena/links", "/arena/merges", "/metrics/coverage", "/metrics/team_coverage",
                "/metrics/jaccard", "/metrics/d_shared", "/metrics/reward", "/events"}
    expected |= {f"/agents/{a}/{k}" for a in agents for k in ("specific", "collaborative", "transmission")}
    assert expected <= set(data), sorted(expected - set(data))
    # one scalar row per step, reset included; rewards from step 1
    steps = [s for s, _ in data["/metrics/team_coverage"].rows_with(SCALARS)]
    assert steps == list(range(len(history))) == list(range(13))
    assert [s for s, _ in data["/metrics/reward"].rows_with(SCALARS)] == list(range(1, 13))
    # the ground truth is logged once and is the env's arena
    gt = data["/arena/ground_truth"].rows_with(BUF)
    assert len(gt) == 1 and gt[0][0] == 0
    np.testing.assert_array_equal(decode_map(gt[0][1][0], 50), env.arena)


def test_maps_equal_env_maps_every_step(forced_run):
    _, history, env, data = forced_run
    for a in env.possible_agents:
        for c, kind in enumerate(("specific", "collaborative", "transmission")):
            ent = data[f"/agents/{a}/{kind}"]
            logged_steps = [s for s, _ in ent.rows_with(BUF)]
            for t, h in enumerate(history):
                np.testing.assert_array_equal(decode_map(ent.latest_at(t, BUF)[0], 50), h["maps"][a][c],
                                              err_msg=f"{a} {kind} at step {t}")
                # logged exactly when the map changed
                changed = t == 0 or not np.array_equal(h["maps"][a][c], history[t - 1]["maps"][a][c])
                assert (t in logged_steps) == changed, (a, kind, t)


def test_merge_events_exactly_when_merges_happened(forced_run):
    _, history, env, data = forced_run
    truth = {t for t, h in enumerate(history) if any(h["infos"][a]["merged_with"] for a in env.possible_agents)}
    assert truth == COMM_STEPS  # the forcing worked: agents 0-2 exchanged at the comm steps only
    merge_texts = [(s, v[0]) for s, v in data["/events"].rows_with(TEXT) if ": merge " in v[0]]
    assert {s for s, _ in merge_texts} == truth
    assert len(merge_texts) == len(truth)  # one exchange (one network) per comm step
    for s, text in merge_texts:
        assert "agent_0 + agent_1 + agent_2" in text and "agent_3" not in text
        gains = history[s]["infos"]
        assert f"agent_1 +{gains['agent_1']['comm_gain']}" in text
    # merge lines: 3 segments (pairs of agents 0-2) at the comm steps, cleared right after
    merges = data["/arena/merges"]
    for t in range(len(history)):
        n_seg = len(merges.latest_at(t, STRIPS))
        assert n_seg == (3 if t in truth else 0), t
    # episode end event, with its metrics
    end = [(s, v[0]) for s, v in data["/events"].rows_with(TEXT) if v[0].startswith("episode end")]
    assert [s for s, _ in end] == [12] and "truncated" in end[0][1]


def test_scalars_positions_and_links(forced_run):
    _, history, env, data = forced_run
    agents = env.possible_agents
    cov = data["/metrics/coverage"]
    jac = data["/metrics/jaccard"]
    for t, h in enumerate(history):
        np.testing.assert_allclose(cov.latest_at(t, SCALARS), [h["infos"][a]["coverage"] for a in agents])
        j = metrics.mean_jaccard(np.stack([h["maps"][a][0] for a in agents]))
        assert jac.latest_at(t, SCALARS)[0] == pytest.approx(j, abs=1e-12)
        assert data["/metrics/team_coverage"].latest_at(t, SCALARS)[0] == pytest.approx(h["team"])
        assert data["/metrics/d_shared"].latest_at(t, SCALARS)[0] == h["d_shared"]
        if t:
            np.testing.assert_allclose(data["/metrics/reward"].latest_at(t, SCALARS),
                                       [h["rewards"][a] for a in agents])
        pts = np.stack(data["/arena/agents"].latest_at(t, "Points2D:positions"))
        np.testing.assert_array_equal(scene_to_cell(pts, 50), [h["pos"][a] for a in agents])
    # hand-worked: agents 1 and 2 start 3 cells apart at (10,13) and (13,10) and never move, so
    # their link is drawn between scene points (13.5, 39.5) and (10.5, 36.5)
    seg = [np.stack(s) for s in data["/arena/links"].latest_at(0, STRIPS)]
    assert any(np.allclose(s, [[13.5, 39.5], [10.5, 36.5]]) for s in seg)
    np.testing.assert_allclose(cell_to_scene(np.array([[10, 13]]), 50), [[13.5, 39.5]])


def test_trajectories_reconstruct_the_path(tmp_path):
    path = tmp_path / "long.rrd"
    rec, history, env = _run(path, 90, forced=False, seed=1, flush_steps=16)  # several flushes, freezes
    rec.close()
    data = read_recording(path)
    for t in range(0, len(history), 7):  # maps survive many flushes that reuse the capture buffers
        for a in env.possible_agents:
            for c, kind in enumerate(("specific", "collaborative", "transmission")):
                np.testing.assert_array_equal(decode_map(data[f"/agents/{a}/{kind}"].latest_at(t, BUF)[0], 50),
                                              history[t]["maps"][a][c], err_msg=f"{a} {kind} {t}")
        assert data["/metrics/coverage"].latest_at(t, SCALARS) == pytest.approx(
            [history[t]["infos"][a]["coverage"] for a in env.possible_agents])
    frozen, recent = data["/arena/trajectories/frozen"], data["/arena/trajectories/recent"]
    assert len(frozen.rows_with(STRIPS)) >= 2  # the 32-move freeze happened
    for t in (0, 1, 31, 32, 33, 50, 64, 90):
        if t >= len(history):
            continue
        fr = frozen.latest_at(t, STRIPS)
        rc = recent.latest_at(t, STRIPS)
        for k, a in enumerate(env.possible_agents):
            f = [tuple(p) for p in fr[k]] if fr and len(fr[k]) else []
            r = [tuple(p) for p in rc[k]]
            if f:
                assert r[0] == f[-1]
                r = r[1:]
            cells = [tuple(c) for c in scene_to_cell(np.array(f + r), 50)]
            truth = [c for i, c in enumerate(history[t]["traj"][a]) if i == 0 or c != history[t]["traj"][a][i - 1]]
            assert cells == [tuple(c) for c in truth], (a, t)


def test_rrd_verify(forced_run):
    if not RERUN_CLI.exists():
        pytest.skip(f"rerun CLI not found at {RERUN_CLI}")
    path = forced_run[0]
    out = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    # the default blueprint is in the file
    from rerun.chunk import RrdReader

    assert len(RrdReader(str(path)).blueprints()) == 1


def test_streams_while_running(tmp_path):
    """Rows reach the file at every flush, before close (a crash loses at most the last flush)."""
    import time

    path = tmp_path / "live.rrd"
    rec, history, env = _run(path, 20, forced=False, flush_steps=8)
    try:
        deadline = time.monotonic() + 60.0  # waits for the flushes, however slow the machine
        while True:
            snapshot = tmp_path / "snapshot.rrd"
            steps = []
            if path.exists():  # the writer process creates it when it gets to the first episode
                shutil.copyfile(path, snapshot)
                try:
                    data = read_recording(snapshot)
                except (RuntimeError, ValueError):  # copied mid-message or before the first: read again
                    data = {}
                if "/metrics/team_coverage" in data:
                    steps = [s for s, _ in data["/metrics/team_coverage"].rows_with(SCALARS)]
            if len(steps) >= 16 or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert steps[:16] == list(range(16))  # flushed at 8 and 16 buffered steps
    finally:
        rec.close()
    assert len(read_recording(path)["/metrics/team_coverage"].rows_with(SCALARS)) == 21


def test_memory_mode_drain_bytes(tmp_path):
    env = ExplorationEnv(EnvConfig(max_steps=10))
    rec = Recorder(None)
    obs, infos = env.reset(seed=0)
    rec.log_reset(env, infos)

    def steps(k: int) -> None:
        nonlocal obs
        for _ in range(k):
            a = {x: STAY for x in obs}
            obs, r, te, tr, inf = env.step(a)
            rec.log_step(env, a, r, inf, terminations=te, truncations=tr)

    steps(4)
    first = rec.drain_bytes()
    steps(6)
    second = rec.drain_bytes()  # does not consume: the whole recording so far
    rec.close()
    final = rec.drain_bytes()
    counts = []
    for name, b in (("a", first), ("b", second), ("c", final)):
        f = tmp_path / f"{name}.rrd"
        f.write_bytes(b)
        counts.append(len(read_recording(f)["/metrics/team_coverage"].rows_with(SCALARS)))
    assert counts == [5, 11, 11]
    if RERUN_CLI.exists():
        out = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(tmp_path / "c.rrd")], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr


def test_two_episodes_continue_the_step_timeline(tmp_path):
    path = tmp_path / "two.rrd"
    rec, h1, _ = _run(path, 5, forced=False, seed=0)
    assert rec.current_step == 6
    rec, h2, env2 = _run(None, 4, forced=False, seed=1, rec=rec)
    rec.close()
    data = read_recording(path)
    steps = [s for s, _ in data["/metrics/team_coverage"].rows_with(SCALARS)]
    assert steps == list(range(6 + 5))
    gt = data["/arena/ground_truth"].rows_with(BUF)
    assert [s for s, _ in gt] == [0, 6]
    np.testing.assert_array_equal(decode_map(gt[1][1][0], 50), env2.arena)
    np.testing.assert_array_equal(
        decode_map(data["/agents/agent_2/collaborative"].latest_at(6 + 4, BUF)[0], 50), h2[4]["maps"]["agent_2"][1])
    starts = [s for s, v in data["/events"].rows_with(TEXT) if v[0].startswith("episode 2 start")]
    assert starts == [6]


@pytest.mark.parametrize("bad", ["missing_dir/run.rrd", "afile/run.rrd", "run.txt", "."])
def test_unwritable_path_is_a_user_error(tmp_path, bad):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(UserError) as e:
        Recorder(tmp_path / bad)
    assert "\n" not in str(e.value)


def test_run_record_checks_the_path_before_running(tmp_path, monkeypatch):
    from explore_viz.record import cli

    def boom(*a, **k):
        raise AssertionError("the run started")

    monkeypatch.setattr(cli, "_load_policy", boom)
    with pytest.raises(UserError, match="does not exist"):
        cli.run_record(cli.RecordArgs(policy="random", out=tmp_path / "nope" / "run.rrd"))
    with pytest.raises(UserError, match="--case"):
        cli.run_record(cli.RecordArgs(policy="random", out=tmp_path / "run.rrd", case=7))


def test_run_record_headless(tmp_path, capsys):
    from explore_viz.record import RecordArgs, run_record

    out = tmp_path / "run.rrd"
    assert run_record(RecordArgs(policy="random", out=out, seed=2, steps=15, progress=False)) == 0
    assert "wrote" in capsys.readouterr().out
    data = read_recording(out)
    assert [s for s, _ in data["/metrics/team_coverage"].rows_with(SCALARS)] == list(range(16))
    assert "study case 4" in data["/events"].rows_with(TEXT)[0][1][0]  # a baseline: the default case


def test_run_record_uses_the_policys_study_case_unless_told(tmp_path):
    from explore_viz.record import RecordArgs, run_record

    case2 = str(Path(__file__).resolve().parents[1] / "policies" / "case2")
    for case, expected in ((None, 2), (3, 3)):
        out = tmp_path / f"run{case}.rrd"
        assert run_record(RecordArgs(policy=case2, out=out, seed=1, steps=3, case=case, progress=False)) == 0
        first = read_recording(out)["/events"].rows_with(TEXT)[0][1][0]
        assert f"study case {expected}" in first, first


def _record_episode(env, rec: Recorder, probe, action: int = 2) -> list:
    """One seeded episode with every agent taking ``action``, recorded; ``probe(env)`` after the
    reset and after every step."""
    obs, infos = env.reset(seed=0)
    rec.log_reset(env, infos)
    out = [probe(env)]
    while env.agents:
        a = {x: action for x in obs}
        obs, r, te, tr, infos = env.step(a)
        rec.log_step(env, a, r, infos, terminations=te, truncations=tr)
        out.append(probe(env))
    return out


def test_turtlebot_scans_and_sim_time(tmp_path):
    robots = pytest.importorskip("explore_viz.robots")
    env = robots.TurtleBotEnv("paper", EnvConfig(max_steps=3), setup=1, seed=0)
    path = tmp_path / "tb.rrd"
    rec = Recorder(path)
    sims = _record_episode(env, rec, lambda e: e.sim_time)
    rec.close()
    data = read_recording(path)
    for a in env.possible_agents:
        assert f"/arena/scans/{a}" in data
    ent = data["/metrics/team_coverage"]
    assert [round(s, 6) for s, v in zip(ent.sim_time, ent.values) if SCALARS in v] == [round(s, 6) for s in sims]
    assert "/arena/robots" in data


def test_recording_started_mid_episode(tmp_path):
    """The app's Record toggle: recording starts at the current step (no infos at hand) and
    keeps the path walked so far."""
    env = ExplorationEnv(EnvConfig(max_steps=40))
    rng = np.random.default_rng(5)
    obs, _ = env.reset(seed=5)
    for _ in range(10):
        obs, *_ = env.step({a: int(rng.choice(np.flatnonzero(o["action_mask"][:N_MOVES]))) for a, o in obs.items()})
    path = tmp_path / "mid.rrd"
    rec = Recorder(path)
    cov0 = [env.coverage[a] for a in env.possible_agents]
    rec.log_reset(env)
    for _ in range(3):
        a = {x: int(rng.choice(np.flatnonzero(o["action_mask"][:N_MOVES]))) for x, o in obs.items()}
        obs, r, te, tr, inf = env.step(a)
        rec.log_step(env, a, r, inf)
    rec.close()
    data = read_recording(path)
    assert [s for s, _ in data["/metrics/team_coverage"].rows_with(SCALARS)] == [10, 11, 12, 13]
    np.testing.assert_allclose(data["/metrics/coverage"].latest_at(10, SCALARS), cov0)
    assert min(cov0) > 0
    fr = data["/arena/trajectories/frozen"].latest_at(13, STRIPS)
    rc = data["/arena/trajectories/recent"].latest_at(13, STRIPS)
    for k, a in enumerate(env.possible_agents):
        pts = [tuple(p) for p in fr[k]] + [tuple(p) for p in rc[k]][1:]
        truth = [c for i, c in enumerate(env.trajectories[a]) if i == 0 or c != env.trajectories[a][i - 1]]
        assert [tuple(c) for c in scene_to_cell(np.array(pts), 50)] == [tuple(c) for c in truth]
    assert any("recording starts at step 10" in v[0] for _, v in data["/events"].rows_with(TEXT))


def test_bench_record_smoke():
    from explore_viz.record.bench import bench_record

    out = bench_record(episodes=1, rounds=1, verbose=False, policy_episodes=1)
    assert out["step_alone_us"] > 0 and out["step_recorded_us"] > 0
    assert 100 < out["bytes_per_step"] < 20_000  # compressed maps that changed + geometry
    assert out["frontier_step_alone_us"] > out["step_alone_us"]  # BFS planning on top of the step
    if (Path(__file__).resolve().parents[1] / "policies" / "case4" / "policy.json").is_file():
        assert out["case4_step_alone_us"] > out["step_alone_us"]  # CNN inference on top


@pytest.mark.parametrize("grid_size,n_agents", [(21, 3), (10, 1)])
def test_other_sizes(tmp_path, grid_size, n_agents):
    """Odd n*n (byte-wise map compare), one agent (no pairs, no links)."""
    cfg = EnvConfig(grid_size=grid_size, n_agents=n_agents, max_steps=12)
    env = ExplorationEnv(cfg)
    rng = np.random.default_rng(0)
    path = tmp_path / "small.rrd"
    maps = []
    with Recorder(path, flush_steps=5) as rec:
        obs, infos = env.reset(seed=0)
        rec.log_reset(env, infos)
        maps.append(env.collaborative_map(env.possible_agents[-1]).copy())
        while env.agents:
            a = {x: int(rng.choice(np.flatnonzero(o["action_mask"]))) for x, o in obs.items()}
            obs, r, te, tr, infos = env.step(a)
            rec.log_step(env, a, r, infos, terminations=te, truncations=tr)
            maps.append(env.collaborative_map(env.possible_agents[-1]).copy())
    data = read_recording(path)
    ent = data[f"/agents/{env.possible_agents[-1]}/collaborative"]
    for t, m in enumerate(maps):
        np.testing.assert_array_equal(decode_map(ent.latest_at(t, BUF)[0], grid_size), m)
    assert len(data["/metrics/jaccard"].rows_with(SCALARS)) == len(maps)


# ------------------------------------------------------------------------------ the writer process

def _rows_by_entity(data: dict) -> dict:
    """Entity -> sorted list of (step, component, repr of its instances): comparable across files
    (chunk boundaries may differ, rows may not)."""
    out = {}
    for path, ent in data.items():
        rows = []
        for s, v in zip(ent.steps, ent.values):
            for comp, inst in v.items():
                rows.append((-1 if s is None else s, comp, repr([np.asarray(x).tolist() if isinstance(x, np.ndarray)
                                                                 else x for x in inst])))
        out[path] = sorted(rows)
    return out


def test_background_writer_writes_what_the_inline_writer_writes(tmp_path):
    """File recordings run the writer in its own process; the rows must be the same as with the
    writer in this process (two episodes, several flushes, rotating shared blocks)."""
    files = {}
    for background in (True, False):
        path = tmp_path / f"{'bg' if background else 'inline'}.rrd"
        rec = Recorder(path, flush_steps=8, background=background)
        assert rec.background is background
        for seed in (1, 2):
            _run(path, 30, forced=seed == 1, seed=seed, rec=rec)
        rec.close()
        files[background] = _rows_by_entity(read_recording(path))
    assert files[True].keys() == files[False].keys()
    assert "/agents/agent_2/collaborative" in files[True]
    for path in files[True]:
        if path != "/__properties":  # recording start time
            assert files[True][path] == files[False][path], path
    steps = [s for s, comp, _ in files[True]["/metrics/team_coverage"] if comp == SCALARS]
    assert steps == list(range(62))  # 2 x (reset + 30 steps) on one timeline


_CRASH_SCRIPT = """
import os, signal, sys
import numpy as np
from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.record import Recorder
env = ExplorationEnv(EnvConfig(max_steps=100))
rec = Recorder(sys.argv[1], flush_steps=10)
obs, infos = env.reset(seed=0)
rec.log_reset(env, infos)
for t in range(24):
    obs, r, te, tr, infos = env.step({a: 9 if t % 3 else 0 for a in env.agents})
    rec.log_step(env, None, r, infos, terminations=te, truncations=tr)
if sys.argv[2] == "kill":
    os.kill(os.getpid(), signal.SIGKILL)  # no close, no atexit
if sys.argv[2] == "drop":
    import gc
    del rec  # the last reference goes, no close()
    gc.collect()
# "exit" and "drop": the script ends without rec.close()
"""


@pytest.mark.parametrize("how,expected", [("kill", 20), ("exit", 25), ("drop", 25)])
def test_crash_or_forgotten_close_keeps_the_recording(tmp_path, how, expected):
    """SIGKILL of the recording process loses at most the steps not yet handed over: the file holds
    a gap-free prefix of the 25 rows (reset + 24 steps) that includes at least the two full blocks
    of 10 handed over before the kill (how far the third got depends on timing); a script that
    never calls close() gets every step, also when it dropped its last reference to the recorder.
    Either way the writer finishes the file with its footer."""
    path = tmp_path / f"{how}.rrd"
    proc = subprocess.run([sys.executable, "-c", _CRASH_SCRIPT, str(path), how], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == (-9 if how == "kill" else 0), proc.stderr[-500:]
    if how != "kill":  # after SIGKILL Python's resource tracker unlinks the blocks (and says so)
        assert "leaked shared_memory" not in proc.stderr
    import time

    deadline = time.monotonic() + 30  # after a kill, the writer finishes on its own
    while time.monotonic() < deadline:
        if path.exists() and subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)],
                                            capture_output=True).returncode == 0:
            break
        time.sleep(0.2)
    verify = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr[-500:]
    steps = [s for s, _ in read_recording(path)["/metrics/team_coverage"].rows_with(SCALARS)]
    if how == "kill":
        assert steps == list(range(len(steps))), "the rows kept after a kill are a gap-free prefix"
        assert expected <= len(steps) <= 25, len(steps)
    else:
        assert steps == list(range(expected))


_SIGNAL_SCRIPT = """
import signal, sys, time
# A process started from a terminal: default dispositions, also when the test run itself ignores
# SIGHUP (nohup) or SIGTERM, which a child would inherit (the recorder only hooks default ones).
signal.signal(signal.SIGHUP, signal.SIG_DFL)
signal.signal(signal.SIGTERM, signal.SIG_DFL)
from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.record import Recorder
env = ExplorationEnv(EnvConfig(max_steps=1_000_000))
rec = Recorder(sys.argv[1], flush_steps=10)
obs, infos = env.reset(seed=0)
rec.log_reset(env, infos)
def step(t):
    obs, r, te, tr, infos = env.step({a: 9 if t % 3 else 8 for a in env.agents})
    rec.log_step(env, None, r, infos, terminations=te, truncations=tr)
for t in range(25):
    step(t)
print("ready", flush=True)
if sys.argv[2] == "idle":
    time.sleep(300)
else:
    t = 25
    while True:
        step(t)
        t += 1
"""


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
@pytest.mark.parametrize("when", ["idle", "stepping"])
def test_sigterm_or_sighup_to_the_process_group_finishes_the_recording(tmp_path, sig, when):
    """kill -TERM / a closed terminal's SIGHUP to the recording's whole process group: the
    recording process closes its recording (every step logged, footer) and then ends by that
    signal; the file verifies and holds a gap-free prefix of the steps, all 26 rows (reset + 25
    steps, 5 of them not yet handed over) when the signal came between steps."""
    import os
    import signal
    import time

    signum = getattr(signal, sig)
    path = tmp_path / f"{sig}-{when}.rrd"
    proc = subprocess.Popen([sys.executable, "-c", _SIGNAL_SCRIPT, str(path), when], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ready", proc.stderr.read()[-500:] if proc.poll() is not None else line
        os.killpg(proc.pid, signum)
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert rc == -signum, proc.stderr.read()[-500:]
    deadline = time.monotonic() + 60  # the writer process may still be writing the footer
    while time.monotonic() < deadline:
        if subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True).returncode == 0:
            break
        time.sleep(0.2)
    verify = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr[-500:]
    steps = [s for s, _ in read_recording(path)["/metrics/team_coverage"].rows_with(SCALARS)]
    assert steps == list(range(len(steps))), "a gap-free prefix"
    if when == "idle":
        assert len(steps) == 26
    else:
        assert len(steps) >= 26


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_writer_process_ignores_termination_signals(tmp_path, sig):
    """A SIGTERM / SIGHUP / SIGINT sent to the writer process itself does not cut the file short:
    it keeps writing until the recording is closed (or its recording process is gone)."""
    import os
    import signal

    env = ExplorationEnv(EnvConfig(max_steps=30))
    path = tmp_path / "ignored.rrd"
    rec = Recorder(path, flush_steps=4)
    obs, infos = env.reset(seed=0)
    rec.log_reset(env, infos)
    rec.flush()  # the writer process is up and has written the first row
    os.kill(rec.writer_pid, getattr(signal, sig))
    while env.agents:
        obs, r, te, tr, infos = env.step({a: 9 for a in env.agents})
        rec.log_step(env, None, r, infos, terminations=te, truncations=tr)
    rec.close()
    steps = [s for s, _ in read_recording(path)["/metrics/team_coverage"].rows_with(SCALARS)]
    assert steps == list(range(31))
    verify = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr[-500:]


def test_writer_process_death_is_a_clear_error(tmp_path):
    env = ExplorationEnv(EnvConfig(max_steps=50))
    rec = Recorder(tmp_path / "dead.rrd", flush_steps=4)
    obs, infos = env.reset(seed=0)
    rec.log_reset(env, infos)
    rec._sink.proc.kill()
    rec._sink.proc.wait()
    with pytest.raises(RuntimeError, match="recording failed .*writer process exited with code -9"):
        for _ in range(20):
            obs, r, te, tr, infos = env.step({a: 9 for a in env.agents})
            rec.log_step(env, None, r, infos, terminations=te, truncations=tr)
        rec.flush()
    with pytest.raises(UserError, match="recording failed"):  # close: one line, nothing passes for finished
        rec.close()
    rec.close()  # idempotent after the error


def test_fast_capture_equals_the_generic_capture(tmp_path):
    """log_step reads an ExplorationEnv's batched core directly; the rows must be exactly what
    the generic path (maps, positions, links and infos through the public views) produces."""
    files = {}
    for fast in (True, False):
        path = tmp_path / f"{'fast' if fast else 'generic'}.rrd"
        env = ExplorationEnv(EnvConfig(max_steps=25))
        rng = np.random.default_rng(5)
        with Recorder(path, flush_steps=7, background=False, fast_capture=fast) as rec:
            obs, infos = env.reset(seed=5, options={"starts": STARTS})
            rec.log_reset(env, infos)
            assert rec._fast is fast
            t = 0
            while env.agents:
                t += 1
                actions = _forced_actions(obs, t, rng)
                obs, rewards, terms, truncs, infos = env.step(actions)
                rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs)
        files[fast] = _rows_by_entity(read_recording(path))
    assert any("merge" in r[2] for r in files[True]["/events"])  # the forced comm steps merged
    for path in files[True]:
        if path != "/__properties":
            assert files[True][path] == files[False][path], path


def test_a_step_not_logged_leaves_the_logged_steps_right(tmp_path):
    """A step the recorder is not shown is simply missing: every logged step's maps are the env's."""
    path = tmp_path / "skip.rrd"
    env = ExplorationEnv(EnvConfig(max_steps=20))
    rec = Recorder(path, flush_steps=6)
    obs, infos = env.reset(seed=4)
    rec.log_reset(env, infos)
    truth = {0: env.collaborative_map("agent_0").copy()}
    rng = np.random.default_rng(4)
    for t in range(1, 21):
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()}
        obs, rewards, terms, truncs, infos = env.step(actions)
        if t == 9:
            continue  # not logged
        rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs)
        truth[t] = env.collaborative_map("agent_0").copy()
    rec.close()
    ent = read_recording(path)["/agents/agent_0/collaborative"]
    assert 9 not in [s for s, _ in ent.rows_with(BUF)]
    for t, m in truth.items():
        np.testing.assert_array_equal(decode_map(ent.latest_at(t, BUF)[0], 50), m, err_msg=f"step {t}")


def test_state_changed_between_steps_is_recorded_as_it_is(tmp_path):
    """The env's state edited outside env.step (no log_reset) is recorded as the env holds it:
    the recorder copies the maps it is shown, it does not derive them from the actions."""
    env = ExplorationEnv(EnvConfig(max_steps=50))
    path = tmp_path / "changed.rrd"
    rec = Recorder(path, flush_steps=4)
    obs, infos = env.reset(seed=0, options={"starts": STARTS})
    rec.log_reset(env, infos)
    truth = {}
    for t in range(1, 12):
        if t == 3:  # an edit the recorder is not told about: agent_0 "knows" a far corner
            assert (env.core.maps[0, 0, 1, 45:49, 45:49] == 2).all()
            env.core.maps[0, 0, 1, 45:49, 45:49] = 0
        obs, r, te, tr, infos = env.step({a: STAY for a in env.agents})
        rec.log_step(env, None, r, infos, terminations=te, truncations=tr)
        truth[t] = env.collaborative_map("agent_0").copy()
    rec.close()
    ent = read_recording(path)["/agents/agent_0/collaborative"]
    assert [s for s, _ in ent.rows_with(BUF)] == [0, 3]  # staying agents: only the edit changed it
    for t, m in truth.items():
        np.testing.assert_array_equal(decode_map(ent.latest_at(t, BUF)[0], 50), m, err_msg=f"step {t}")


def test_no_shared_memory_room_keeps_the_writer_in_process(tmp_path, monkeypatch):
    import explore_viz.record.recorder as recorder_module

    monkeypatch.setattr(recorder_module, "shared_memory_room", lambda: 1 << 20)
    rec, history, env = _run(tmp_path / "inline.rrd", 5, forced=False)
    assert rec.background is False
    rec.close()
    assert len(read_recording(tmp_path / "inline.rrd")["/metrics/team_coverage"].rows_with(SCALARS)) == 6


def test_one_recording_switches_between_worlds(tmp_path):
    """The app can switch worlds while recording: a grid episode, then a TurtleBot3 episode (other
    buffer shapes: laser scans), then a grid episode again, all in one file with the writer process."""
    robots = pytest.importorskip("explore_viz.robots")
    path = tmp_path / "switch.rrd"
    rec = Recorder(path, flush_steps=4)
    assert rec.background
    grid = ExplorationEnv(EnvConfig(max_steps=6))
    tb = robots.TurtleBotEnv("paper", EnvConfig(max_steps=3), setup=1, seed=0)
    team: list[float] = []
    for env in (grid, tb, grid):
        team += _record_episode(env, rec, lambda e: e.team_coverage)
    rec.close()
    data = read_recording(path)
    rows = data["/metrics/team_coverage"].rows_with(SCALARS)
    assert [s for s, _ in rows] == list(range(len(team)))  # 7 + 4 + 7 steps on one timeline
    assert np.allclose([v[0] for _, v in rows], team)
    scan_steps = sorted({s for s, _ in data["/arena/scans/agent_0"].rows_with("Points2D:positions")})
    assert scan_steps == list(range(7, 11))  # laser hits only in the TurtleBot3 episode


# ---------------------------------------------------------------- communication that can fail

def _comm_run(tmp_path: Path, steps: int, comm_steps: set[int], mode: str = "process", **knobs):
    """Two agents 3 cells apart (linked: comm range is 10 cells) on an empty 20 x 20 arena, both
    staying, both taking comm at ``comm_steps``; returns (recording, per-step env facts).
    ``mode``: "process" (writer process), "inline" (writer in this process) or "generic"
    (the capture through the env's views)."""
    env = ExplorationEnv(EnvConfig(grid_size=20, n_agents=2, max_steps=steps, obstacle_density=(0.0, 0.0), **knobs))
    path = tmp_path / "comm.rrd"
    # several blocks: facts kept across hand-offs
    rec = Recorder(path, flush_steps=2, background=None if mode == "process" else False,
                   fast_capture=mode != "generic")
    logged = env
    obs, infos = env.reset(seed=1, options={"starts": [(5, 5), (5, 8)]})
    rec.log_reset(logged, infos)
    facts = [{"failed": env.failed_links.copy(), "in_flight": env.messages_in_flight, "gain": None,
              "tx": env.transmission_map("agent_0").copy()}]
    t = 0
    while env.agents:
        t += 1
        actions = {a: COMM if t in comm_steps else STAY for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        rec.log_step(logged, actions, rewards, infos, terminations=terms, truncations=truncs)
        facts.append({"failed": env.failed_links.copy(), "in_flight": env.messages_in_flight,
                      "gain": {a: infos[a]["comm_gain"] for a in env.possible_agents},
                      "tx": env.transmission_map("agent_0").copy()})
    rec.close()
    return read_recording(path), facts


def _texts(data: dict) -> list[tuple[int, str]]:
    return [(s, v[0]) for s, v in data["/events"].rows_with(TEXT)]


@pytest.mark.parametrize("mode", ["process", "inline", "generic"])
def test_comm_loss_records_every_failed_link(tmp_path, mode):
    data, facts = _comm_run(tmp_path, 5, {1, 2, 3, 4, 5}, mode, comm_loss=1.0)
    assert all(f["failed"][0, 1] and f["failed"][1, 0] for f in facts[1:])  # the env: the link always fails
    assert not facts[0]["failed"].any()  # a reset is no step
    failed = [(s, x) for s, x in _texts(data) if "failed" in x]
    assert failed == [(t, f"step {t}: link agent_0–agent_1 failed") for t in range(1, 6)]
    assert not [x for _, x in _texts(data) if ": merge " in x]  # no link, no merge
    lost = data["/metrics/messages_lost"].rows_with(SCALARS)
    assert [(s, list(v)) for s, v in lost] == [(0, [0.0])] + [(t, [1.0]) for t in range(1, 6)]
    end = [x for _, x in _texts(data) if x.startswith("episode end")]
    assert len(end) == 1 and end[0].endswith("links lost 5")
    # the failed link drawn between the agents' cells (5, 5) and (5, 8), none at the reset
    fl = data["/arena/failed_links"]
    assert fl.latest_at(0, STRIPS) == []
    for t in range(1, 6):
        (seg,) = fl.latest_at(t, STRIPS)
        np.testing.assert_allclose(np.stack(seg), cell_to_scene(np.array([[5, 5], [5, 8]]), 20))
    assert data["/arena/links"].latest_at(3, STRIPS) == []
    # the transmission map's failed-link value is recorded as the env has it
    tx = data["/agents/agent_0/transmission"]
    assert facts[3]["tx"][5, 8] == 4
    np.testing.assert_array_equal(decode_map(tx.latest_at(3, BUF)[0], 20), facts[3]["tx"])
    assert "/metrics/messages_in_flight" not in data  # no latency
    if mode == "process" and RERUN_CLI.exists():  # the file with the new entities is valid rerun
        out = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(tmp_path / "comm.rrd")],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr


@pytest.mark.parametrize("mode", ["process", "generic"])
def test_comm_latency_records_the_landing(tmp_path, mode):
    data, facts = _comm_run(tmp_path, 5, {1}, mode, comm_latency=2)
    assert [f["in_flight"] for f in facts] == [0, 2, 2, 0, 0, 0]  # one message to each agent
    gains = facts[3]["gain"]
    assert gains["agent_0"] > 0 and gains["agent_1"] > 0 and not any(facts[1]["gain"].values())
    texts = _texts(data)
    assert (1, "step 1: exchange agent_0 + agent_1 (network 0): maps in flight, landing at step 3") in texts
    received = [(s, x) for s, x in texts if "received" in x]
    assert received == [(3, f"step 3: agent_0 received agent_1's map from step 1: {gains['agent_0']} cells"),
                        (3, f"step 3: agent_1 received agent_0's map from step 1: {gains['agent_1']} cells")]
    flight = data["/metrics/messages_in_flight"].rows_with(SCALARS)
    assert [float(v[0]) for _, v in flight] == [0.0, 2.0, 2.0, 0.0, 0.0, 0.0]
    assert "/metrics/messages_lost" not in data and "/arena/failed_links" not in data  # no loss


def test_comm_entities_absent_with_the_paper_model(forced_run):
    _, _, _, data = forced_run
    assert not {"/arena/failed_links", "/metrics/messages_lost", "/metrics/messages_in_flight"} & set(data)
    assert not [x for _, x in _texts(data) if ": link " in x or "received" in x or "in flight" in x]
    assert all(x.endswith(f"collisions {x.rsplit(' ', 1)[-1]}") for _, x in _texts(data) if x.startswith("episode end"))


def test_failed_link_colour_in_app_images_and_recording_classes():
    from explore_viz.app.images import decode_png, map_image
    from explore_viz.palette import FAILED_LINK_COLOR, TX_COLORS
    from explore_viz.record.style import TRANSMISSION_CLASSES

    env = ExplorationEnv(EnvConfig(grid_size=20, n_agents=2, obstacle_density=(0.0, 0.0), comm_loss=1.0))
    env.reset(seed=1, options={"starts": [(5, 5), (5, 8)]})
    env.step({a: STAY for a in env.agents})
    tx = env.transmission_map("agent_0")
    assert tx[5, 8] == 4
    rgb = decode_png(map_image(tx, None, (0, 0, 0), transmission=True, scale=1))
    assert tuple(rgb[19 - 5, 8]) == tuple(TX_COLORS[4]) == FAILED_LINK_COLOR  # flipped: +y up
    assert TRANSMISSION_CLASSES[4][:2] == (4, "failed link")


def test_entity_prefix_puts_every_entity_under_it_and_runs_merge_into_one_recording(tmp_path):
    """Two runs, one Recorder each (one recording id, prefixes /runs/a and /runs/b; one writer in
    its own process, one in this one), merged into one file: one recording whose two entity trees
    each hold their run's team coverage at every step."""
    import uuid

    from explore_viz.record import merge_rrd

    rid = str(uuid.uuid4())
    histories = {}
    files = []
    for run, seed, background in (("a", 1, True), ("b", 2, False)):
        path = tmp_path / f"{run}.rrd"
        rec = Recorder(path, flush_steps=4, background=background, entity_prefix=f"/runs/{run}", recording_id=rid)
        rec, histories[run], _ = _run(path, 10, forced=False, seed=seed, rec=rec)
        rec.close()
        files.append(path)
    one = read_recording(files[0])
    assert all(p.startswith("/runs/a/") or p == "/runs/a" for p in one if p != "/__properties"), sorted(one)
    assert {"/runs/a/arena", "/runs/a/agents", "/runs/a/arena/ground_truth", "/runs/a/events",
            "/runs/a/agents/agent_0/transmission", "/runs/a/metrics/team_coverage"} <= set(one)
    merged = tmp_path / "merged.rrd"
    merged.write_bytes(merge_rrd([f.read_bytes() for f in files]))
    data = read_recording(merged)
    for run, history in histories.items():
        team = data[f"/runs/{run}/metrics/team_coverage"].rows_with(SCALARS)
        assert [s for s, _ in team] == list(range(len(history)))
        np.testing.assert_allclose([float(np.ravel(v)[0]) for _, v in team], [h["team"] for h in history])
    assert histories["a"][-1]["team"] != histories["b"][-1]["team"]  # two different runs
    assert not any(p.startswith(("/arena", "/agents", "/metrics", "/events")) for p in data)
    if RERUN_CLI.exists():
        out = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(merged)], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0, out.stderr


def test_entity_prefix_must_be_a_path(tmp_path):
    for bad in ("runs/a", "/runs/a/"):
        with pytest.raises(ValueError, match="entity_prefix"):
            Recorder(tmp_path / "x.rrd", entity_prefix=bad)


def test_direct_links_of_many_rows_at_once():
    """The link rule over a batch of rows (the recorder derives a block's links with it) is
    the rule row by row: hand-worked, comm_pad 3."""
    from explore_viz.env.grid import direct_links

    rows = np.array([[[0, 0], [0, 3], [5, 5]],     # 0-1 at distance 3: linked; 2 too far from both
                     [[2, 2], [5, 5], [9, 9]],     # 0-1 at Chebyshev 3: linked; 1-2 at 4: not
                     [[4, 4], [4, 5], [5, 4]]])    # all within 1: every pair
    expected = np.array([[[0, 1, 0], [1, 0, 0], [0, 0, 0]],
                         [[0, 1, 0], [1, 0, 0], [0, 0, 0]],
                         [[0, 1, 1], [1, 0, 1], [1, 1, 0]]], bool)
    np.testing.assert_array_equal(direct_links(rows, 3), expected)
    for r in range(3):
        np.testing.assert_array_equal(direct_links(rows[r], 3), expected[r])


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2 if hasattr(os, "sched_getaffinity") else True,
                    reason="needs Linux and two CPUs")
def test_every_writer_thread_is_kept_to_one_cpu(tmp_path):
    """The writer process and all its threads (rerun's and numpy's, started at import before the
    writer pins itself) run on one CPU, so none of them preempts the run being recorded."""
    env = ExplorationEnv(EnvConfig(max_steps=5))
    with Recorder(tmp_path / "pinned.rrd", background=True) as rec:
        obs, infos = env.reset(seed=0)
        rec.log_reset(env, infos)
        rec.flush()  # the writer is up, its stream open
        cpus = set()
        for tid in os.listdir(f"/proc/{rec.writer_pid}/task"):
            status = Path(f"/proc/{rec.writer_pid}/task/{tid}/status").read_text()
            cpus.add(next(line.split()[1] for line in status.splitlines() if line.startswith("Cpus_allowed_list")))
    assert cpus == {str(max(os.sched_getaffinity(0)))}


def test_a_slow_run_hands_its_steps_over_before_the_block_is_full(tmp_path):
    """With the writer process, a block that holds EAGER_ROWS steps taken over EAGER_SECONDS or
    more goes to the writer then (its next block is free), not when full: steps 1-64 of a slow
    run are in the writer's hands after step 64."""
    from explore_viz.record.recorder import EAGER_ROWS, EAGER_SECONDS

    env = ExplorationEnv(EnvConfig(max_steps=100))
    rng = np.random.default_rng(0)
    with Recorder(tmp_path / "slow.rrd", background=True, flush_steps=256, flush_seconds=60.0) as rec:
        obs, infos = env.reset(seed=0)
        rec.log_reset(env, infos)
        rec.flush()  # the reset row handed over: the block is empty
        time.sleep(EAGER_SECONDS)
        for t in range(1, EAGER_ROWS + 1):
            actions = random_agent_actions(obs, rng)
            obs, rewards, terms, truncs, infos = env.step(actions)
            rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs)
            assert rec._block.count == (t if t < EAGER_ROWS else 0)  # handed over at the 64th step


def test_a_hand_off_for_freshness_never_waits_for_a_starting_writer(tmp_path):
    """The time-based hand-off is skipped while the writer cannot take the block without a wait
    (its process still starting): the steps stay buffered, none is lost, and they go over at the
    first step after it can."""
    env = ExplorationEnv(EnvConfig(max_steps=50))
    rng = np.random.default_rng(1)
    path = tmp_path / "starting.rrd"
    with Recorder(path, background=False, flush_seconds=0.0) as rec:
        writer_up = [False]
        rec._sink.attached = lambda blk: writer_up[0]
        obs, infos = env.reset(seed=1)
        rec.log_reset(env, infos)
        for t in range(1, 8):
            if t == 7:
                writer_up[0] = True
            actions = random_agent_actions(obs, rng)
            obs, rewards, terms, truncs, infos = env.step(actions)
            rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs)
            assert rec._block.count == (t + 1 if t < 7 else 0)  # reset row + t steps, then handed over
    steps = [s for s, _ in read_recording(path)["/metrics/team_coverage"].rows_with(SCALARS)]
    assert steps == list(range(8))
