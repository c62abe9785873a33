"""The app's comm knobs (issue #19): sliders restart the episode, failed links dashed, messages
in flight shown, readouts count lost and late exchanges. No browser.

Layout as in test_app_session: 50x50, only the outer ring occupied, starts (1,1), (1,3),
(40,40), (40,44): agents 0-1 and 2-3 are linked (two networks), the networks are not.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from explore_viz.app.panels import comm_from_tab
from explore_viz.app.scene_run import DASHES, dashed_segments
from explore_viz.app.session import Session
from explore_viz.errors import UserError
from explore_viz.palette import FAILED_LINK_COLOR

STARTS = [(1, 1), (1, 3), (40, 40), (40, 44)]


def ring_arena() -> np.ndarray:
    g = np.zeros((50, 50), np.uint8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 1
    return g


def write_arena(path: Path) -> Path:
    rows = ["".join("#" if v else "." for v in row) for row in ring_arena()[::-1]]
    path.write_text(json.dumps({"name": path.stem, "cell_size": 0.5, "rows": rows,
                                "starts": [list(p) for p in STARTS]}))
    return path


@pytest.fixture
def session(tmp_path: Path) -> Session:
    s = Session(policy="manual", seed=0)
    s.editor.load_arena_file(write_arena(tmp_path / "ring.json"))
    return s


@pytest.fixture
def app(session: Session) -> Iterator:
    from explore_viz.app.server import App

    a = App(session, port=0)
    try:
        yield a
    finally:
        a.stop()


def test_knobs_restart_at_step_0_on_the_same_arena(session: Session) -> None:
    session.step()
    arena = session.env.arena.copy()
    session.set_comm(loss=0.5, latency=3, bandwidth=100)
    c = session.env.config
    assert (c.comm_loss, c.comm_latency, c.comm_bandwidth) == (0.5, 3, 100)
    snap = session.snapshot()
    assert snap.step == 0 and np.array_equal(snap.arena, arena) and snap.starts == STARTS
    assert (snap.config.comm_loss, snap.config.comm_latency, snap.config.comm_bandwidth) == (0.5, 3, 100)
    session.set_comm(latency=0)  # None keeps the others
    c = session.env.config
    assert (c.comm_loss, c.comm_latency, c.comm_bandwidth) == (0.5, 0, 100)


@pytest.mark.parametrize("kw", [{"loss": 1.5}, {"latency": -1}, {"loss": float("nan")}, {"latency": 2.5},
                                {"bandwidth": -3}])
def test_a_bad_knob_is_refused_and_nothing_changes(session: Session, kw: dict) -> None:
    session.set_comm(loss=0.25)
    session.step()
    env, config = session.env, session.config
    with pytest.raises(UserError, match="comm_"):
        session.set_comm(**kw)
    assert session.env is env and session.config == config and session.env.step_count == 1


def test_loss_1_counts_lost_links_and_draws_them_dashed(app) -> None:
    s = app.session
    app.act(None, app.session.set_comm, 1.0)  # loss
    assert s.all_communicate_now()
    snap = s.snapshot()
    # Every link in range fails: the pairs (0, 1) and (2, 3); nothing merges.
    assert snap.failed_links[0, 1] and snap.failed_links[2, 3] and snap.merge_pairs == []
    assert snap.lost_links == 2 and snap.d_shared == 0
    s.step()
    assert s.snapshot().lost_links == 4  # summed over the episode's steps
    app.refresh()
    dashes = app.view.layers[0].failed
    assert dashes is not None and dashes.visible
    assert dashes.points.shape == (2 * DASHES, 2, 3)
    assert tuple(np.asarray(dashes.colors).reshape(-1, 3)[0]) == FAILED_LINK_COLOR
    assert "<b>lost links</b> 4" in app.panels.readout.content


def test_latency_3_puts_messages_in_flight(app) -> None:
    s = app.session
    app.act(None, app.session.set_comm, None, 3)  # latency
    assert s.all_communicate_now()  # both networks exchange: one message to each agent
    snap = s.snapshot()
    assert snap.in_flight.tolist() == [1, 1, 1, 1] and snap.late_sent == 4
    assert snap.d_shared == 0  # nothing has landed yet
    app.refresh()
    markers = app.view.layers[0].flight
    assert markers is not None and markers.visible and markers.points.shape == (4, 3)
    assert "<b>late</b> 4 sent, 4 in flight" in app.panels.readout.content
    for _ in range(3):
        s.step()  # manual policy: stay, no new exchange; the message lands after 3 steps
    snap = s.snapshot()
    assert snap.in_flight.tolist() == [0, 0, 0, 0] and snap.late_sent == 4 and snap.d_shared > 0


def test_knobs_at_0_add_no_nodes_and_no_readout(app) -> None:
    s = app.session
    assert s.all_communicate_now()
    app.refresh()
    layer = app.view.layers[0]
    assert layer.failed is None and layer.flight is None
    assert "Comm" not in app.panels.readout.content
    snap = s.snapshot()
    assert snap.lost_links == 0 and snap.late_sent == 0 and snap.in_flight is None


def test_a_bad_knob_from_a_tab_is_told(app, monkeypatch) -> None:
    said: list[tuple[str, str]] = []
    monkeypatch.setattr(app, "notify", lambda client, title, body, color="red": said.append((title, body)))
    app.act(None, comm_from_tab, app.session, 1.5, None, None)  # loss, as a tab sent it
    assert said == [("Not possible", "comm loss must be a number 0..1, got 1.5")]
    assert app.session.config.comm_loss == 0.0


def test_dashed_segments_cover_every_other_piece() -> None:
    d = dashed_segments(np.zeros(3, np.float32), np.array([3.0, 0.0, 0.0], np.float32), dashes=2)
    assert np.allclose(d[:, :, 0], [[0.0, 1.0], [2.0, 3.0]])


def test_each_run_line_counts_lost_links(session: Session) -> None:
    from explore_viz.app.panels_lab import run_line

    session.set_comm(loss=1.0)
    session.runs.fork()
    session.all_communicate_now()
    for i, run in enumerate(session.snapshot().runs):
        assert "lost links 2 · late 0" in run_line(i, run)
