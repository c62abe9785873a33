"""The step rules of the grid model, compiled with numba: plain loops over one env's agents.

Each function reads like the rule it implements (docs/design.md "Grid model" and "Rewards") and
acts on one env's arrays; the phases of a step (:mod:`explore_viz.env.phases`) apply them to every
env of a batch. Compiled once and cached on disk (``cache=True``). The scalar reference rules in
:mod:`explore_viz.env.grid` are held equal to these by the test suite.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from explore_viz.env.comm_kernels import union_value

# Kept literal here so numba sees constants; grid.py holds the named versions.
_FREE, _OCC, _UNK = 0, 1, 2
_N_MOVES, _STAY, _COMM = 8, 8, 9
_MOVES = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)], dtype=np.int64)


@njit(cache=True)
def resolve_moves(arena, pos, actions, new_pos, collided):
    """Simultaneous moves: a move fails out of bounds, into an obstacle, diagonally past one,
    onto a cell another agent ends on, or by swapping; the rest (following, rotations) succeed."""
    n = arena.shape[0]
    N = pos.shape[0]
    ok = np.zeros(N, dtype=np.bool_)
    for k in range(N):
        new_pos[k, 0] = pos[k, 0]
        new_pos[k, 1] = pos[k, 1]
        a = actions[k]
        if a >= _N_MOVES:
            continue
        y, x = pos[k, 0], pos[k, 1]
        dy, dx = _MOVES[a, 0], _MOVES[a, 1]
        ty, tx = y + dy, x + dx
        if ty < 0 or ty >= n or tx < 0 or tx >= n or arena[ty, tx] == _OCC:
            continue
        if dy != 0 and dx != 0 and (arena[ty, x] == _OCC or arena[y, tx] == _OCC):
            continue
        new_pos[k, 0] = ty
        new_pos[k, 1] = tx
        ok[k] = True
    # Agent-agent conflicts, to a fixed point (new_pos holds targets where ok, else pos).
    fail = np.zeros(N, dtype=np.bool_)
    changed = True
    while changed:
        changed = False
        for i in range(N):
            fail[i] = False
            if not ok[i]:
                continue
            for j in range(N):
                if j == i:
                    continue
                if new_pos[j, 0] == new_pos[i, 0] and new_pos[j, 1] == new_pos[i, 1]:
                    fail[i] = True  # j ends where i wants to go (staying there or moving in)
                elif (ok[j] and new_pos[i, 0] == pos[j, 0] and new_pos[i, 1] == pos[j, 1]
                      and new_pos[j, 0] == pos[i, 0] and new_pos[j, 1] == pos[i, 1]):
                    fail[i] = True  # swap
        for i in range(N):
            if fail[i]:
                ok[i] = False
                new_pos[i, 0] = pos[i, 0]
                new_pos[i, 1] = pos[i, 1]
                changed = True
    for k in range(N):
        collided[k] = actions[k] < _N_MOVES and not ok[k]


@njit(cache=True)
def detect(arena, maps, pos, pad, discovered, discovered_free):
    """Reveal each agent's (2·pad+1)² window into its agent-specific and collaborative maps;
    count the cells new to its collaborative map (all of them, and the free ones)."""
    n = arena.shape[0]
    for k in range(pos.shape[0]):
        y, x = pos[k, 0], pos[k, 1]
        d = 0
        df = 0
        for yy in range(max(0, y - pad), min(n, y + pad + 1)):
            for xx in range(max(0, x - pad), min(n, x + pad + 1)):
                v = arena[yy, xx]
                if maps[k, 1, yy, xx] == _UNK:
                    d += 1
                    if v == _FREE:
                        df += 1
                maps[k, 0, yy, xx] = v
                maps[k, 1, yy, xx] = v
        discovered[k] = d
        discovered_free[k] = df


@njit(cache=True)
def link_networks(pos, comm_pad, links, reach):
    """Direct links (each agent inside the other's square: Chebyshev <= comm_pad) and their
    transitive closure (networks relay, also through agents that do not communicate)."""
    N = pos.shape[0]
    for i in range(N):
        for j in range(N):
            cheb = max(abs(pos[i, 0] - pos[j, 0]), abs(pos[i, 1] - pos[j, 1]))
            links[i, j] = i != j and cheb <= comm_pad
            reach[i, j] = i == j or links[i, j]
    close_reach(reach)


@njit(cache=True)
def link_networks_lossy(pos, comm_pad, fails, links, failed, reach):
    """Like :func:`link_networks` when links can fail (EnvConfig.comm_loss): a link in range
    works unless this step's draw ``fails[i, j]`` (symmetric) says it failed; ``failed`` holds the
    links in range that failed; networks are the components of the working links."""
    N = pos.shape[0]
    for i in range(N):
        for j in range(N):
            cheb = max(abs(pos[i, 0] - pos[j, 0]), abs(pos[i, 1] - pos[j, 1]))
            in_range = i != j and cheb <= comm_pad
            links[i, j] = in_range and not fails[i, j]
            failed[i, j] = in_range and fails[i, j]
            reach[i, j] = i == j or links[i, j]
    close_reach(reach)


@njit(cache=True)
def close_reach(reach):
    """Transitive closure in place (Warshall)."""
    N = reach.shape[0]
    for m in range(N):
        for i in range(N):
            if reach[i, m]:
                for j in range(N):
                    if reach[m, j]:
                        reach[i, j] = True


@njit(cache=True)
def merge(maps, comm, reach, exchange, known, known_free, gain):
    """M_sh (Alg. 5): the agents of one network that take comm set their collaborative maps to
    the union of the group's (Eq. 1; occupied wins a disagreement). Processing members one by
    one in place gives the simultaneous result because the union is idempotent."""
    N = comm.shape[0]
    n = maps.shape[2]
    for i in range(N):
        for j in range(N):
            exchange[i, j] = comm[i] and comm[j] and i != j and reach[i, j]
    for k in range(N):
        gain[k] = 0
        partners = 0
        for j in range(N):
            if exchange[k, j]:
                partners += 1
        if partners == 0:
            continue
        g = 0
        gf = 0
        for yy in range(n):
            for xx in range(n):
                own = maps[k, 1, yy, xx]
                u = union_value(maps, k, exchange, yy, xx)
                if own == _UNK and u != _UNK:
                    g += 1
                    if u == _FREE:
                        gf += 1
                elif own == _FREE and u == _OCC:
                    gf -= 1  # a sensed map learnt that a cell it had as free is occupied
                maps[k, 1, yy, xx] = u
        gain[k] = g
        known[k] += g
        known_free[k] += gf


@njit(cache=True)
def write_transmission(maps, old_pos, pos, links, comm_pad, full):
    """Transmission map: 0 outside the own comm square, 1 inside, 2 on directly linked agents'
    cells, 3 on the own cell. Clears the old square only (every mark lies inside it)."""
    n = maps.shape[2]
    N = pos.shape[0]
    for k in range(N):
        if full:
            maps[k, 2, :, :] = 0
        else:
            y, x = old_pos[k, 0], old_pos[k, 1]
            maps[k, 2, max(0, y - comm_pad): min(n, y + comm_pad + 1),
                 max(0, x - comm_pad): min(n, x + comm_pad + 1)] = 0
        y, x = pos[k, 0], pos[k, 1]
        maps[k, 2, max(0, y - comm_pad): min(n, y + comm_pad + 1),
             max(0, x - comm_pad): min(n, x + comm_pad + 1)] = 1
        for j in range(N):
            if links[k, j]:
                maps[k, 2, pos[j, 0], pos[j, 1]] = 2
        maps[k, 2, y, x] = 3


@njit(cache=True)
def action_masks(maps, pos, use_mask, masks):
    """Forbid moves out of bounds, onto an obstacle known in the collaborative map, or
    diagonally past one; stay and comm are always allowed."""
    n = maps.shape[2]
    for k in range(pos.shape[0]):
        y, x = pos[k, 0], pos[k, 1]
        for a in range(_N_MOVES):
            allowed = True
            if use_mask:
                dy, dx = _MOVES[a, 0], _MOVES[a, 1]
                ty, tx = y + dy, x + dx
                if ty < 0 or ty >= n or tx < 0 or tx >= n or maps[k, 1, ty, tx] == _OCC:
                    allowed = False
                elif dy != 0 and dx != 0 and (maps[k, 1, ty, x] == _OCC or maps[k, 1, y, tx] == _OCC):
                    allowed = False
            masks[k, a] = 1 if allowed else 0
        masks[k, _STAY] = 1
        masks[k, _COMM] = 1


@njit(cache=True)
def rewards_for(case, n, e_max, r_rep, r_bou, r_col, r_ndi, r_exp_min, actions, pos, collided,
                discovered, gain, n_unknown, comm, reach, exchange, prev_discovered, d_since,
                rewards, terms):
    """The four study cases (paper §3.5, docs/design.md). A failed move earns r_col and nothing else."""
    rewards_received(case, n, e_max, r_rep, r_bou, r_col, r_ndi, r_exp_min, actions, pos, collided,
                     discovered, gain, n_unknown, comm, comm, reach, exchange, prev_discovered,
                     d_since, rewards, terms)


@njit(cache=True)
def rewards_received(case, n, e_max, r_rep, r_bou, r_col, r_ndi, r_exp_min, actions, pos, collided,
                     discovered, gain, n_unknown, comm, received, reach, exchange, prev_discovered,
                     d_since, rewards, terms):
    """:func:`rewards_for` where w (r_com's comm indicator) is ``received[k]``: with latency a
    merge lands steps after the agent took comm, and its r_com is counted when it lands."""
    N = actions.shape[0]
    for k in range(N):
        r_exp = discovered[k] / e_max
        rep = r_rep if actions[k] == _STAY else 0.0
        y, x = pos[k, 0], pos[k, 1]
        bou = r_bou if (y == 0 or x == 0 or y == n - 1 or x == n - 1) else 0.0
        ndi = -r_ndi if r_exp < r_exp_min else 0.0
        w = 1.0 if received[k] else 0.0
        if case == 4:
            r_com = w * gain[k] / e_max
            # d_kj: k's discoveries since it last exchanged with j, this step's included.
            s = 0.0
            for j in range(N):
                if j != k:
                    d_since[k, j] += discovered[k]
                    if comm[j] and reach[k, j]:
                        s += d_since[k, j]
            p = s / (max(N - 1, 1) * n * n) + 0.8
            total = r_exp + p * r_com + rep
        else:
            r_com = w * gain[k] / n_unknown[k] if n_unknown[k] > 0 else 0.0
            if case == 1:
                p = 0.0
                total = r_exp + rep + bou + ndi
            elif case == 2:
                p = 1.0
                total = r_exp + r_com + rep + bou + ndi
            else:
                p = prev_discovered[k] / e_max + 0.6
                total = r_exp + p * r_com + rep + bou + ndi
        if case == 4:  # no boundary or negative-exploration term in case 4
            bou = 0.0
            ndi = 0.0
        elif case == 1:
            r_com = 0.0
        # Terms as they enter the reward; a failed move earns r_col and nothing else.
        hit = collided[k]
        rewards[k] = r_col if hit else total
        terms[0, k] = 0.0 if hit else r_exp
        terms[1, k] = 0.0 if hit else r_com
        terms[2, k] = p
        terms[3, k] = 0.0 if hit else rep
        terms[4, k] = 0.0 if hit else bou
        terms[5, k] = 0.0 if hit else ndi
        terms[6, k] = r_col if hit else 0.0
    if case == 4:  # zeroed after the reward of a step in which k and j exchanged
        for k in range(N):
            for j in range(N):
                if exchange[k, j]:
                    d_since[k, j] = 0
    for k in range(N):
        prev_discovered[k] = discovered[k]
