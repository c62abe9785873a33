"""The live session behind `explore-viz serve`, without any viser code.

One `Session` owns the environment, the policy, the edited arena and the per-step history.
Every public method takes `self.lock`, so the simulation thread and the GUI request threads
can call it concurrently. The view reads a `Snapshot` (copied arrays) and never touches the env.

Design decisions (where the issue is silent):
- An arena or start edit restarts the episode at step 0 with the edited arena: maps learned
  on the old arena would contradict the new one.
- The seed picks the random arena (seed N -> arena N) and seeds the policy; "New random arena"
  moves to seed + 1. Reset replays the same arena and starts.
- The app's episodes run up to 1000 steps (the paper's evaluation length), not the training 200.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import threading
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from explore_viz.env import Arena, EnvConfig, ExplorationEnv, load_arena, metrics, save_arena
from explore_viz.env.arena import free_components as _free_labels
from explore_viz.env.grid import ACTION_NAMES, COMM, N_ACTIONS, STAY, network_ids
from explore_viz.paths import policies_dirs
from explore_viz.errors import UserError

APP_MAX_STEPS = 1000
MANUAL = "manual"
WORLD_GRID = "grid"
WORLD_TURTLEBOT = "turtlebot"


class EditRefused(UserError):
    """An edit that would break the arena; the message says why and nothing changed."""


class SimEnv(Protocol):
    """What the app needs from an env: ExplorationEnv and TurtleBotEnv both provide it."""

    config: Any
    arena: np.ndarray
    positions: dict[str, tuple[int, int]]
    step_count: int
    links: np.ndarray
    trajectories: dict[str, list[tuple[int, int]]]
    d_shared: int
    team_coverage: float
    possible_agents: list[str]

    def reset(self, seed: int | None = ..., options: dict | None = ...) -> tuple[dict, dict]: ...
    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]: ...
    def agent_specific_map(self, agent: str) -> np.ndarray: ...
    def collaborative_map(self, agent: str) -> np.ndarray: ...
    def transmission_map(self, agent: str) -> np.ndarray: ...


def default_policy() -> str:
    """`policies/case4` (in the working folder, else the shipped one), else frontier."""
    for d in policies_dirs():
        if (d / "case4" / "policy.json").is_file():
            return str(d / "case4")
    return "frontier"


def policy_choices() -> list[str]:
    """Every policy folder in policies/, then the baselines (frontier, coordinated, random), and manual."""
    from explore_viz.learn.policy import available_policies

    found = [p for d in policies_dirs() for p in available_policies(d)] + available_policies(None)
    return [*dict.fromkeys(found), MANUAL]


def make_policy(spec: str, config: Any, seed: int) -> Any:
    """A learn.policy Policy for `spec`, or None for manual; UserError when it cannot load."""
    if spec == MANUAL:
        return None
    from explore_viz.learn.policy import load_policy

    try:
        return load_policy(spec, config, seed=seed)
    except (UserError, ValueError, OSError) as err:
        msg = str(err)
        raise UserError(msg if spec in msg else f"cannot load policy {spec}: {msg}") from err


def free_components(arena: np.ndarray) -> int:
    """Number of 4-connected components of free cells."""
    return int(_free_labels(np.asarray(arena))[1])


def check_layout(arena: np.ndarray, starts: list[tuple[int, int]], names: list[str]) -> None:
    """Raise EditRefused when the arena/starts pair breaks DESIGN.md's rules."""
    n = arena.shape[0]
    seen: dict[tuple[int, int], str] = {}
    for name, (y, x) in zip(names, starts):
        if not (0 <= y < n and 0 <= x < n):
            raise EditRefused(f"{name}'s start ({y}, {x}) is outside the {n}x{n} arena")
        if arena[y, x]:
            raise EditRefused(f"{name}'s start ({y}, {x}) would be on an obstacle")
        if (y, x) in seen:
            raise EditRefused(f"{name} and {seen[(y, x)]} would start on the same cell ({y}, {x})")
        seen[(y, x)] = name
    parts = free_components(arena)
    if parts > 1:
        raise EditRefused(f"free space would split into {parts} disconnected parts")
    if int((arena == 0).sum()) < len(starts):
        raise EditRefused("not enough free cells for every agent")


