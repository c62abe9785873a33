"""The ``geodesic``, ``geodesic_small`` and ``assigned_small`` networks (see ``networks.py``):
an actor on the exact shortest-path planes of ``features.py`` (plus, in ``assigned_small``, the
coordinated assignment's first moves, link and knowledge shares and the comm clock of
``memory.py``), and the pooled critic."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from explore_viz.env.grid import TM_FAILED_LINK, TM_LINKED_AGENT, UNKNOWN
from explore_viz.learn._layers import (N_ACTIONS, N_COARSE, CompactSpec, StridedConv, apply_mask, cell_codes,
                                       coarse_from_codes, init_layer, plane_table)
from explore_viz.learn.baselines import coordinated_first_moves
from explore_viz.learn.features import (DISTANCE_PLANES, N_COARSE_GEODESIC, N_GEODESIC_PLANES, N_GEODESIC_VECTOR,
                                        decode_planes, geodesic_codes, pooled_value_counts)
from explore_viz.learn._general_nets import N_GENERAL_VECTOR, general_vector
from explore_viz.learn.memory import COMM_PHASES, CommClock, memory_size_of

# assigned_small's extra vector: the coordinated first-move bits, then these.
ASSIGNED_EXTRA_NAMES = ("any_linked", "linked_share", "failed_link", "own_known_share", "known_share")
N_ASSIGNED_VECTOR = 8 + len(ASSIGNED_EXTRA_NAMES)


@dataclass(frozen=True)
class GeodesicSpec:
    """Shape of a geodesic actor: the egocentric window, the coarse global grid, the convs and FC
    width, and whether the coarse geodesic planes (frontier share and distance per block) join."""

    window: int
    coarse: int
    channels: tuple[int, ...] = (16, 32, 32)
    hidden: int = 128
    coarse_geodesic: bool = False
    assigned_moves: bool = False  # append the coordinated assignment's first-move bits to the vector
    memory: bool = False  # take the comm clock (memory.py) as input too
    general: bool = False  # general's vector (_general_nets.py) instead of assigned_small's
    comm_phases: int = COMM_PHASES  # the clock's period

    @staticmethod
    def for_arch(arch: str, grid_size: int) -> "GeodesicSpec":
        if arch == "general":  # the same shapes at every n: fixed window, adaptively pooled summary
            return GeodesicSpec(window=11, coarse=8, channels=(16, 32), hidden=128, coarse_geodesic=True,
                                assigned_moves=True, memory=True, general=True)
        if arch == "geodesic":  # compact's layout over the whole map
            c = CompactSpec.for_grid(grid_size)
            return GeodesicSpec(window=c.window, coarse=c.coarse, channels=c.channels, hidden=c.hidden)
        # geodesic_small: the BFS planes and first-move bits carry the navigation, so an 11-cell
        # window and two convs suffice; far frontiers stay visible in the coarse geodesic planes.
        return GeodesicSpec(window=min(11, grid_size), coarse=min(10, grid_size), channels=(16, 32), hidden=64,
                            coarse_geodesic=True, assigned_moves=arch == "assigned_small",
                            memory=arch == "assigned_small")


def assigned_vector(obs: np.ndarray, bits: np.ndarray) -> np.ndarray:
    """float32 [B, N_ASSIGNED_VECTOR] of raw observations [B, 3, n, n] and their coordinated
    first-move bits: the 8 bits, then ``ASSIGNED_EXTRA_NAMES`` — whether any agent is linked (the
    comm square reaches past the egocentric window), the number of linked agents / 4, a failed link
    in range, and the shares of the map the agent knows by itself and in its
    collaborative map (what a comm could still add)."""
    B = obs.shape[0]
    trans = obs[:, 2].reshape(B, -1)
    linked = (trans == TM_LINKED_AGENT).sum(axis=1)
    out = np.empty((B, N_ASSIGNED_VECTOR), dtype=np.float32)
    out[:, :8] = (bits[:, None] >> np.arange(8, dtype=np.uint8)) & 1
    out[:, 8] = linked > 0
    out[:, 9] = linked / 4.0
    out[:, 10] = (trans == TM_FAILED_LINK).any(axis=1)
    out[:, 11] = (obs[:, 0].reshape(B, -1) != UNKNOWN).mean(axis=1)
    out[:, 12] = (obs[:, 1].reshape(B, -1) != UNKNOWN).mean(axis=1)
    return out


class GeodesicActor(nn.Module):
    """``compact``'s layout on the geodesic planes of ``features.geodesic_codes``: an egocentric
    crop of 11 planes (the one-hot map planes, frontier cells, BFS distance to the nearest frontier
    and from the agent, the route between them) through strided convs, plus compact's coarse
    global summary (in ``geodesic_small``, ``features.COARSE_GEODESIC_NAMES``) and the per-sample
    vector (the BFS first-move set, the distance to the nearest frontier, none left, standing on
    one) into two FC layers.

    The planes are computed on the CPU (numba) from the uint8 observation and moved to its device,
    so the actor takes the same input as the others. ``encode`` (the BFS, once per rollout sample
    in training) keeps them as small integers; ``forward_encoded`` scales the distances."""

    def __init__(self, grid_size: int, spec: GeodesicSpec | None = None) -> None:
        super().__init__()
        spec = spec or GeodesicSpec.for_arch("geodesic", grid_size)
        self.spec, self.grid_size = spec, grid_size
        self.local = StridedConv(N_GEODESIC_PLANES, spec.window, spec.channels)
        n_global = (N_COARSE_GEODESIC if spec.coarse_geodesic else N_COARSE) * spec.coarse * spec.coarse
        self.memory_size = memory_size_of(spec.comm_phases) if spec.memory else 0
        self.comm_phases = spec.comm_phases
        n_extra = (N_GENERAL_VECTOR if spec.general else N_ASSIGNED_VECTOR) if spec.assigned_moves else 0
        n_vector = N_GEODESIC_VECTOR + n_extra + self.memory_size
        self.fc1 = init_layer(nn.Linear(self.local.out_features + n_global + n_vector, spec.hidden))
        self.fc2 = init_layer(nn.Linear(spec.hidden, spec.hidden))
        self.head = init_layer(nn.Linear(spec.hidden, N_ACTIONS), gain=0.01)
        self.register_buffer("planes_of_code", plane_table(), persistent=False)
        divisor = torch.ones(N_GEODESIC_PLANES)
        divisor[list(DISTANCE_PLANES)] = float(grid_size)  # distances in moves -> moves / n
        self.register_buffer("plane_divisor", divisor.view(1, -1, 1, 1), persistent=False)

    def encode(self, obs: torch.Tensor, memory: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(integer egocentric planes [B, 11, w, w], vector [B, 11 (+13 +8)], global summary [B, G]);
        ``memory`` [B, memory_size] (memory.py; None: no comm yet) is the vector's last part."""
        spec = self.spec
        raw = obs.detach().cpu().numpy()
        codes, vector, geo_coarse = geodesic_codes(raw, spec.window, spec.coarse if spec.coarse_geodesic else 0)
        if spec.assigned_moves:
            bits = coordinated_first_moves(raw[:, 1], raw[:, 2])
            extra = general_vector(raw, bits) if spec.general else assigned_vector(raw, bits)
            vector = np.concatenate([vector, extra], axis=1)
        if self.memory_size:
            if memory is None:
                clock = CommClock(raw.shape[0], 1, spec.comm_phases).features()[:, 0]  # an episode's first step
            else:
                clock = memory.detach().cpu().numpy().astype(np.float32)
            vector = np.concatenate([vector, clock], axis=1)
        if spec.coarse_geodesic:  # compact's summary and the frontier planes, in the same numba pass
            coarse = torch.from_numpy(geo_coarse).flatten(1).to(obs.device)
        else:
            coarse = coarse_from_codes(cell_codes(obs), self.planes_of_code, spec.coarse)
        if spec.general:  # scaled by this observation's n here (float16: exact 0/1, distances to ~1e-3)
            planes = decode_planes(codes, raw.shape[-1]).astype(np.float16)
            return torch.from_numpy(planes).to(obs.device), torch.from_numpy(vector).to(obs.device), coarse
        return torch.from_numpy(codes).to(obs.device), torch.from_numpy(vector).to(obs.device), coarse

    def forward_encoded(self, encoded: tuple[torch.Tensor, ...], mask: torch.Tensor | None = None) -> torch.Tensor:
        codes, vector, coarse = encoded
        # true division, as features.decode_planes: the same floats as geodesic_inputs
        planes = codes.float() if self.spec.general else codes.float() / self.plane_divisor
        h = F.relu(self.fc1(torch.cat([self.local(planes), coarse, vector], dim=1)))
        return apply_mask(self.head(F.relu(self.fc2(h))), mask)

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None,
                memory: torch.Tensor | None = None) -> torch.Tensor:
        return self.forward_encoded(self.encode(obs, memory), mask)


