"""Rows of constrained communication (EnvConfig ``comm_loss``, ``comm_latency``) for one block:
failed links in the arena, the messages lost and in flight, and their event lines.

Logged only when the episode has the knob on (``EpisodeMeta.lossy`` / ``latency``): a recording
of the paper's model holds none of these entities. Same conventions as
:mod:`explore_viz.record._state_rows` (``send(path, rows, columns)``).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from explore_viz.record._arrow import column, strips
from explore_viz.record._block import Block
from explore_viz.record._episode import Episode
from explore_viz.record._scene_rows import pair_segments
from explore_viz.record._state_rows import Send


def comm_rows(ep: Episode, blk: Block, c: int, pos: np.ndarray, moved: np.ndarray, send: Send) -> None:
    """``/arena/failed_links`` where a failed link or a position changed, ``/metrics/messages_lost``
    (links that failed this step) and ``/metrics/messages_in_flight`` at every row, and the
    ``/events`` lines of failed links and landed messages (before the block's other events)."""
    m = ep.meta
    if not (m.lossy or m.latency > 0):
        return
    all_rows = np.arange(c)
    if m.lossy:
        n_agents = len(m.agents)
        iu0, iu1 = np.triu_indices(n_agents, k=1)
        failed = blk.failed[:c]
        prev = np.concatenate([ep.failed[None] if ep.failed is not None else ~failed[:1], failed[:-1]])
        rows = np.flatnonzero(moved.any(axis=1) | (failed != prev).any(axis=(1, 2)) | blk.force[:c])
        ep.failed = failed[-1].copy()
        if len(rows):
            pts, cnt = pair_segments(failed[rows], pos[rows], iu0, iu1)
            send("/arena/failed_links", rows, [column("LineStrips2D:strips",
                                                      strips("LineStrips2D:strips", pts, np.full(len(pts) // 2, 2)),
                                                      cnt, len(rows))])
        _scalars("/metrics/messages_lost", all_rows, failed[:, iu0, iu1].sum(axis=1), send)
    if m.latency > 0:
        _scalars("/metrics/messages_in_flight", all_rows, blk.in_flight[:c], send)
    rows_, texts, levels = [], [], []
    for i in np.flatnonzero(comm_event_rows(ep, blk, c)).tolist():
        for text, level in comm_event_lines(ep, blk, i):
            rows_.append(i), texts.append(text), levels.append(level)
    if rows_:
        r = np.asarray(rows_)
        send("/events", r, [column("TextLog:text", pa.array(texts, pa.utf8()), None, len(r)),
                            column("TextLog:level", pa.array(levels, pa.utf8()), None, len(r))])


def _scalars(path: str, rows: np.ndarray, values: np.ndarray, send: Send) -> None:
    send(path, rows, [column("Scalars:scalars", pa.array(np.asarray(values, np.float64)), None, len(rows))])


def comm_event_rows(ep: Episode, blk: Block, c: int) -> np.ndarray:
    """``bool[c]``: the rows that may have a communication event line."""
    m = ep.meta
    out = np.zeros(c, bool)
    if m.lossy:
        out |= blk.failed[:c].any(axis=(1, 2))
    if m.latency > 0:
        out[:] = True  # a landing row is known from the steps sent before (ep.sent)
    return out


def comm_event_lines(ep: Episode, blk: Block, i: int) -> list[tuple[str, str]]:
    """Row i's lines: each link that failed, each message that landed (latency), in that order."""
    m = ep.meta
    agents = m.agents
    env_step = int(blk.env_step[i])
    lines: list[tuple[str, str]] = []
    if m.lossy:
        failed = np.triu(blk.failed[i], k=1)
        for k, j in zip(*np.nonzero(failed)):
            ep.links_lost += 1
            lines.append((f"step {env_step}: link {agents[k]}–{agents[j]} failed", "WARN"))
    if m.latency > 0:
        sent_at = env_step - m.latency
        senders = ep.sent.pop(sent_at, None)
        gain = blk.gain[i]
        for k in range(len(agents)):
            if senders is not None and senders[k].any():
                who = " + ".join(agents[j] for j in np.flatnonzero(senders[k]))
                what = f"{who}'s map" if senders[k].sum() == 1 else f"{who}'s maps"
            elif gain[k] > 0:  # sent before the recording started
                what = "a map"
            else:
                continue
            lines.append((f"step {env_step}: {agents[k]} received {what} from step {sent_at}: "
                          f"{int(gain[k])} cells", "INFO"))
        if blk.merged[i].any():
            ep.sent[env_step] = blk.merged[i].copy()
        for s in [s for s in ep.sent if s <= sent_at]:  # never land (a gap in the timeline)
            del ep.sent[s]
    return lines
