"""What the writer knows about an episode: its description (sent by the recording process),
the state it keeps across blocks to log only what changed, and the per-episode constants."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from explore_viz.record import style


@dataclass
class EpisodeMeta:
    """What the writer needs to start an episode (sent to the writer process: plain data)."""

    agents: list[str]
    n: int
    cell_size: float
    t0: int  # the episode's first logged step
    has_sim_time: bool
    has_scans: bool
    has_poses: bool
    arena: np.ndarray
    sim_time: float
    detection_pad: int
    comm_pad: int
    seed_trail: list[np.ndarray] | None  # path before the recording started (scene points)
    lossy: bool = False  # EnvConfig.comm_loss > 0: failed links are logged
    latency: int = 0  # EnvConfig.comm_latency: messages in flight and their landings are logged
    has_estimate: bool = False  # robots that localize themselves: their estimates and pose errors are logged


@dataclass
class Episode:
    """Per-episode state the writer keeps across blocks to log only what changed."""

    meta: EpisodeMeta
    maps: np.ndarray | None = None  # words of the last captured maps [N*3, W]
    pos: np.ndarray | None = None  # last logged scene positions
    links: np.ndarray | None = None
    net: np.ndarray | None = None
    merging: bool = False
    jaccard: float = 0.0
    # trajectories: trail[k, :trail_len[k]] are agent k's scene points (a new one per move);
    # recent rows show trail[k, frozen[k]:]; the frozen entity holds trail[k, :frozen[k] + 1].
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2), np.float32))
    trail_len: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    frozen: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    seed_trail: list[np.ndarray] | None = None
    collisions: int = 0
    merges: int = 0
    failed: np.ndarray | None = None  # last logged failed links
    links_lost: int = 0  # failed links so far this episode
    sent: dict[int, np.ndarray] = field(default_factory=dict)  # env step -> merged[k, j] of messages in flight


@functools.lru_cache(maxsize=1)
def map_context() -> rr.AnnotationContext:
    return rr.AnnotationContext(list(style.MAP_CLASSES))


@functools.lru_cache(maxsize=1)
def transmission_context() -> rr.AnnotationContext:
    return rr.AnnotationContext(list(style.TRANSMISSION_CLASSES))


@functools.lru_cache(maxsize=8)
def episode_constants(agents: tuple[str, ...], n: int, dpad: int, cpad: int, scans: bool, poses: bool,
                      lossy: bool = False, latency: int = 0, estimate: bool = False) -> list[tuple[str, Any]]:
    """(path, archetype) pairs logged at every episode start; built once per episode shape."""
    n_agents = len(agents)
    colors = style.agent_colors(n_agents)
    fmt = rr.components.ImageFormat(width=n, height=n, channel_datatype="U8")
    out: list[tuple[str, Any]] = []
    for a in agents:
        for kind in style.MAP_KINDS:
            out.append((f"/agents/{a}/{kind}", rr.SegmentationImage.from_fields(format=fmt, draw_order=0.0)))
    out += [
        ("/arena/agents", rr.Points2D.from_fields(colors=colors, radii=0.45, labels=list(agents), show_labels=False,
                                                  draw_order=style.DRAW_AGENTS)),
        ("/arena/detection", rr.Boxes2D.from_fields(half_sizes=np.full((n_agents, 2), dpad + 0.5, np.float32),
                                                    colors=style.agent_colors(n_agents, 220), radii=0.08,
                                                    draw_order=style.DRAW_DETECTION)),
        ("/arena/comm_range", rr.Boxes2D.from_fields(half_sizes=np.full((n_agents, 2), cpad + 0.5, np.float32),
                                                     colors=style.agent_colors(n_agents, 110), radii=0.05,
                                                     draw_order=style.DRAW_COMM)),
        ("/arena/trajectories/frozen", rr.LineStrips2D.from_fields(colors=style.agent_colors(n_agents, 200), radii=0.1,
                                                                   draw_order=style.DRAW_TRAJECTORY)),
        ("/arena/trajectories/recent", rr.LineStrips2D.from_fields(colors=style.agent_colors(n_agents, 200), radii=0.1,
                                                                   draw_order=style.DRAW_TRAJECTORY)),
        ("/arena/links", rr.LineStrips2D.from_fields(radii=0.12, draw_order=style.DRAW_LINKS)),
        ("/arena/merges", rr.LineStrips2D.from_fields(radii=0.3, colors=[style.MERGE_COLOR], draw_order=style.DRAW_MERGES)),
        ("/metrics/coverage", rr.SeriesLines(names=list(agents), colors=colors)),
        ("/metrics/reward", rr.SeriesLines(names=list(agents), colors=colors)),
        ("/metrics/team_coverage", rr.SeriesLines(names="team coverage", colors=(20, 20, 20))),
        ("/metrics/jaccard", rr.SeriesLines(names="J (mean pairwise Jaccard)", colors=(120, 60, 160))),
        ("/metrics/d_shared", rr.SeriesLines(names="D_shared (cells)", colors=(200, 120, 0))),
    ]
    if lossy:
        out += [("/arena/failed_links", rr.LineStrips2D.from_fields(radii=0.12, colors=[style.FAILED_LINK_COLOR],
                                                                    draw_order=style.DRAW_FAILED_LINKS)),
                ("/metrics/messages_lost", rr.SeriesLines(names="links failed this step",
                                                          colors=style.FAILED_LINK_COLOR))]
    if latency > 0:
        out.append(("/metrics/messages_in_flight", rr.SeriesLines(names="messages in flight", colors=(60, 140, 90))))
    if scans:
        out += [(f"/arena/scans/{a}", rr.Points2D.from_fields(colors=colors[k], radii=0.12, draw_order=style.DRAW_SCANS))
                for k, a in enumerate(agents)]
    if poses:
        out.append(("/arena/robots", rr.Arrows2D.from_fields(colors=colors, radii=0.12, draw_order=style.DRAW_AGENTS)))
    if estimate:  # where each robot believes it is (a ghost arrow) and the line to where it is
        out += [("/arena/robots_estimated", rr.Arrows2D.from_fields(colors=style.agent_colors(n_agents, 110), radii=0.1,
                                                                    draw_order=style.DRAW_AGENTS)),
                ("/arena/pose_error", rr.LineStrips2D.from_fields(radii=0.06, colors=[(40, 40, 40)],
                                                                  draw_order=style.DRAW_AGENTS)),
                ("/metrics/pose_error", rr.SeriesLines(names=[f"{a} (m)" for a in agents], colors=colors))]
    return out
