"""The live session behind `explore-viz serve`, without any viser code.

One `Session` owns the configuration, the world and the life cycle of its runs; every public
method takes `self.lock` (the simulation thread and the GUI threads call it concurrently). The
view reads a `Snapshot` (copied arrays). Its parts, each holding its own state: `runs`
(runs.Runs: the runs, the selected one, compare / fork), `editor` (session_edit.LayoutEditor:
edits and arena files, applied by `apply_layout`), `steering` (steering.Steering: forced comm,
manual actions) and `recording` (recording.SessionRecording).

Design decisions (where the issue is silent):
- An edit restarts every run at step 0 with the edited arena (old maps would contradict it).
- The seed picks the random arena (seed N -> arena N) and seeds the policy; "New random arena"
  moves to seed + 1. Reset replays the same arena and starts.
- The app's episodes run up to 1000 steps (the paper's evaluation length), not the training 200.
- A bad setting (seed, speed, case, world) is refused with a UserError before anything changes.
"""

from __future__ import annotations

import copy
import dataclasses
import threading
from typing import Any

import numpy as np

import explore_viz.app.arena_files as arena_files
from explore_viz.app.episode import Episode
from explore_viz.app.policies import default_policy, make_policy
from explore_viz.app.recording import SessionRecording
from explore_viz.app.layout import EditRefused
from explore_viz.app.replies import Notice
from explore_viz.app.runs import Run, Runs, run_name
from explore_viz.app.session_edit import Layout, LayoutEditor, layout_options
from explore_viz.app.session_team import TeamSettings, first_config, team_config
from explore_viz.app.settings import APP_BASE_STEPS, checked_seed, checked_speed
from explore_viz.app.steering import Steering
from explore_viz.app.snapshot import WORLD_GRID, WORLD_TURTLEBOT, Snapshot, run_fields
from explore_viz.app.worlds import parse_world_choice, world_choice
from explore_viz.env import ExplorationEnv
from explore_viz.env.config import check_study_case
from explore_viz.env.interface import ExplorationWorld
from explore_viz.errors import UserError
from explore_viz.experiments.env_resolution import running_note

