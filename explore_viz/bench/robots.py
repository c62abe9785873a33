"""``explore-viz bench robots``: real-time factor of the TurtleBot3 world, and what costs.

Four Burgers with 360-beam LDS-01 lasers at 5 Hz and per-robot mapping, driven by the
frontier policy on the paper world (setup 1), one process, one core. A cProfile pass splits the
wall time into physics, controller, laser, mapping, bridge/maps, localization and policy.
``--world paper-slam`` measures it with odometry noise and scan-matching localization on.
"""

from __future__ import annotations

import cProfile
import pstats
import time
from typing import Any

from explore_viz.env.config import EnvConfig
from explore_viz.robots.env import TurtleBotEnv

def _run(steps: int, seed: int, world: str) -> tuple[float, float, int]:
    from explore_viz.learn.policy import load_policy

    env = TurtleBotEnv(world, EnvConfig(max_steps=10_000), setup=1, seed=seed)
    policy = load_policy("frontier", env.config, seed=seed)
    obs, _ = env.reset(seed=seed)
    policy.reset()
    t0 = time.perf_counter()
    while env.agents and env.step_count < steps:
        obs, *_ = env.step(policy.act(obs))
    wall = time.perf_counter() - t0
    return env.sim_time, wall, env.step_count


def _breakdown(prof: cProfile.Profile, total: float) -> dict[str, float]:
    stats = pstats.Stats(prof)
    out: dict[str, float] = {}
    localizer: dict[str, float] = {}  # Localizer's methods call ScanMatcher's of the same name: the outer one
    raw = stats.stats  # type: ignore[attr-defined]
    for (file, line, name), (_, _, tt, ct, _) in raw.items():
        if "mapper.py" in file and name == "integrate":
            out["mapping (integrate scans)"] = out.get("mapping (integrate scans)", 0.0) + ct
        elif "mapper.py" in file and name == "occupancy":
            out["occupancy grid + bridge (Alg. 3)"] = out.get("occupancy grid + bridge (Alg. 3)", 0.0) + ct
        elif "laser.py" in file and name == "scan":
            out["laser"] = out.get("laser", 0.0) + ct
        elif "robot.py" in file and name == "tick":
            out["physics (pymunk + sweeps)"] = out.get("physics (pymunk + sweeps)", 0.0) + ct
        elif "controller.py" in file and name == "control":
            out["controller (Alg. 4)"] = out.get("controller (Alg. 4)", 0.0) + ct
        elif "robot.py" in file and name in ("set_command", "pose_list"):
            out["controller (Alg. 4)"] = out.get("controller (Alg. 4)", 0.0) + ct
        elif "odometry.py" in file and name == "update":
            out["odometry noise"] = out.get("odometry noise", 0.0) + ct
        elif "localization.py" in file and name in ("predict", "correct", "add_scans"):
            localizer[name] = max(localizer.get(name, 0.0), ct)
        elif "policy.py" in file and name == "act":
            out["policy"] = out.get("policy", 0.0) + ct
    if localizer:
        out["localization (scan matching)"] = sum(localizer.values())
    out = {k: v / total for k, v in out.items()}
    out["other (env loop, grid kernels)"] = max(0.0, 1.0 - sum(out.values()))
    return out


def bench_robots(steps: int = 60, seed: int = 0, world: str = "paper") -> dict[str, Any]:
    """Real-time factor (simulated s per wall s) over ``steps`` RL steps, and the profile;
    ``world`` ``paper-slam``: with odometry noise and scan matching."""
    sim, wall, done = _run(steps, seed, world)
    prof = cProfile.Profile()
    prof.enable()
    psim, pwall, _ = _run(steps, seed, world)
    prof.disable()
    shares = _breakdown(prof, pwall)
    result: dict[str, Any] = {
        "world": world, "robots": 4, "beams": 360, "scan_hz": 5.0, "steps": done,
        "sim_time_s": round(sim, 1), "wall_time_s": round(wall, 3),
        "real_time_factor": round(sim / wall, 1),
        "sim_s_per_step": round(sim / max(done, 1), 2),
        "ms_per_rl_step": round(1000 * wall / max(done, 1), 2),
        "profile_shares": {k: round(v, 3) for k, v in sorted(shares.items(), key=lambda kv: -kv[1])},
    }
    print(f"TurtleBot3 world {world!r}, 4 robots, 360 beams at 5 Hz, mapping on: {done} RL steps, "
          f"{sim:.0f} s simulated in {wall:.2f} s -> {sim / wall:.0f}x real time "
          f"({result['ms_per_rl_step']} ms per RL step, {result['sim_s_per_step']} s simulated per step)")
    print(f"{'part':<36}{'share of wall time (cProfile)':>30}")
    for k, v in result["profile_shares"].items():
        print(f"{k:<36}{100 * v:>29.1f}%")
    return result
