"""The grid model's vocabulary and its pure rules, written once.

Arrays are indexed ``[y, x]`` with row 0 at the bottom (+y is up, REP-103). Everything here
works on plain numpy arrays for one arena, so the batched core, the PettingZoo view and the
TurtleBot3 bridge all share it.
"""

from __future__ import annotations

import numpy as np

FREE, OCCUPIED, UNKNOWN = 0, 1, 2

# Transmission-map values. TM_FAILED_LINK marks an agent in range whose link failed this step:
# it appears only with EnvConfig.comm_loss > 0.
TM_OUTSIDE, TM_INSIDE, TM_LINKED_AGENT, TM_SELF, TM_FAILED_LINK = 0, 1, 2, 3, 4

# Action indices are part of the public API (docs/design.md): eight moves, stay, comm. +y is up.
ACTION_NAMES: tuple[str, ...] = (
    "up", "up-right", "right", "down-right", "down", "down-left", "left", "up-left", "stay", "comm",
)
N_ACTIONS = 10
N_MOVES = 8
STAY = 8
COMM = 9
MOVES = np.array(
    [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], dtype=np.int64
)  # (dy, dx) for actions 0..7
# Displacement per action including stay and comm (both zero), for table lookups.
ACTION_DELTAS = np.concatenate([MOVES, np.zeros((2, 2), dtype=np.int64)])


def merge_maps(maps: np.ndarray, axis: int = 0) -> np.ndarray:
    """Union of occupancy maps stacked on ``axis`` (Eq. 1): a cell known in any map is known;
    where maps disagree (only sensed maps can), occupied wins."""
    maps = np.asarray(maps)
    any_occupied = (maps == OCCUPIED).any(axis=axis)
    any_free = (maps == FREE).any(axis=axis)
    return np.where(any_occupied, OCCUPIED, np.where(any_free, FREE, UNKNOWN)).astype(np.uint8)


def direct_links(positions: np.ndarray, comm_pad: int) -> np.ndarray:
    """``bool[..., N, N]`` of positions ``[..., N, 2]``: i and j are linked iff each lies in the
    other's square of padding ``comm_pad`` cells (Chebyshev distance <= comm_pad, a symmetric
    relation). No self-links."""
    p = np.asarray(positions, dtype=np.int64)
    d = np.abs(p[..., :, None, :] - p[..., None, :, :])
    return (np.maximum(d[..., 0], d[..., 1]) <= comm_pad) & ~np.eye(p.shape[-2], dtype=bool)


def reachability(links: np.ndarray) -> np.ndarray:
    """Transitive closure of a link graph ``bool[..., N, N]`` (reflexive): networks relay."""
    n = links.shape[-1]
    reach = links | np.eye(n, dtype=bool)
    hops = 1
    while hops < n - 1:
        reach = (reach[..., :, :, None] & reach[..., None, :, :]).any(axis=-2)
        hops *= 2
    return reach


def network_ids(links: np.ndarray) -> np.ndarray:
    """``int[..., N]``: the smallest agent index in each agent's network (connected component)."""
    return reachability(links).argmax(axis=-1)


def transmission_map(
    n: int, positions: np.ndarray, k: int, links: np.ndarray, comm_pad: int,
    failed: np.ndarray | None = None,
) -> np.ndarray:
    """Agent k's transmission map: 0 outside its comm square, 1 inside, 2 on the cells of agents
    directly linked to it, 4 on those of agents in range whose link failed this step (``failed``),
    3 on its own cell."""
    p = np.asarray(positions, dtype=np.int64)
    y, x = p[k]
    out = np.zeros((n, n), dtype=np.uint8)
    out[max(0, y - comm_pad): y + comm_pad + 1, max(0, x - comm_pad): x + comm_pad + 1] = TM_INSIDE
    for j in np.flatnonzero(links[k]):
        out[p[j, 0], p[j, 1]] = TM_LINKED_AGENT
    if failed is not None:
        for j in np.flatnonzero(failed[k]):
            out[p[j, 0], p[j, 1]] = TM_FAILED_LINK
    out[y, x] = TM_SELF
    return out


def bandwidth_cells(message: np.ndarray, own: np.ndarray, y: int, x: int, bandwidth: int) -> np.ndarray:
    """``bool[n, n]``: the cells a receiver at (y, x) with collaborative map ``own`` gets from the
    union ``message`` under a bandwidth of ``bandwidth`` cells (0: all): the cells it does not know
    and the message does, nearest first by Chebyshev distance, ties by cell index y·n + x."""
    n = own.shape[0]
    wanted = (np.asarray(own) == UNKNOWN) & (np.asarray(message) != UNKNOWN)
    if bandwidth <= 0:
        return wanted
    cells = np.flatnonzero(wanted.ravel())
    dist = np.maximum(np.abs(cells // n - y), np.abs(cells % n - x))
    chosen = cells[np.lexsort((cells, dist))[:bandwidth]]
    out = np.zeros(n * n, dtype=bool)
    out[chosen] = True
    return out.reshape(n, n)


def own_position(transmission: np.ndarray) -> tuple[int, int]:
    """An agent's own cell, read back from its transmission map (the only place its observation
    says where it is)."""
    flat = int(np.argmax(np.asarray(transmission).ravel() == TM_SELF))
    n = transmission.shape[-1]
    return flat // n, flat % n


def action_mask_from_map(collaborative: np.ndarray, y: int, x: int) -> np.ndarray:
    """``int8[10]``: moves out of bounds, onto a known obstacle, or diagonally past a known
    obstacle are masked; stay and comm always allowed. (The batched core computes the same
    rule vectorized; tests hold the two equal.)"""
    n = collaborative.shape[0]
    mask = np.ones(N_ACTIONS, dtype=np.int8)
    for a, (dy, dx) in enumerate(MOVES):
        ty, tx = y + dy, x + dx
        if not (0 <= ty < n and 0 <= tx < n) or collaborative[ty, tx] == OCCUPIED:
            mask[a] = 0
        elif dy and dx and (collaborative[ty, x] == OCCUPIED or collaborative[y, tx] == OCCUPIED):
            mask[a] = 0
    return mask


def random_actions(masks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``int64[...]``: uniform over the allowed actions of each agent; masks ``int8[..., 10]``
    (an all-zero mask allows every action)."""
    allowed = np.asarray(masks).astype(bool)
    allowed |= ~allowed.any(axis=-1, keepdims=True)
    keys = rng.random(allowed.shape)
    return np.argmax(np.where(allowed, keys, -1.0), axis=-1).astype(np.int64)


def random_agent_actions(observations: dict[str, dict[str, np.ndarray]],
                         rng: np.random.Generator) -> dict[str, int]:
    """`random_actions` for a PettingZoo observation dict ``{agent: {"action_mask": ...}}``."""
    agents = list(observations)
    if not agents:
        return {}
    actions = random_actions(np.stack([observations[a]["action_mask"] for a in agents]), rng)
    return {a: int(v) for a, v in zip(agents, actions)}