@dataclasses.dataclass
class Snapshot:
    """Everything the view draws, copied under the lock."""

    world: str
    n: int
    cell_size: float
    agents: list[str]
    step: int
    done: bool
    arena: np.ndarray  # uint8 [n, n] 0/1
    arena_version: int
    step_version: int
    positions: np.ndarray  # int [N, 2] (y, x)
    starts: list[tuple[int, int]]
    maps: np.ndarray  # uint8 [N, 3, n, n] specific, collaborative, transmission
    links: np.ndarray  # bool [N, N]
    networks: np.ndarray  # int [N]
    merge_pairs: list[tuple[int, int]]  # agent index pairs that exchanged maps this step
    trajectories: list[np.ndarray]  # per agent int [T, 2]
    coverage: np.ndarray  # float [N] collaborative-map coverage of free cells
    team_coverage: float
    jaccard: float
    d_shared: int
    rewards: np.ndarray  # float [N] last step
    returns: np.ndarray  # float [N] since reset
    last_actions: list[str]
    history: dict[str, np.ndarray]
    playing: bool
    speed: float
    policy: str
    study_case: int
    seed: int
    always_comm: bool
    forced: list[str]
    edits: int
    detection_pad: int
    comm_pad: int
    robot_poses: dict[str, tuple[float, float, float]] | None
    pose_trails: list[np.ndarray] | None  # per agent float [T, 3] (x, y, yaw), TurtleBot3 world
    boxes: list[tuple[float, float, float, float, float]]  # (x, y, w, h, yaw), TurtleBot3 world
    scans: np.ndarray | None  # float32 [N, 360] laser ranges (m), TurtleBot3 world


