"""The ``general`` architecture's configuration-free parts (see ``networks.py``): the actor's
extra vector, which depends on neither the team size N, the arena size n nor the ranges, and a
critic that pools over agents and cells to a fixed size.

The actor is ``GeodesicActor`` with ``GeodesicSpec.for_arch("general", ...)``: a fixed 11-cell
egocentric window (off-map cells marked) of the BFS planes, distances in moves / n, a coarse
summary adaptively pooled to 8 × 8 blocks whatever n is, and this vector. Its weights have the
same shapes at every n and N, so one actor is shared by all agents (parameter sharing).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from explore_viz.env.grid import TM_FAILED_LINK, TM_LINKED_AGENT, TM_SELF, UNKNOWN
from explore_viz.learn._layers import StridedConv, init_layer

# general's vector after the coordinated first-move bits (no count divided by a team size).
GENERAL_EXTRA_NAMES = ("any_linked", "linked_saturating", "failed_link", "own_known_share", "known_share",
                       "comm_reach")
N_GENERAL_VECTOR = 8 + len(GENERAL_EXTRA_NAMES)
COMM_REACH_SCALE = 20.0  # cells: comm_reach = the comm square's padding / 20 (10 m at 0.5 m cells -> 1)


def comm_pad_of(trans: np.ndarray) -> np.ndarray:
    """int [B]: the padding (cells) of each agent's comm square, read off its transmission map
    [B, n, n] along the agent's row (the square is clipped by the arena, so the longer side)."""
    B, n, _ = trans.shape
    flat = (trans.reshape(B, -1) == TM_SELF).argmax(axis=1)
    ys, xs = flat // n, flat % n
    rows = trans[np.arange(B), ys] > 0  # [B, n]: inside the comm square on the agent's row
    cols = np.arange(n)
    left = np.where(rows, cols, n).min(axis=1)
    right = np.where(rows, cols, -1).max(axis=1)
    return np.maximum(xs - left, right - xs)


def general_vector(obs: np.ndarray, bits: np.ndarray) -> np.ndarray:
    """float32 [B, N_GENERAL_VECTOR] of raw observations [B, 3, n, n] and their coordinated
    first-move bits: the 8 bits, then ``GENERAL_EXTRA_NAMES`` — any agent linked, linked / (1 +
    linked) (grows with the count, bounded whatever N is), a failed link in range, the shares of the
    map known alone and in the collaborative map, and the comm range (cells / 20)."""
    B = obs.shape[0]
    trans = obs[:, 2]
    flat = trans.reshape(B, -1)
    linked = (flat == TM_LINKED_AGENT).sum(axis=1).astype(np.float32)
    out = np.empty((B, N_GENERAL_VECTOR), dtype=np.float32)
    out[:, :8] = (bits[:, None] >> np.arange(8, dtype=np.uint8)) & 1
    out[:, 8] = linked > 0
    out[:, 9] = linked / (1.0 + linked)
    out[:, 10] = (flat == TM_FAILED_LINK).any(axis=1)
    out[:, 11] = (obs[:, 0].reshape(B, -1) != UNKNOWN).mean(axis=1)
    out[:, 12] = (obs[:, 1].reshape(B, -1) != UNKNOWN).mean(axis=1)
    out[:, 13] = comm_pad_of(trans) / COMM_REACH_SCALE
    return out


GENERAL_STATE_PLANES = ("free", "occupied", "unknown", "agent", "known_share")
GENERAL_CRITIC_SIDE = 10


class GeneralCritic(nn.Module):
    """Centralised critic for any N and n: the state's team map one-hot, agent cells and the share
    of agents that know each cell (counts / N, N read off the state), average-pooled to 10 × 10
    blocks (adaptive: any n), then a strided conv and two FC layers; the team size (N / 8) and
    the arena's side (n / 64) join the FC input, since the return depends on both.
    ``encode`` keeps the pooled planes (float16: the trainer caches them for the update)."""

    def __init__(self, n_values: int = 1, channels: tuple[int, ...] = (32, 32), hidden: int = 128) -> None:
        super().__init__()
        side = GENERAL_CRITIC_SIDE
        self.conv = StridedConv(len(GENERAL_STATE_PLANES), side, channels)
        self.fc1 = init_layer(nn.Linear(self.conv.out_features + 2, hidden))
        self.fc2 = init_layer(nn.Linear(hidden, hidden))
        self.head = init_layer(nn.Linear(hidden, n_values), gain=1.0)

    def encode(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s = state.long()
        n_agents = s[:, 1].flatten(1).amax(dim=1).clamp(min=1).float()  # agent k holds k + 1
        team = s[:, 0]
        planes = torch.stack([team == 0, team == 1, team == 2, s[:, 1] > 0], dim=1).float()
        share = s[:, 2].float() / n_agents[:, None, None]
        planes = torch.cat([planes, share[:, None]], dim=1)
        pooled = F.adaptive_avg_pool2d(planes, GENERAL_CRITIC_SIDE)
        n = float(state.shape[-1])
        scalars = torch.stack([n_agents / 8.0, torch.full_like(n_agents, n / 64.0)], dim=1)
        return pooled.half(), scalars

    def forward_encoded(self, encoded: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        pooled, scalars = encoded
        h = torch.cat([self.conv(pooled.float()), scalars], dim=1)
        h = F.relu(self.fc1(h))
        return self.head(F.relu(self.fc2(h)))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.forward_encoded(self.encode(state))
