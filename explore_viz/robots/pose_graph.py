"""An SE(2) pose graph and its least-squares optimization, for loop closure
(:mod:`explore_viz.robots.loop_closure`): nodes are a robot's keyframe poses (x, y, θ), edges
relative poses measured between two of them (odometry or scan match between consecutive
keyframes, a scan registered against old keyframes for a loop), each with a 3 × 3 information
matrix in the frame of its first node. The first node is held fixed (the robot's start is known).

Gauss-Newton on the sparse normal equations (scipy.sparse), the loop edges under a Cauchy kernel
so that one wrong loop cannot drag the whole chain (g2o's and slam_toolbox's Ceres setup do the
same with robust kernels).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from explore_viz.robots.controller import wrap_angle as wrap


def relative_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a⁻¹ ∘ b``: pose b in the frame of pose a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2])])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ∘ b``: relative pose b applied from pose a."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2])])


def edge_errors(poses: np.ndarray, a: np.ndarray, b: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``float[E, 3]``: each edge's error, ``a⁻¹ ∘ b`` minus its measurement ``z`` (in a's frame)."""
    pa, pb = poses[a], poses[b]
    c, s = np.cos(pa[:, 2]), np.sin(pa[:, 2])
    dx, dy = pb[:, 0] - pa[:, 0], pb[:, 1] - pa[:, 1]
    return np.stack([c * dx + s * dy - z[:, 0], -s * dx + c * dy - z[:, 1],
                     wrap(pb[:, 2] - pa[:, 2] - z[:, 2])], axis=1)


def optimize(poses: np.ndarray, a: np.ndarray, b: np.ndarray, z: np.ndarray, info: np.ndarray,
             robust: np.ndarray, kernel: float = 3.0, iterations: int = 5) -> np.ndarray:
    """The graph's poses ``float[n, 3]`` that minimize ``Σ ρ(eᵀ Ω e)`` over edges ``a[e] → b[e]``
    (measurements ``z[e]``, information ``info[e]`` 3 × 3), node 0 fixed; ``ρ`` is the identity
    on edges where ``robust`` is False and a Cauchy kernel of scale ``kernel`` (χ) elsewhere."""
    x = np.array(poses, dtype=np.float64)
    n = len(x)
    if n < 2 or not len(a):
        return x
    E = len(a)
    for _ in range(iterations):
        e = edge_errors(x, a, b, z)
        chi2 = np.einsum("ei,eij,ej->e", e, info, e)
        w = np.where(robust, 1.0 / (1.0 + chi2 / (kernel * kernel)), 1.0)
        pa, pb = x[a], x[b]
        c, s = np.cos(pa[:, 2]), np.sin(pa[:, 2])
        dx, dy = pb[:, 0] - pa[:, 0], pb[:, 1] - pa[:, 1]
        # J_a, J_b: d(error)/d(pose a), d(error)/d(pose b), [E, 3, 3]
        Ja = np.zeros((E, 3, 3))
        Ja[:, 0, 0], Ja[:, 0, 1], Ja[:, 0, 2] = -c, -s, -s * dx + c * dy
        Ja[:, 1, 0], Ja[:, 1, 1], Ja[:, 1, 2] = s, -c, -c * dx - s * dy
        Ja[:, 2, 2] = -1.0
        Jb = np.zeros((E, 3, 3))
        Jb[:, 0, 0], Jb[:, 0, 1] = c, s
        Jb[:, 1, 0], Jb[:, 1, 1] = -s, c
        Jb[:, 2, 2] = 1.0
        W = info * w[:, None, None]
        blocks = {(0, 0): (Ja, Ja), (0, 1): (Ja, Jb), (1, 0): (Jb, Ja), (1, 1): (Jb, Jb)}
        rows, cols, vals = [], [], []
        ends = (a, b)
        for (i, j), (Ji, Jj) in blocks.items():
            h = np.einsum("eki,ekl,elj->eij", Ji, W, Jj)  # Jiᵀ W Jj
            r = 3 * ends[i][:, None, None] + np.arange(3)[None, :, None]
            q = 3 * ends[j][:, None, None] + np.arange(3)[None, None, :]
            rows.append(np.broadcast_to(r, h.shape).ravel())
            cols.append(np.broadcast_to(q, h.shape).ravel())
            vals.append(h.ravel())
        H = sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                              shape=(3 * n, 3 * n))
        g = np.zeros(3 * n)
        We = np.einsum("eij,ej->ei", W, e)
        np.add.at(g, (3 * a[:, None] + np.arange(3)).ravel(), np.einsum("eki,ek->ei", Ja, We).ravel())
        np.add.at(g, (3 * b[:, None] + np.arange(3)).ravel(), np.einsum("eki,ek->ei", Jb, We).ravel())
        free = slice(3, 3 * n)  # node 0 fixed
        step = spsolve(H[free, free].tocsc(), -g[free])
        x[1:] += step.reshape(-1, 3)
        x[:, 2] = wrap(x[:, 2])
        if np.abs(step).max() < 1e-6:
            break
    return x
