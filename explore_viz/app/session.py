"""The live session behind `explore-viz serve`, without any viser code.

One `Session` owns the environment, the policy, the edited arena and the per-step history.
Every public method takes `self.lock`, so the simulation thread and the GUI request threads
can call it concurrently. The view reads a `Snapshot` (copied arrays) and never touches the env.
Edits are computed by `layout` and applied by `session_edit`, files read by `arena_files`, the
recording kept by `recording`, compare / fork by `runs`.

Design decisions (where the issue is silent):
- An arena or start edit restarts the episode at step 0 with the edited arena: maps learned
  on the old arena would contradict the new one.
- The seed picks the random arena (seed N -> arena N) and seeds the policy; "New random arena"
  moves to seed + 1. Reset replays the same arena and starts.
- The app's episodes run up to 1000 steps (the paper's evaluation length), not the training 200.
- A bad setting (seed, speed, case, world) is refused with a UserError before anything changes.
- Compare / fork: `runs[0]` is the single run of before; runs 1..3 step in lockstep with it on
  the same arena, starts, seed and study case (run 0's). Reset and edits restart every run at
  step 0 with its own policy (a fork then replays from the start). A finished run waits.
  Force comm acts on the selected run ("maps of run"); All communicate and Always communicate
  on every run; manual actions drive every run whose policy is manual.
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
from explore_viz.app.runs import Run, RunsControl, run_name
from explore_viz.app.session_edit import LayoutEditing
from explore_viz.app.session_team import TeamControl
from explore_viz.app.settings import APP_BASE_STEPS, app_max_steps, checked_seed, checked_speed
from explore_viz.app.snapshot import WORLD_GRID, WORLD_TURTLEBOT, Snapshot, env_fields
from explore_viz.app.worlds import parse_world_choice, world_choice
from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.env.config import check_study_case
from explore_viz.env.grid import COMM, N_ACTIONS, STAY
from explore_viz.env.interface import ExplorationWorld
from explore_viz.errors import UserError
from explore_viz.learn.env_resolution import running_note

APP_MAX_STEPS = APP_BASE_STEPS  # at the paper's configuration (settings.app_max_steps: more per agent area)


class Session(LayoutEditing, RunsControl, TeamControl):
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
        if study_case is not None:
            check_study_case(study_case)
        ranges = {k: v for k, v in (("comm_range", comm_range), ("detection_range", detection_range)) if v is not None}
        try:  # any size EnvConfig takes (the Settings folder and serve's flags keep to settings' ranges)
            self.config = EnvConfig(grid_size=grid_size, n_agents=n_agents, study_case=study_case or 4,
                                    max_steps=app_max_steps(grid_size, n_agents), **ranges)
        except ValueError as err:
            raise UserError(str(err)) from err
        self.agents = list(self.config.agent_names)
        self.world, self.world_name = parse_world_choice(world)  # kind, and the shipped world chosen
        self.playing = False
        self.speed = 10.0
        self.always_comm = False
        self.selected = 0  # the run whose agents the per-agent panels show
        self.manual_actions: dict[str, int] = {a: STAY for a in self.agents}
        self.edits = 0
        self.arena_version = 0
        self.step_version = 0
        self.episodes = 0  # episodes started (every restart: reset, edit, knob, Settings)
        self.recording = SessionRecording()
        spec = policy or default_policy(self.config)
        first = make_policy(spec, self.config, self.seed)
        from explore_viz.learn.policy import run_study_case

        self.config = dataclasses.replace(self.config, study_case=run_study_case(study_case, first))
        self.world_data: Any = None  # TurtleBot3 world (boxes) in turtlebot mode
        if self.world == WORLD_TURTLEBOT:
            self.world_data = arena_files.read_world(self.world_name)
        env = self.make_env()
        self.runs: list[Run] = [Run(run_name(spec, []), spec, first, env, {}, Episode(env, self.agents))]
        self.reset_env(env, options={})
        self.starts = self.env_starts()

    # ----- run 0, the single run of a plain session -----
    @property
    def env(self) -> ExplorationWorld:
        return self.runs[0].env

    @property
    def obs(self) -> dict:
        return self.runs[0].obs

    @property
    def episode(self) -> Episode:
        return self.runs[0].episode

    @property
    def policy(self) -> Any:
        return self.runs[0].policy

    @policy.setter
    def policy(self, policy: Any) -> None:
        self.runs[0].policy = policy

    @property
    def policy_spec(self) -> str:
        return self.runs[0].policy_spec

    @property
    def forced(self) -> set[str]:
        """Agents of the selected run that take comm at the next step."""
        return self.runs[min(self.selected, len(self.runs) - 1)].forced

    @property
    def recorder(self) -> Any:
        """The live Recorder, or None when not recording."""
        return self.recording.recorder

    # ----- internals (caller holds the lock) -----
    def make_env(self) -> ExplorationWorld:
        return self.env_for(self.world_data)

    def env_for(self, world_data: Any) -> ExplorationWorld:
        if self.world == WORLD_TURTLEBOT:
            from explore_viz.robots import TurtleBotEnv

            return TurtleBotEnv(world_data, self.config, setup=1, seed=self.seed)
        return ExplorationEnv(self.config)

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
        self.runs = [Run(r0.name, r0.policy_spec, r0.policy, env, obs, Episode(env, self.agents)), *others]
        for r in self.runs:
            if r.policy is not None:
                r.policy.reset()
        self.recording.log_reset(env, infos, self.runs)
        self.episodes += 1
        self.arena_version += 1
        self.step_version += 1

    @property
    def done(self) -> bool:
        """Every run has finished."""
        return all(r.episode.done for r in self.runs)

    def _actions(self, run: Run) -> dict[str, int]:
        if run.policy is None:
            actions = dict(self.manual_actions)
        else:
            obs = {a: run.obs[a] for a in self.agents if a in run.obs}
            actions = {a: int(v) for a, v in run.policy.act(obs).items()}
        for a in self.agents:
            if self.always_comm or a in run.forced:
                actions[a] = int(COMM)
        return actions

    # ----- stepping -----
    def step(self) -> bool:
        """One env step with the current policy and overrides; False when the episode is over."""
        with self.lock:
            if self.done:
                self.playing = False
                return False
            # A finished run waits for the others. Every policy acts first: one that fails (a user's
            # code) leaves every run where it was.
            joint = [(run, self._actions(run)) for run in self.runs if not run.episode.done]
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

    def set_policy(self, spec: str) -> None:
        """Switch policy mid-episode; a trained policy brings its study case (the episode then
        restarts on the same layout, since the rewards change)."""
        with self.lock:
            policy = make_policy(spec, self.config, self.seed)
            r0 = self.runs[0]
            r0.policy, r0.policy_spec = policy, spec
            if len(self.runs) == 1:
                r0.name = run_name(spec, [])
            case = getattr(policy, "study_case", None)
            if case is not None and case != self.config.study_case:
                self.config = dataclasses.replace(self.config, study_case=int(case))
                self.replay(policy)  # just loaded, its RNG at the start: no second load
            elif policy is not None:
                policy.reset()

    def reload_policy(self, spec: str) -> None:
        """Run 0 takes policy `spec` afresh (a watched training run's new checkpoint) and every
        run restarts on the same arena and starts, still playing if it was. A policy that cannot
        load changes nothing."""
        with self.lock:
            playing = self.playing
            policy = make_policy(spec, self.config, self.seed)
            r0 = self.runs[0]
            r0.policy_spec = spec
            if len(self.runs) == 1:
                r0.name = run_name(spec, [])
            case = getattr(policy, "study_case", None)
            if case is not None and case != self.config.study_case:
                self.config = dataclasses.replace(self.config, study_case=int(case))
            self.replay(policy, fresh_policies=True)
            self.playing = playing

    def set_study_case(self, case: Any) -> None:
        case = check_study_case(case)
        with self.lock:
            self.config = dataclasses.replace(self.config, study_case=case)
            self.reset()  # rebuilds the policy for the new config

    def set_comm(self, loss: Any = None, latency: Any = None, bandwidth: Any = None) -> None:
        """Change the communication knobs (None: keep) and restart the episode on the same arena
        and starts; a bad value is refused (UserError) and nothing changes."""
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

    # ----- communication overrides -----
    def force_comm(self, agent: str) -> None:
        with self.lock:
            self.check_agent(agent)
            self.forced.add(agent)

    def all_communicate_now(self) -> bool:
        """Every agent of every run takes comm in one immediate step."""
        with self.lock:
            for r in self.runs:
                r.forced.update(self.agents)
            return self.step()

    def set_always_comm(self, on: bool) -> None:
        with self.lock:
            self.always_comm = bool(on)

    def set_manual_action(self, agent: str, action: int) -> None:
        with self.lock:
            self.check_agent(agent)
            if not 0 <= int(action) < N_ACTIONS:
                raise UserError(f"action {action} is not in 0..{N_ACTIONS - 1}")
            self.manual_actions[agent] = int(action)

    def check_agent(self, agent: str) -> None:
        if agent not in self.agents:
            raise UserError(f"unknown agent {agent!r}")

    # ----- recording -----
    def start_recording(self, path: str | None = None) -> None:
        """Log every following step to rerun: into `path` (.rrd) or, without one, in memory.

        The episode so far is not replayed: the recording starts at the current state.
        """
        with self.lock:
            self.recording.start(self.runs, path)

    def stop_recording(self) -> None:
        """Finish the recording (file footer written); it stays exportable."""
        with self.lock:
            self.recording.stop()

    def recording_bytes(self) -> bytes:
        """The current (or last finished) recording as .rrd bytes for a download."""
        with self.lock:
            return self.recording.rrd_bytes()

    def close(self) -> None:
        with self.lock:
            self.playing = False
            self.recording.stop()

    # ----- reading -----
    def snapshot(self) -> Snapshot:
        """Run 0's state and, in `others`, every other run's."""
        with self.lock:
            first = self._run_snapshot(self.runs[0])
            first.others = [self._run_snapshot(r) for r in self.runs[1:]]
            first.selected = min(self.selected, len(self.runs) - 1)
            first.done = self.done  # the session's: every run finished
            return first

    def _run_snapshot(self, run: Run) -> Snapshot:
        with self.lock:
            ep, rec = run.episode, self.recording
            return Snapshot(
                **env_fields(run.env, self.agents),
                world=self.world, world_choice=world_choice(self.world, self.world_name),
                n=self.config.grid_size, cell_size=self.config.cell_size,
                agents=list(self.agents), done=ep.done,
                arena_version=self.arena_version, step_version=self.step_version,
                starts=list(self.starts), merge_pairs=list(ep.merge_pairs),
                coverage=np.array([ep.history[a][-1] for a in self.agents]),
                rewards=ep.rewards.copy(), returns=ep.returns.copy(), last_actions=list(ep.last_actions),
                history={k: np.asarray(v, dtype=np.float64) for k, v in ep.history.items()},
                playing=self.playing, speed=self.speed, policy=run.policy_spec,
                study_case=int(self.config.study_case), seed=self.seed,
                always_comm=self.always_comm, forced=sorted(run.forced),
                manual_actions=[self.manual_actions[a] for a in self.agents], edits=self.edits,
                detection_pad=int(self.config.detection_pad), comm_pad=int(self.config.comm_pad),
                pose_trails=None if ep.pose_trails is None else
                [np.asarray(ep.pose_trails[a], dtype=np.float64) for a in self.agents],
                boxes=[] if self.world != WORLD_TURTLEBOT else
                [(b.x, b.y, b.w, b.h, b.yaw) for b in self.world_data.boxes],
                recording=rec.active, record_path=rec.path, recorded=rec.last is not None,
                run_name=run.name, comm_actions=ep.comm_actions, done_step=ep.done_step,
                lost_links=ep.lost_links, late_sent=ep.late_sent,
                trained_note=(running_note(getattr(run.policy, "meta", None), self.config)
                              if len(self.runs) > 1 else ""),  # compare: against the session's environment
            )
