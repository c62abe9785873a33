"""Rows of the agents' maps, 𝒥, the scalar metrics and the event log, for one block.

Each function takes the episode's writer state (``Episode``), the block, its row count ``c``
and ``send(path, rows, columns)``, which logs the given rows of the block at their steps.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import pyarrow as pa

from explore_viz.env.grid import ACTION_NAMES, UNKNOWN
from explore_viz.record import style
from explore_viz.record._arrow import column, spec
from explore_viz.record._block import Block
from explore_viz.record._episode import Episode

Send = Callable[[str, np.ndarray, list[Any]], None]


def mean_jaccard_bits(bits: np.ndarray) -> np.ndarray:
    """``float64[R]``: ``metrics.mean_jaccard`` (mean pairwise Jaccard index) of R stacks of
    known-cell sets given as packed bits ``uint8[R, N, B]`` (exact integer counts)."""
    n_agents = bits.shape[1]
    sizes = np.bitwise_count(bits).sum(axis=-1, dtype=np.int64)
    iu0, iu1 = np.triu_indices(n_agents, k=1)
    inter = np.bitwise_count(bits[:, iu0] & bits[:, iu1]).sum(axis=-1, dtype=np.int64)  # [R, P]
    union = sizes[:, iu0] + sizes[:, iu1] - inter
    j = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    return j.mean(axis=1)


def map_rows(ep: Episode, blk: Block, c: int, send: Send) -> np.ndarray:
    """A row for each map at each step where one of its cells changed (compared as whole
    words; every map at an episode's first row). Returns ``changed[agent*3 + kind, row]`` (a view
    of a ``[row, entity]`` array)."""
    m = ep.meta
    n_agents, n = len(m.agents), m.n
    words = blk.maps[:c].view(blk.word)  # [c, E, W]
    changed = np.empty((c, n_agents * 3), bool)
    changed[0] = True if ep.maps is None else (words[0] != ep.maps).any(axis=1)
    np.not_equal(words[1:], words[:-1]).any(axis=2, out=changed[1:])
    changed[blk.force[:c]] = True
    ep.maps = words[c - 1].copy()
    changed = changed.T  # [E, c]
    nn = n * n
    images = blk.maps.reshape(blk.cap, n_agents * 3, n, n)
    for e in np.flatnonzero(changed.any(axis=1)):
        rows = np.flatnonzero(changed[e])
        k, ch = divmod(int(e), 3)
        # one gather, flipped (+y up) on the way: a fresh contiguous array arrow takes without a copy
        img = images[rows, e, ::-1]
        buf = pa.ListArray.from_arrays(pa.array(np.arange(0, len(rows) * nn + 1, nn, dtype=np.int32)),
                                       pa.array(img.reshape(-1), pa.uint8()),
                                       type=spec("SegmentationImage:buffer")[1])
        send(f"/agents/{m.agents[k]}/{style.MAP_KINDS[ch]}", rows,
             [column("SegmentationImage:buffer", buf, None, len(rows))])
    return changed


def jaccard_of_rows(ep: Episode, blk: Block, c: int, changed: np.ndarray) -> np.ndarray:
    """𝒥 at every row: recomputed where an agent-specific map changed, carried forward elsewhere."""
    n_agents = len(ep.meta.agents)
    spec_rows = np.flatnonzero(changed[0::3].any(axis=0))
    jac = np.full(c, np.nan)
    if len(spec_rows):
        # packed over the rows' span (a slice), then picked: a fancy take with a strided slice is ~3x slower
        lo = int(spec_rows[0])
        bits = np.packbits(blk.maps[lo: int(spec_rows[-1]) + 1, 0::3] != UNKNOWN, axis=-1)[spec_rows - lo]  # [R, N, B]
        jac[spec_rows] = mean_jaccard_bits(bits) if n_agents > 1 else 0.0
    last = np.where(np.isnan(jac), -1, np.arange(c))
    np.maximum.accumulate(last, out=last)
    jac = np.where(last >= 0, jac[np.maximum(last, 0)], ep.jaccard)
    ep.jaccard = float(jac[-1])
    return jac


def scalar_rows(blk: Block, c: int, jac: np.ndarray, send: Send) -> None:
    """Coverage (per agent), reward (per agent, from step 1), team coverage, 𝒥, D_shared."""
    all_rows = np.arange(c)

    def scalars(path: str, rows: np.ndarray, values: np.ndarray) -> None:
        values = np.array(values, np.float64, copy=True).reshape(len(rows), -1)
        send(path, rows, [column("Scalars:scalars", pa.array(values.reshape(-1)),
                                 np.full(len(rows), values.shape[1]), len(rows))])

    scalars("/metrics/coverage", all_rows, blk.cov[:c])
    rew_rows = np.flatnonzero(~np.isnan(blk.rew[:c]).any(axis=1))
    if len(rew_rows):
        scalars("/metrics/reward", rew_rows, blk.rew[rew_rows])
    scalars("/metrics/team_coverage", all_rows, blk.team[:c])
    scalars("/metrics/jaccard", all_rows, jac)
    scalars("/metrics/d_shared", all_rows, blk.dsh[:c])


def event_rows(ep: Episode, blk: Block, c: int, jac: np.ndarray, send: Send) -> None:
    """Text events: the block's notes, merges with the cells each member gained, collisions and
    the episode's end with its metrics."""
    agents = ep.meta.agents
    latency = ep.meta.latency
    texts: list[str] = []
    levels: list[str] = []
    rows: list[int] = []
    event = blk.merged[:c].any(axis=(1, 2)) | blk.collided[:c].any(axis=1)
    for i in range(c):
        if not (event[i] or blk.notes[i] or blk.end[i]):
            continue
        env_step = int(blk.env_step[i])
        for text, level in blk.notes[i]:
            rows.append(i), texts.append(text), levels.append(level)
        merged = blk.merged[i] | blk.merged[i].T
        seen: set[int] = set()
        for k in range(len(agents)):
            if k in seen or not merged[k].any():
                continue
            group = sorted({k, *np.flatnonzero(merged[k]).tolist()})
            seen.update(group)
            gains = ", ".join(f"{agents[g]} +{int(blk.gain[i, g])}" for g in group)
            total = int(blk.gain[i, group].sum())
            ep.merges += 1
            rows.append(i), levels.append("INFO")
            names = ' + '.join(agents[g] for g in group)
            if latency > 0:  # the gains counted now are those of messages landing (their own lines)
                texts.append(f"step {env_step}: exchange {names} (network {int(blk.net[i, k])}): "
                             f"maps in flight, landing at step {env_step + latency}")
            else:
                texts.append(f"step {env_step}: merge {names} "
                             f"(network {int(blk.net[i, k])}): cells gained {gains} (total {total})")
        for k in np.flatnonzero(blk.collided[i]).tolist():
            ep.collisions += 1
            act = int(blk.action[i, k])
            what = ACTION_NAMES[act] if 0 <= act < len(ACTION_NAMES) else "move"
            rows.append(i), levels.append("WARN")
            texts.append(f"step {env_step}: collision {agents[k]}: move {what} failed")
        if blk.end[i]:
            reached = blk.end[i] == "terminated"
            rows.append(i), levels.append("INFO")
            texts.append(f"episode end at step {env_step}: {'target reached' if reached else 'truncated'}; "
                         f"team coverage {blk.team[i]:.3f}, J {jac[i]:.3f}, D_shared {int(blk.dsh[i])}, "
                         f"n_steps {env_step if reached else '-'}, merges {ep.merges}, collisions {ep.collisions}"
                         + (f", links lost {ep.links_lost}" if ep.meta.lossy else ""))
    if rows:
        r = np.asarray(rows)
        send("/events", r, [column("TextLog:text", pa.array(texts, pa.utf8()), None, len(r)),
                            column("TextLog:level", pa.array(levels, pa.utf8()), None, len(r))])