class PooledCritic(nn.Module):
    """``geodesic_small``'s centralised critic: compact's one-hot state planes average-pooled by
    ``pool`` (50 × 50 -> 10 × 10) before a strided conv, ~20× fewer multiply-adds than compact's.
    ``encode`` keeps the pooled planes as uint8 counts (exact; the trainer caches them)."""

    def __init__(self, grid_size: int, n_values: int = 1, n_agents: int = 4, pool: int = 5,
                 channels: tuple[int, ...] = (32,), hidden: int = 64) -> None:
        super().__init__()
        self.pool = pool
        self.n_state_values = max(3, n_agents + 1)
        side = -(-grid_size // pool)
        self.conv = StridedConv(3 * self.n_state_values, side, channels)
        self.fc1 = init_layer(nn.Linear(self.conv.out_features, hidden))
        self.fc2 = init_layer(nn.Linear(hidden, hidden))
        self.head = init_layer(nn.Linear(hidden, n_values), gain=1.0)

    def encode(self, state: torch.Tensor) -> torch.Tensor:
        """uint8 [B, 3·v, n/pool, n/pool]: per block, how many cells take each channel's value."""
        counts = pooled_value_counts(state.detach().cpu().numpy(), self.n_state_values, self.pool)
        return torch.from_numpy(counts).to(state.device)

    def forward_encoded(self, counts: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.fc1(self.conv(counts.float() / (self.pool * self.pool))))
        return self.head(F.relu(self.fc2(h)))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.forward_encoded(self.encode(state))
