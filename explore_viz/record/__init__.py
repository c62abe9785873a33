"""Rerun recordings of exploration runs (``.rrd``, opened in the stock rerun viewer).

Usage::

    from explore_viz.record import Recorder
    rec = Recorder("run.rrd")          # None -> in memory (rec.drain_bytes() for a download)
    obs, infos = env.reset(seed=0); rec.log_reset(env, infos)
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(actions)
        rec.log_step(env, actions, rewards, infos, terminations=terms, truncations=truncs)
    rec.close()

Timelines
---------
``step``      sequence; the env's ``step_count`` (0 = state after reset). A recording holding several
              episodes continues the count: episode e starts one after the last step of e-1.
``sim_time``  duration (s), only for envs with ``sim_time`` (TurtleBot3 world).
(``log_time`` is switched off.)

Coordinates
-----------
Maps are logged flipped (``np.flipud``) so +y is up on screen. The 2-D scene unit is one cell:
cell (y, x) has its centre at (u, v) = (x + 0.5, n − y − 0.5) and covers [x, x+1] × [n−y−1, n−y].
World metres (TurtleBot3): u = x / l, v = n − y / l (l = cell size). Decode a logged map with
``np.flipud(buffer.reshape(n, n))`` to get the env's ``[y, x]`` array back.

Entity paths
------------
=====================================  ===================  ============================================
path                                   archetype            logged
=====================================  ===================  ============================================
/arena                                 AnnotationContext    static: 0 free, 1 occupied, 2 unknown
/agents                                AnnotationContext    static: same classes, for the agents' maps
/arena/ground_truth                    SegmentationImage    once per episode (its first step)
/arena/agents                          Points2D             when an agent moved; label = agent name
/arena/detection                       Boxes2D              detection squares (centres when moved)
/arena/comm_range                      Boxes2D              communication squares (centres when moved)
/arena/trajectories/recent             LineStrips2D         every step: path since the frozen point
/arena/trajectories/frozen             LineStrips2D         every 32 moves: the path up to then
/arena/links                           LineStrips2D         direct links, coloured by network (the
                                                            colour of the network's lowest agent)
/arena/merges                          LineStrips2D         gold, thick: pairs that exchanged maps
                                                            this step (empty row after the last one)
/arena/scans/<agent>                   Points2D             laser hit points (TurtleBot3 world)
/arena/robots                          Arrows2D             robot headings (TurtleBot3 world)
/agents/<agent>/specific               SegmentationImage    agent-specific map, when it changed
/agents/<agent>/collaborative          SegmentationImage    collaborative map, when it changed
/agents/<agent>/transmission           SegmentationImage    transmission map, when it changed; its own
                                                            static AnnotationContext: 0 outside comm
                                                            square, 1 inside, 2 linked agent, 3 own
                                                            cell, 4 failed link
/metrics/coverage                      Scalars [N]          per-agent coverage (series = agents)
/metrics/team_coverage                 Scalars              best collaborative coverage
/metrics/jaccard                       Scalars              J, mean pairwise Jaccard (specific maps)
/metrics/d_shared                      Scalars              D_shared (cells gained through merges)
/metrics/reward                        Scalars [N]          per-agent reward of the step
/events                                TextLog              episode start; merges with cells gained
                                                            (INFO); collisions (WARN); episode end
                                                            with its metrics (INFO); with comm_loss:
                                                            each failed link (WARN); with comm_latency:
                                                            each landed message with its cells (INFO)
/arena/failed_links                    LineStrips2D         comm_loss > 0 only: links in range that
                                                            failed this step
/metrics/messages_lost                 Scalars              comm_loss > 0 only: links failed this step
/metrics/messages_in_flight            Scalars              comm_latency > 0 only: messages not landed
=====================================  ===================  ============================================

Every row is written at the step its value changed; rerun's latest-at query shows the state at
any step. Per-episode constants (colours, radii, square sizes, image formats, series names) sit
at the episode's first step. The default blueprint (``build_blueprint``, embedded in the file)
lays out the arena, the time series, the event log and a row of per-agent map tabs
(collaborative / specific / transmission) on the ``step`` timeline.

Streaming: ``log_step`` copies the step's state (maps, positions, links when they can fail; the
env's infos and rewards by reference) into a buffer; every ``flush_steps`` (256) steps or
``flush_seconds`` (1 s), for a slow run once 64 steps took 20 ms (``recorder.EAGER_ROWS``), and
at ``flush()`` / ``close()`` / ``drain_bytes()`` / the next ``log_reset``, the buffered steps
go to the writer, which turns them into rows (one ``rr.send_columns`` call per entity) and
streams them to the file. File recordings run the writer in a process of its own (``python -m
explore_viz.record.worker``, in a session of its own, fed through shared memory;
``Recorder(..., background=False)`` keeps it in-process; memory recordings always are). A crash
of the recording process loses at most the steps since the last hand-off: the writer then
finishes the file itself. ``close()`` (also run at interpreter exit and on SIGTERM / SIGHUP)
writes the footer (``rerun rrd verify``).
Reading back: ``explore_viz.record.readback.read_recording(path)`` (rerun's ``RrdReader``).
"""

from explore_viz.record.blueprint import build_blueprint
from explore_viz.record._files import check_writable, merge_rrd
from explore_viz.record.recorder import APP_ID, Recorder

__all__ = ["APP_ID", "RecordArgs", "Recorder", "build_blueprint", "check_writable", "merge_rrd",
           "run_record"]


def __getattr__(name: str):  # the CLI pulls in the env/policies only when asked for
    if name in ("RecordArgs", "run_record"):
        from explore_viz.record import cli

        return getattr(cli, name)
    raise AttributeError(name)