class Session:
    """Shared, thread-safe live session (grid world; TurtleBot3 world when robots exists)."""

    def __init__(
        self,
        policy: str | None = None,
        seed: int = 0,
        study_case: int | None = None,
        n_agents: int = 4,
        grid_size: int = 50,
        world: str = WORLD_GRID,
    ) -> None:
        self.lock = threading.RLock()
        self.config = EnvConfig(
            grid_size=grid_size, n_agents=n_agents, study_case=study_case or 4, max_steps=APP_MAX_STEPS
        )
        self.agents = [f"agent_{i}" for i in range(n_agents)]
        self.world = world
        self.seed = int(seed)
        self.playing = False
        self.speed = 10.0
        self.always_comm = False
        self.forced: set[str] = set()
        self.manual_actions: dict[str, int] = {a: STAY for a in self.agents}
        self.edits = 0
        self.arena_version = 0
        self.step_version = 0
        self.recorder: Any = None
        self.record_path: str | None = None
        self.last_recorder: Any = None
        self.policy_spec = policy or default_policy()
        self.policy = make_policy(self.policy_spec, self.config, self.seed)
        from explore_viz.learn.policy import run_study_case

        self.config = dataclasses.replace(self.config, study_case=run_study_case(study_case, self.policy))
        self.world_data: Any = None  # TurtleBot3 world (boxes) in turtlebot mode
        if world == WORLD_TURTLEBOT:
            from explore_viz.robots import load_world

            self.world_data = load_world("paper")
        self.env: SimEnv = self._make_env()
        self._reset_env(self.env, options={})
        self.starts = [tuple(map(int, self.env.positions[a])) for a in self.agents]

    # ----- internals (caller holds the lock) -----
    def _make_env(self) -> SimEnv:
        return self._env_for(self.world_data)

    def _env_for(self, world_data: Any) -> SimEnv:
        if self.world == WORLD_TURTLEBOT:
            from explore_viz.robots import TurtleBotEnv

            return TurtleBotEnv(world_data, self.config, setup=1, seed=self.seed)
        return ExplorationEnv(self.config)

    def _reset_env(self, env: SimEnv, options: dict) -> None:
        obs, infos = env.reset(seed=self.seed, options=options)
        self.env = env
        self.obs = obs
        self.done = False
        n_ag = len(self.agents)
        self.rewards = np.zeros(n_ag)
        self.returns = np.zeros(n_ag)
        self.last_actions = ["-"] * n_ag
        self.infos: dict[str, dict] = {}
        self.merge_pairs: list[tuple[int, int]] = []
        self.history: dict[str, list[float]] = {"step": [0.0], "team": [float(env.team_coverage)],
                                                "d_shared": [float(env.d_shared)]}
        for i, a in enumerate(self.agents):
            self.history[a] = [self._coverage(a)]
        if self.policy is not None:
            self.policy.reset()
        self.pose_trails = self._poses_now()
        if self.recorder is not None:
            self.recorder.log_reset(env, infos)
        self.arena_version += 1
        self.step_version += 1

    def _poses_now(self) -> dict[str, list[tuple[float, float, float]]] | None:
        poses = getattr(self.env, "robot_poses", None)
        return None if poses is None else {a: [tuple(map(float, poses[a]))] for a in self.agents}

    def _coverage(self, agent: str) -> float:
        free = self.env.arena == 0
        known = self.env.collaborative_map(agent) != 2
        return float((known & free).sum() / max(1, free.sum()))

    def _apply_layout(self, arena: np.ndarray | None, starts: list[tuple[int, int]],
                      world_data: Any = None) -> None:
        """Validate, then restart the episode on a fresh env; on any error nothing changes.

        Grid world: `arena` is the new grid. TurtleBot3 world: `world_data` the new boxes
        (rasterized and checked by robots.validate_world).
        """
        options: dict[str, Any] = {"starts": [tuple(s) for s in starts]}
        world_data = self.world_data if world_data is None else world_data
        try:
            if self.world == WORLD_GRID:
                grid = np.asarray(self.env.arena if arena is None else arena, dtype=np.uint8)
                options["arena"] = grid
            else:
                from explore_viz.robots import validate_world

                grid = validate_world(world_data)
            check_layout(grid, starts, self.agents)
            env = self._env_for(world_data)
            self._reset_env(env, options)  # assigns nothing unless env.reset succeeds
        except (ValueError, UserError) as err:
            raise EditRefused(str(err)) from err
        self.world_data = world_data
        self.starts = [tuple(map(int, s)) for s in starts]
        self.edits += 1

    def _actions(self) -> dict[str, int]:
        if self.policy is None:
            actions = dict(self.manual_actions)
        else:
            obs = {a: self.obs[a] for a in self.agents if a in self.obs}
            actions = {a: int(v) for a, v in self.policy.act(obs).items()}
        for a in self.agents:
            if self.always_comm or a in self.forced:
                actions[a] = int(COMM)
        return actions

    # ----- stepping -----
    def step(self) -> bool:
        """One env step with the current policy and overrides; False when the episode is over."""
        with self.lock:
            if self.done:
                self.playing = False
                return False
            actions = self._actions()
            obs, rewards, terms, truncs, infos = self.env.step(actions)
            self.obs, self.infos = obs, infos
            self.forced.clear()
            self.rewards = np.array([float(rewards.get(a, 0.0)) for a in self.agents])
            self.returns += self.rewards
            self.last_actions = [ACTION_NAMES[int(infos.get(a, {}).get("action", actions[a]))]
                                 for a in self.agents]
            idx = {a: i for i, a in enumerate(self.agents)}
            pairs = set()
            for a in self.agents:
                for b in infos.get(a, {}).get("merged_with", []):
                    pairs.add(tuple(sorted((idx[a], idx[b]))))
            self.merge_pairs = sorted(pairs)
            self.done = all(terms.get(a, False) or truncs.get(a, False) for a in self.agents)
            if self.done:
                self.playing = False
            h = self.history
            h["step"].append(float(self.env.step_count))
            h["team"].append(float(self.env.team_coverage))
            h["d_shared"].append(float(self.env.d_shared))
            for a in self.agents:
                h[a].append(float(infos.get(a, {}).get("coverage", self._coverage(a))))
            poses = self._poses_now()
            if poses is not None and self.pose_trails is not None:
                for a, p in poses.items():
                    self.pose_trails[a].extend(p)
            if self.recorder is not None:
                self.recorder.log_step(self.env, actions, rewards, infos, terminations=terms,
                                       truncations=truncs, observations=obs)
            self.step_version += 1
            return True

    def reset(self) -> None:
        """Replay: same arena, same starts, policy reseeded."""
        with self.lock:
            # A fresh policy object: its RNG restarts, so the episode replays exactly.
            self._replay(make_policy(self.policy_spec, self.config, self.seed))

    def _replay(self, policy: Any) -> None:
        """Restart the episode on the same arena and starts with a freshly loaded `policy`."""
        with self.lock:
            self.forced.clear()
            self.playing = False
            self.policy = policy
            env = self._make_env()
            opts: dict[str, Any] = {"starts": list(self.starts)}
            if self.world == WORLD_GRID:
                opts["arena"] = self.env.arena.copy()
            self._reset_env(env, opts)

    def new_random_arena(self, seed: int | None = None) -> None:
        """Arena and starts drawn from `seed` (default: current seed + 1)."""
        with self.lock:
            if self.world != WORLD_GRID:
                raise UserError("the TurtleBot3 world has fixed boxes: edit them, or switch World to grid")
            self.seed = self.seed + 1 if seed is None else int(seed)
            self.playing = False
            self.forced.clear()
            self.policy = make_policy(self.policy_spec, self.config, self.seed)
            self._reset_env(self._make_env(), options={})
            self.starts = [tuple(map(int, self.env.positions[a])) for a in self.agents]

    def set_policy(self, spec: str) -> None:
        """Switch policy mid-episode; a trained policy brings its study case (the episode then
        restarts on the same layout, since the rewards change)."""
        with self.lock:
            policy = make_policy(spec, self.config, self.seed)
            self.policy, self.policy_spec = policy, spec
            case = getattr(policy, "study_case", None)
            if case is not None and case != self.config.study_case:
                self.config = dataclasses.replace(self.config, study_case=int(case))
                self._replay(policy)  # just loaded, its RNG at the start: no second load
            elif policy is not None:
                policy.reset()

    def set_study_case(self, case: int) -> None:
        if int(case) not in (1, 2, 3, 4):
            raise UserError(f"unknown study case {case}: use 1, 2, 3 or 4")
        with self.lock:
            self.config = dataclasses.replace(self.config, study_case=int(case))
            self.reset()  # rebuilds the policy for the new config

    def set_world(self, world: str) -> None:
        if world not in (WORLD_GRID, WORLD_TURTLEBOT):
            raise UserError(f"unknown world {world!r}: use grid or turtlebot")
        with self.lock:
            if world == self.world:
                return
            old = self.world
            self.world = world
            try:
                if world == WORLD_TURTLEBOT and self.world_data is None:
                    from explore_viz.robots import load_world

                    self.world_data = load_world("paper")
                self._reset_env(self._make_env(), options={})
            except ImportError as err:
                self.world = old
                raise UserError(f"the TurtleBot3 simulation is not available: {err}") from err
            self.starts = [tuple(map(int, self.env.positions[a])) for a in self.agents]

    def set_playing(self, playing: bool) -> None:
        with self.lock:
            self.playing = bool(playing) and not self.done

    def set_speed(self, steps_per_s: float) -> None:
        with self.lock:
            self.speed = float(min(max(steps_per_s, 0.5), 240.0))

    # ----- communication overrides -----
    def force_comm(self, agent: str) -> None:
        with self.lock:
            self._check_agent(agent)
            self.forced.add(agent)

    def all_communicate_now(self) -> bool:
        """Every agent takes comm in one immediate step."""
        with self.lock:
            self.forced.update(self.agents)
            return self.step()

    def set_always_comm(self, on: bool) -> None:
        with self.lock:
            self.always_comm = bool(on)

    def set_manual_action(self, agent: str, action: int) -> None:
        with self.lock:
            self._check_agent(agent)
            if not 0 <= int(action) < N_ACTIONS:
                raise UserError(f"action {action} is not in 0..{N_ACTIONS - 1}")
            self.manual_actions[agent] = int(action)

    def _check_agent(self, agent: str) -> None:
        if agent not in self.agents:
            raise UserError(f"unknown agent {agent!r}")

    # ----- editing -----
    def brush_cells(self, y: int, x: int, brush: int = 1) -> list[tuple[int, int]]:
        n = self.config.grid_size
        lo = -((brush - 1) // 2)
        return [(y + dy, x + dx) for dy in range(lo, lo + brush) for dx in range(lo, lo + brush)
                if 0 <= y + dy < n and 0 <= x + dx < n]

    def toggle_cell(self, y: int, x: int, brush: int = 1) -> int:
        """Flip cell (y, x) (and the brush square around it) to the opposite of (y, x).

        Returns the new value. Refused (EditRefused, nothing changed) when it would put an
        obstacle on a start or split free space.
        """
        with self.lock:
            if self.world != WORLD_GRID:
                raise EditRefused("cells are edited in the grid world; move boxes in TurtleBot3 mode")
            n = self.config.grid_size
            if not (0 <= y < n and 0 <= x < n):
                raise EditRefused(f"cell ({y}, {x}) is outside the {n}x{n} arena")
            grid = self.env.arena.copy()
            value = 1 - int(grid[y, x])
            for cy, cx in self.brush_cells(y, x, max(1, int(brush))):
                grid[cy, cx] = value
            self._apply_layout(grid, list(self.starts))
            return value

    def set_start(self, agent: str, y: int, x: int) -> None:
        with self.lock:
            self._check_agent(agent)
            starts = list(self.starts)
            starts[self.agents.index(agent)] = (int(y), int(x))
            self._apply_layout(None, starts)

    # ----- TurtleBot3 world: box edits -----
    def _boxes(self) -> list[Any]:
        if self.world != WORLD_TURTLEBOT:
            raise EditRefused("boxes exist in the TurtleBot3 world; edit cells in the grid world")
        return list(self.world_data.boxes)

    def _with_boxes(self, boxes: list[Any]) -> None:
        self._apply_layout(None, list(self.starts), dataclasses.replace(self.world_data, boxes=boxes))

    def set_box(self, index: int, x: float | None, y: float | None, yaw: float | None = None,
                w: float | None = None, h: float | None = None) -> None:
        """Move / rotate / resize box `index` (metres, radians); refused if the world breaks."""
        with self.lock:
            boxes = self._boxes()
            if not 0 <= index < len(boxes):
                raise EditRefused(f"there is no box {index} (the world has {len(boxes)})")
            b = boxes[index]
            boxes[index] = dataclasses.replace(b, x=b.x if x is None else float(x), y=b.y if y is None else float(y),
                                               yaw=b.yaw if yaw is None else float(yaw),
                                               w=b.w if w is None else float(w), h=b.h if h is None else float(h))
            self._with_boxes(boxes)

    def add_box(self, x: float, y: float, w: float = 1.0, h: float = 1.0, yaw: float = 0.0) -> int:
        from explore_viz.robots import Box

        with self.lock:
            boxes = self._boxes()
            boxes.append(Box(float(x), float(y), float(w), float(h), float(yaw)))
            self._with_boxes(boxes)
            return len(boxes) - 1

    def delete_box(self, index: int) -> None:
        with self.lock:
            boxes = self._boxes()
            if not 0 <= index < len(boxes):
                raise EditRefused(f"there is no box {index} (the world has {len(boxes)})")
            del boxes[index]
            self._with_boxes(boxes)

    def load_arena_file(self, path: str | os.PathLike) -> None:
        with self.lock:
            if self.world == WORLD_TURTLEBOT:
                self._load_world_file(path)
                return
            try:
                arena = load_arena(path)
            except ValueError as err:  # one line naming the file and the problem
                raise UserError(str(err)) from err
            grid = np.asarray(arena.grid, dtype=np.uint8)
            if grid.shape != (self.config.grid_size,) * 2:
                raise UserError(f"arena {path} is {grid.shape[0]}x{grid.shape[1]}, "
                                f"the app runs {self.config.grid_size}x{self.config.grid_size}")
            starts = [tuple(map(int, s)) for s in arena.starts] if arena.starts else None
            if starts is not None and len(starts) != len(self.agents):
                raise UserError(f"arena {path} has {len(starts)} starts for {len(self.agents)} agents")
            if starts is None:
                starts = self._seeded_starts(grid)
            self._apply_layout(grid, starts)

    def _load_world_file(self, path: str | os.PathLike) -> None:
        from explore_viz.robots import load_world

        world = load_world(path)  # UserError naming the problem
        starts = world.start_cells(1) if 1 in world.setups else list(self.starts)
        self._apply_layout(None, starts, world)

    def load_arena_bytes(self, name: str, content: bytes) -> None:
        """Load an uploaded arena JSON (via a temp file: load_arena takes a path)."""
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / (Path(name).name or "arena.json")
            p.write_bytes(content)
            self.load_arena_file(p)

    def _seeded_starts(self, grid: np.ndarray) -> list[tuple[int, int]]:
        rng = np.random.default_rng(self.seed)
        free = np.argwhere(grid == 0)
        if len(free) < len(self.agents):
            raise EditRefused("not enough free cells for every agent")
        pick = rng.choice(len(free), size=len(self.agents), replace=False)
        return [tuple(map(int, free[i])) for i in pick]

    def save_arena_file(self, path: str | os.PathLike, name: str | None = None) -> Path:
        """Grid world: arena JSON with the starts. TurtleBot3 world: world JSON (boxes)."""
        with self.lock:
            p = Path(path)
            if not p.parent.is_dir():
                raise UserError(f"cannot save arena: folder {p.parent} does not exist")
            if self.world == WORLD_TURTLEBOT:
                from explore_viz.robots import save_world

                save_world(dataclasses.replace(self.world_data, name=name or p.stem), p)  # atomic
                return p
            arena = Arena(name=name or p.stem, grid=self.env.arena.copy(),
                          cell_size=self.config.cell_size, starts=[list(s) for s in self.starts])
            try:
                save_arena(arena, p)  # env's save_arena is atomic (temp file + os.replace)
            except ValueError as err:
                raise UserError(str(err)) from err
            return p

    def arena_json_bytes(self) -> bytes:
        with tempfile.TemporaryDirectory() as tmp:
            p = self.save_arena_file(Path(tmp) / "arena.json", name=f"explore-viz-seed{self.seed}")
            return p.read_bytes()

    # ----- recording -----
    def start_recording(self, path: str | None = None) -> None:
        """Log every following step to rerun: into `path` (.rrd) or, without one, in memory.

        The episode so far is not replayed: the recording starts at the current state.
        """
        from explore_viz.record import Recorder

        with self.lock:
            if self.recorder is not None:
                return
            rec = Recorder(path, app_id="explore-viz")  # bad path: UserError before anything
            rec.log_reset(self.env)
            self.recorder, self.record_path, self.last_recorder = rec, path, rec

    def stop_recording(self) -> None:
        """Finish the recording (file footer written); it stays exportable."""
        with self.lock:
            if self.recorder is not None:
                self.recorder.close()
                self.recorder = None

    def recording_bytes(self) -> bytes:
        """The current (or last finished) recording as .rrd bytes for a download."""
        with self.lock:
            rec = self.recorder or self.last_recorder
            if rec is None:
                raise UserError("nothing recorded yet: switch Record on first")
            data = rec.drain_bytes()
            if not data:
                raise UserError("the recording is still empty")
            return data

    def close(self) -> None:
        with self.lock:
            self.playing = False
            self.stop_recording()

    # ----- reading -----
    def snapshot(self) -> Snapshot:
        with self.lock:
            env = self.env
            maps = np.stack([np.stack([env.agent_specific_map(a), env.collaborative_map(a),
                                       env.transmission_map(a)]) for a in self.agents]).astype(np.uint8)
            links = np.asarray(env.links, dtype=bool)
            cov = np.array([self.history[a][-1] for a in self.agents])
            poses = getattr(env, "robot_poses", None)
            return Snapshot(
                world=self.world, n=self.config.grid_size, cell_size=self.config.cell_size,
                agents=list(self.agents), step=int(env.step_count), done=self.done,
                arena=np.asarray(env.arena, dtype=np.uint8).copy(),
                arena_version=self.arena_version, step_version=self.step_version,
                positions=np.array([env.positions[a] for a in self.agents], dtype=int),
                starts=list(self.starts), maps=maps, links=links,
                networks=np.asarray(network_ids(links)), merge_pairs=list(self.merge_pairs),
                trajectories=[np.array(env.trajectories[a], dtype=int).reshape(-1, 2) for a in self.agents],
                coverage=cov, team_coverage=float(env.team_coverage),
                jaccard=float(metrics.mean_jaccard(maps[:, 0])), d_shared=int(env.d_shared),
                rewards=self.rewards.copy(), returns=self.returns.copy(),
                last_actions=list(self.last_actions),
                history={k: np.asarray(v, dtype=np.float64) for k, v in self.history.items()},
                playing=self.playing, speed=self.speed, policy=self.policy_spec,
                study_case=int(self.config.study_case), seed=self.seed,
                always_comm=self.always_comm, forced=sorted(self.forced), edits=self.edits,
                detection_pad=int(self.config.detection_pad), comm_pad=int(self.config.comm_pad),
                robot_poses=dict(poses) if poses is not None else None,
                pose_trails=None if self.pose_trails is None else
                [np.asarray(self.pose_trails[a], dtype=np.float64) for a in self.agents],
                boxes=[] if self.world != WORLD_TURTLEBOT else
                [(b.x, b.y, b.w, b.h, b.yaw) for b in self.world_data.boxes],
                scans=None if getattr(env, "scans", None) is None else
                np.stack([np.asarray(env.scans[a], dtype=np.float32) for a in self.agents]),
            )
