"""The default rerun layout of a recording: arena, time series and event log on top, one tab set
per agent (collaborative / agent-specific / transmission map) in a row below."""

from __future__ import annotations

from typing import Sequence

import rerun.blueprint as rrb


def build_blueprint(agents: Sequence[str], grid_size: int, *, scans: bool = False,
                    comm: bool = False, prefix: str = "") -> rrb.Blueprint:
    """Default blueprint for a recording of ``agents`` on a ``grid_size``² arena; ``comm``: a
    "Messages" series view (messages lost / in flight) for a recording with comm constraints.

    All 2-D views share the scene frame of the flipped maps (cells, +y up on screen), so the
    agents' positions (``/arena/agents``) are overlaid on every per-agent map. ``prefix``: the
    entity prefix of the recording (``Recorder(entity_prefix=...)``), put before every path.
    """
    n = float(grid_size)
    bounds = rrb.VisualBounds2D(x_range=[0.0, n], y_range=[0.0, n])
    arena_contents = ["+ " + prefix + "/arena/**"]
    if not scans:
        arena_contents.append("- " + prefix + "/arena/scans/**")
    arena = rrb.Spatial2DView(name="Arena", origin=prefix or "/", contents=arena_contents, visual_bounds=bounds)

    def agent_view(agent: str, kind: str, title: str) -> rrb.Spatial2DView:
        return rrb.Spatial2DView(name=f"{agent} {title}", origin=prefix or "/",
                                 contents=[f"+ {prefix}/agents/{agent}/{kind}", f"+ {prefix}/arena/agents"],
                                 visual_bounds=bounds)

    per_agent = [
        rrb.Tabs(agent_view(a, "collaborative", "collaborative"), agent_view(a, "specific", "specific"),
                 agent_view(a, "transmission", "transmission"), name=a, active_tab=0)
        for a in agents
    ]
    series = rrb.Vertical(
        rrb.TimeSeriesView(name="Coverage", origin=prefix + "/metrics",
                           contents=["+ " + prefix + "/metrics/team_coverage", "+ " + prefix + "/metrics/coverage"]),
        rrb.TimeSeriesView(name="Reward", origin=prefix + "/metrics", contents=["+ " + prefix + "/metrics/reward"]),
        rrb.Horizontal(
            rrb.TimeSeriesView(name="J", origin=prefix + "/metrics", contents=["+ " + prefix + "/metrics/jaccard"]),
            rrb.TimeSeriesView(name="D_shared", origin=prefix + "/metrics", contents=["+ " + prefix + "/metrics/d_shared"]),
            *([rrb.TimeSeriesView(name="Messages", origin=prefix + "/metrics",
                                  contents=["+ " + prefix + "/metrics/messages_lost", "+ " + prefix + "/metrics/messages_in_flight"])]
              if comm else []),
            *([rrb.TimeSeriesView(name="Pose error", origin=prefix + "/metrics",
                                  contents=["+ " + prefix + "/metrics/pose_error"])] if scans else []),
        ),
        name="Time series",
    )
    events = rrb.TextLogView(name="Events", origin=prefix + "/events")
    layout = rrb.Vertical(
        rrb.Horizontal(arena, series, events, column_shares=[3.0, 2.0, 2.0]),
        rrb.Horizontal(*per_agent, name="Agents"),
        row_shares=[3.0, 2.0],
    )
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="step", state="expanded"),
    )