APP_MAX_STEPS = APP_BASE_STEPS  # at the paper's configuration (settings.app_max_steps: more per agent area)
EPISODE_OVER = "the episode is over: press Reset or New random arena"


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
        comm_range: float | None = None,
        detection_range: float | None = None,
    ) -> None:
        self.lock = threading.RLock()
        self.seed = checked_seed(seed)
        self.config = first_config(n_agents, grid_size, study_case, comm_range, detection_range)
        self.agents = list(self.config.agent_names)
        self.world, self.world_name = parse_world_choice(world)  # kind, and the shipped world chosen
        self.playing = False
        self.speed = 10.0
        self.edits = 0
        self.arena_version = 0
        self.step_version = 0
        self.episodes = 0  # episodes started (every restart: reset, edit, knob, Settings)
        spec = policy or default_policy(self.config)
        first = make_policy(spec, self.config, self.seed)
        from explore_viz.learn.policy import run_study_case

        self.config = dataclasses.replace(self.config, study_case=run_study_case(study_case, first))
        self.world_data: Any = None  # TurtleBot3 world (boxes) in turtlebot mode
        if self.world == WORLD_TURTLEBOT:
            self.world_data = arena_files.read_world(self.world_name)
        env = self.make_env()
        self.runs = Runs(Run(run_name(spec, []), spec, first, env, {}, Episode(env, self.agents)), self.lock,
                         lambda s: make_policy(s, self.config, self.seed), self.fork_env, self.replay, self.changed)
        self.recording = SessionRecording(self.lock, self.runs)
        self.steering = Steering(self.lock, self.runs, self.agents)
        self.reset_env(env, options={})
        self.starts = self.env_starts()
        self.editor = LayoutEditor(self.lock, self.layout, self.apply_layout)

    # ----- run 0, the single run of a plain session -----
    @property
    def env(self) -> ExplorationWorld:
        return self.runs[0].env

    @property
    def policy(self) -> Any:
        return self.runs[0].policy

    @policy.setter
    def policy(self, policy: Any) -> None:
        self.runs[0].policy = policy

    @property
    def policy_spec(self) -> str:
        return self.runs[0].policy_spec

    # ----- internals (caller holds the lock) -----
    def make_env(self) -> ExplorationWorld:
        return self.env_for(self.world_data)

    def env_for(self, world_data: Any) -> ExplorationWorld:
        if self.world == WORLD_TURTLEBOT:
            from explore_viz.robots import TurtleBotEnv

            return TurtleBotEnv(world_data, self.config, setup=1, seed=self.seed)
        return ExplorationEnv(self.config)

    def fork_env(self) -> ExplorationWorld:
        """A fresh env for a fork: forks copy the grid world's state."""
        if self.world != WORLD_GRID:
            raise UserError("forks copy the grid world's state; switch World to grid")
        return self.make_env()

    def changed(self, arena: bool) -> None:
        """What the view shows changed (`arena`: the scene's arenas too)."""
        self.step_version += 1
        self.arena_version += arena

    def env_starts(self) -> list[tuple[int, int]]:
        return [tuple(map(int, self.env.positions[a])) for a in self.agents]

    def reset_env(self, env: ExplorationWorld, options: dict, world_data: Any = None, fresh_policies: bool = False) -> None:
        """Run 0 restarts on `env`; every other run on a new env of `world_data` with the same
        options (arena, starts) and seed. Nothing is assigned unless every reset succeeds."""
        obs, infos = env.reset(seed=self.seed, options=options)
        others = []
        for r in self.runs[1:]:
            e = self.env_for(self.world_data if world_data is None else world_data)
            o, _ = e.reset(seed=self.seed, options=copy.deepcopy(options))
            policy = make_policy(r.policy_spec, self.config, self.seed) if fresh_policies else r.policy
            others.append(Run(r.name, r.policy_spec, policy, e, o, Episode(e, self.agents)))
        r0 = self.runs[0]
        self.runs.items = [Run(r0.name, r0.policy_spec, r0.policy, env, obs, Episode(env, self.agents)), *others]
        for r in self.runs:
            if r.policy is not None:
                r.policy.reset()
        self.recording.log_reset(env, infos, self.runs)
        self.episodes += 1
        self.arena_version += 1
        self.step_version += 1

    def layout(self) -> Layout:
        """What the editor edits (caller holds the lock)."""
        return Layout(self.world, self.env.arena, self.world_data, list(self.starts), list(self.agents), self.seed,
                      self.config.cell_size, self.config.grid_size)

    def apply_layout(self, arena: np.ndarray | None, starts: list[tuple[int, int]], world_data: Any = None) -> None:
        """Validate, then restart the episode on a fresh env; on any error nothing changes.

        Grid world: `arena` is the new grid (None: the current one). TurtleBot3 world:
        `world_data` the new boxes (rasterized and checked by robots.validate_world).
        """
        with self.lock:
            world_data = self.world_data if world_data is None else world_data
            try:
                options = layout_options(self.world, self.env.arena if arena is None else arena, world_data, starts,
                                         self.agents)
                self.reset_env(self.env_for(world_data), options, world_data)  # assigns nothing unless it resets
            except (ValueError, UserError) as err:
                raise EditRefused(str(err)) from err
            self.world_data = world_data
            self.starts = [tuple(map(int, s)) for s in starts]
            self.edits += 1

    @property
    def done(self) -> bool:
        """Every run has finished."""
        return all(r.episode.done for r in self.runs)

    # ----- stepping -----
    def step(self) -> bool:
        """One env step with the current policy and overrides; False when the episode is over."""
        with self.lock:
            if self.done:
                self.playing = False
                return False
            # A finished run waits for the others. Every policy acts first: one that fails (a user's
            # code) leaves every run where it was.
            joint = [(run, self.steering.actions(run)) for run in self.runs if not run.episode.done]
            for run, actions in joint:
                obs, rewards, terms, truncs, infos = run.env.step(actions)
                run.obs = obs
                run.forced.clear()
                run.episode.record(run.env, actions, rewards, terms, truncs, infos)
                self.recording.log_step(run.env, actions, rewards, infos, terms, truncs, obs, run)
            if self.done:
                self.playing = False
            self.step_version += 1
            return True

    def step_once(self) -> None:
        """Step: pause and take one step, or UserError when the episode is over."""
        with self.lock:
            self.playing = False
            if not self.step():
                raise UserError(EPISODE_OVER)

    def reset(self) -> None:
        """Replay: same arena, same starts, policy reseeded."""
        with self.lock:
            # Fresh policy objects: their RNGs restart, so the episode replays exactly.
            self.replay(make_policy(self.policy_spec, self.config, self.seed), fresh_policies=True)

    def replay(self, policy: Any, fresh_policies: bool = False) -> None:
        """Restart the episode on the same arena and starts with a freshly loaded `policy`."""
        with self.lock:
            self.playing = False
            self.policy = policy
            env = self.make_env()
            opts: dict[str, Any] = {"starts": list(self.starts)}
            if self.world == WORLD_GRID:
                opts["arena"] = self.env.arena.copy()
            self.reset_env(env, opts, fresh_policies=fresh_policies)

    def new_random_arena(self, seed: Any = None) -> None:
        """Arena and starts drawn from `seed` (default: current seed + 1); a bad seed changes nothing."""
        with self.lock:
            if self.world != WORLD_GRID:
                raise UserError("the TurtleBot3 world has fixed boxes: edit them, or switch World to grid")
            seed = checked_seed(self.seed + 1 if seed is None else seed)
            policy = make_policy(self.policy_spec, self.config, seed)
            self.seed, self.policy = seed, policy
            self.playing = False
            self.reset_env(self.make_env(), options={}, fresh_policies=True)
            self.starts = self.env_starts()

    def set_policy(self, spec: str) -> Notice | None:
        """Switch policy mid-episode; a trained policy brings its study case (the episode then
        restarts on the same layout, since the rewards change: the Notice says so)."""
        with self.lock:
            policy, case = self._take_policy(spec)
            self.policy = policy
            if case is not None:
                self.replay(policy)  # just loaded, its RNG at the start: no second load
                return Notice(f"Study case {case}", f"{spec} was trained under study case {case}: its rewards "
                              "are shown and the episode restarted. Pick another case to compare.")
            if policy is not None:
                policy.reset()
            return None

    def reload_policy(self, spec: str) -> None:
        """Run 0 takes policy `spec` afresh (a watched training run's new checkpoint) and every
        run restarts on the same arena and starts, still playing if it was. A policy that cannot
        load changes nothing."""
        with self.lock:
            playing = self.playing
            policy, _ = self._take_policy(spec)
            self.replay(policy, fresh_policies=True)
            self.playing = playing

    def _take_policy(self, spec: str) -> tuple[Any, int | None]:
        """Run 0's policy loaded from `spec` (it runs under that name from now on), and the study
        case it brings when that is another than the session's (the session takes it)."""
        policy = make_policy(spec, self.config, self.seed)
        r0 = self.runs[0]
        r0.policy_spec = spec
        if len(self.runs) == 1:
            r0.name = run_name(spec, [])
        case = getattr(policy, "study_case", None)
        if case is None or case == self.config.study_case:
            return policy, None
        self.config = dataclasses.replace(self.config, study_case=int(case))
        return policy, int(case)

    def set_study_case(self, case: Any) -> None:
        case = check_study_case(case)
        with self.lock:
            self.config = dataclasses.replace(self.config, study_case=case)
            self.reset()  # rebuilds the policy for the new config

    def set_comm(self, loss: Any = None, latency: Any = None, bandwidth: Any = None) -> None:
        """Change the communication knobs (None: keep) and restart the episode on the same arena
        and starts; a bad value is refused (UserError, EnvConfig's words) and nothing changes."""
        changes = {k: v for k, v in (("comm_loss", loss), ("comm_latency", latency),
                                     ("comm_bandwidth", bandwidth)) if v is not None}
        with self.lock:
            old = self.config
            try:
                self.config = dataclasses.replace(old, **changes)  # EnvConfig checks the ranges
                self.reset()
            except ValueError as err:
                self.config = old
                raise UserError(str(err)) from err

    def set_world(self, world: str) -> None:
        """Switch to a World dropdown entry: "grid", "turtlebot" (paper) or "turtlebot:NAME"."""
        kind, name = parse_world_choice(world)
        with self.lock:
            name = name or self.world_name  # the grid keeps the TurtleBot3 world last shown, edits too
            if (kind, name) == (self.world, self.world_name):
                return
            old = self.world, self.world_name, self.world_data
            self.world, self.world_name = kind, name
            try:
                if kind == WORLD_TURTLEBOT and (self.world_data is None or name != old[1]):
                    self.world_data = arena_files.read_world(name)
                self.reset_env(self.make_env(), options={})
            except ImportError as err:
                self.world, self.world_name, self.world_data = old
                raise UserError(f"the TurtleBot3 simulation is not available: {err}") from err
            except UserError as err:  # e.g. its world and the Settings' team or grid size differ
                self.world, self.world_name, self.world_data = old
                raise UserError(f"{err} (World {world!r} needs its own team and grid: change Settings first)") from err
            self.starts = self.env_starts()

    def set_playing(self, playing: bool) -> None:
        with self.lock:
            self.playing = bool(playing) and not self.done

    def set_speed(self, steps_per_s: Any) -> None:
        speed = checked_speed(steps_per_s)
        with self.lock:
            self.speed = speed

    def all_communicate_now(self) -> bool:
        """Every agent of every run takes comm in one immediate step (UserError when the episode
        is over)."""
        with self.lock:
            for r in self.runs:
                r.forced.update(self.agents)
            if not self.step():
                raise UserError(EPISODE_OVER)
            return True

    def set_team(self, team: TeamSettings) -> Notice | None:
        """Take `team`'s configuration and start a new episode on the seed's arena of that size
        (the configuration already running: nothing restarts). A Notice when it ended a recording."""
        with self.lock:
            if self.world != WORLD_GRID:
                raise UserError("agents, grid size and ranges apply to the grid world: switch World to grid")
            config = team_config(self.config, team)
            if config == self.config:
                return None
            policies = [make_policy(r.policy_spec, config, self.seed) for r in self.runs]  # says why not
            was_recording = self.recording.active
            if was_recording:
                self.recording.stop()  # a recording keeps one team and arena: it ends here, exportable
            old = (self.config, self.agents, self.steering.manual_actions, [r.policy for r in self.runs])
            self.config, self.agents = config, list(config.agent_names)
            self.steering.new_team(self.agents)
            for run, policy in zip(self.runs, policies):
                run.policy = policy
                run.forced.clear()
            try:
                self.playing = False
                self.reset_env(self.make_env(), options={})
            except (UserError, ValueError) as err:  # put everything back
                self.config, self.agents = old[:2]
                self.steering.new_team(self.agents, old[2])
                for run, policy in zip(self.runs, old[3]):
                    run.policy = policy
                raise UserError(str(err)) from err
            self.starts = self.env_starts()
            return None if not was_recording else Notice(
                "Recording stopped", "a recording keeps one team and arena: it ends here and can be exported; "
                "switch Record on for a new one")

    def close(self) -> None:
        with self.lock:
            self.playing = False
            self.recording.stop()

    def snapshot(self) -> Snapshot:
        """Run 0's state and, in `others`, every other run's."""
        with self.lock:
            first = self._run_snapshot(self.runs[0])
            first.others = [self._run_snapshot(r) for r in self.runs[1:]]
            first.selected = min(self.runs.selected, len(self.runs) - 1)
            first.done = self.done  # the session's: every run finished
            return first

    def _run_snapshot(self, run: Run) -> Snapshot:
        rec = self.recording
        return Snapshot(
            **run_fields(run, self.agents), config=self.config, agents=list(self.agents),
            world=self.world, world_choice=world_choice(self.world, self.world_name),
            arena_version=self.arena_version, step_version=self.step_version, starts=list(self.starts),
            playing=self.playing, speed=self.speed, seed=self.seed, edits=self.edits,
            always_comm=self.steering.always_comm,
            manual_actions=[self.steering.manual_actions[a] for a in self.agents],
            boxes=[] if self.world != WORLD_TURTLEBOT else [(b.x, b.y, b.w, b.h, b.yaw) for b in self.world_data.boxes],
            recording=rec.active, record_path=rec.path, recorded=rec.last is not None,
            trained_note=(running_note(getattr(run.policy, "meta", None), self.config)
                          if len(self.runs) > 1 else ""),  # compare: against the session's environment
        )
