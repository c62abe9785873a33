"""Actor and critic networks.

Five architectures, chosen by name:

* ``paper`` — the network of the paper (§3.3, Fig. 6, Table 4), exactly: Conv2d(3→64, k3, s1) + ReLU
  → flatten 64·(n−2)² → FC 128 + ReLU → FC 128 + ReLU → 10 logits (actor) or 1 value (critic).
  It takes the raw observation values (0/1/2, transmission 0..3) as floats, as the paper does.
  18.9 M parameters at n = 50: selectable, too slow to train on two CPU cores.
* ``compact`` — designed for CPU. It one-hot encodes the cell values and re-centres the agent's own
  observation on the agent (its position is the cell whose transmission value is 3), so the local
  view is translation invariant: an egocentric ``window × window`` crop (off-map cells marked in an
  extra plane) goes through three strided 3×3 convs; a coarse global-frame summary (average-pooled
  planes, ``coarse × coarse``) says where the rest of the map is known. ~0.34 M parameters at n = 50.
* ``geodesic`` — ``compact``'s layout on exact shortest-path planes computed from the agent's own
  observation (``features.py``: BFS distance to the nearest frontier and from the agent, the route
  to it, frontier cells; the first-move set as a vector), which strided convolutions cannot compute.
* ``geodesic_small`` — the same inputs through an 11-cell egocentric window and two convs, plus
  coarse geodesic planes (frontier share and distance per 5 × 5 block), with a critic on the
  state pooled to 10 × 10 (``PooledCritic``): ~20× fewer multiply-adds per agent-step, the
  network of the next training configuration (``bench.NEXT_TRAINING``).
* ``assigned_small`` — ``geodesic_small`` plus 13 more vector inputs (``assigned_vector``): the
  first-move bits towards the frontier target the coordinated assignment
  (``baselines.coordinated_first_moves``, Burgard et al.) gives the agent among the agents its own
  transmission map shows linked, whether and how many agents are linked, and how much of the map
  it knows alone and with what it received. Still computed from the agent's own observation;
  navigation and the split of the frontier come as inputs, what to do with them — and when to
  communicate — is learned. Its actor also takes a clock (memory.py): the episode step's phase
  and the steps since its own last comm, which the observation lacks.

Both actors return *masked* logits: forbidden actions get a large negative logit, so sampling and
log-probabilities honour the action mask (an all-zero mask row is treated as all-allowed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from explore_viz.env.grid import TM_FAILED_LINK, TM_LINKED_AGENT, UNKNOWN
from explore_viz.learn.baselines import coordinated_first_moves
from explore_viz.learn.features import (DISTANCE_PLANES, N_COARSE_GEODESIC, N_GEODESIC_PLANES, N_GEODESIC_VECTOR,
                                        geodesic_codes, pooled_value_counts)
from explore_viz.learn.memory import MEMORY_SIZE, CommClock

N_ACTIONS = 10  # fixed by the action space (8 moves, stay, comm)
MASKED_LOGIT = -1e8
ARCHS = ("paper", "compact", "geodesic", "geodesic_small", "assigned_small")
GEODESIC_ARCHS = ("geodesic", "geodesic_small", "assigned_small")  # GeodesicActor
# assigned_small's extra vector: the coordinated first-move bits, then these.
ASSIGNED_EXTRA_NAMES = ("any_linked", "linked_share", "failed_link", "own_known_share", "known_share")
N_ASSIGNED_VECTOR = 8 + len(ASSIGNED_EXTRA_NAMES)


def init_layer(layer: nn.Module, gain: float = math.sqrt(2.0)) -> nn.Module:
    """Orthogonal weights, zero bias (HARL's default init)."""
    if isinstance(layer, (nn.Linear, nn.Conv2d)):
        nn.init.orthogonal_(layer.weight, gain=gain)
        nn.init.zeros_(layer.bias)
    return layer


def apply_mask(logits: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Replace logits of forbidden actions (mask == 0) by a large negative number."""
    if mask is None:
        return logits
    allowed = mask.to(torch.bool)
    # A row with nothing allowed would give NaNs; fall back to all-allowed for it.
    allowed = allowed | ~allowed.any(dim=-1, keepdim=True)
    return logits.masked_fill(~allowed, MASKED_LOGIT)


def conv_out(n: int, k: int = 3, s: int = 1, p: int = 0) -> int:
    return (n + 2 * p - k) // s + 1


# ---------------------------------------------------------------------------------------------
# paper architecture


class PaperTrunk(nn.Module):
    """Conv(3→64, k3, s1) + ReLU → flatten → FC 128 + ReLU → FC 128 + ReLU (paper Fig. 6)."""

    def __init__(self, grid_size: int) -> None:
        super().__init__()
        side = conv_out(grid_size, 3, 1)
        self.conv = init_layer(nn.Conv2d(3, 64, kernel_size=3, stride=1))
        self.fc1 = init_layer(nn.Linear(64 * side * side, 128))
        self.fc2 = init_layer(nn.Linear(128, 128))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.conv(x.float()))
        h = F.relu(self.fc1(h.flatten(1)))
        return F.relu(self.fc2(h))


class PaperActor(nn.Module):
    def __init__(self, grid_size: int) -> None:
        super().__init__()
        self.trunk = PaperTrunk(grid_size)
        self.head = init_layer(nn.Linear(128, N_ACTIONS), gain=0.01)

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return apply_mask(self.head(self.trunk(obs)), mask)


class PaperCritic(nn.Module):
    def __init__(self, grid_size: int, n_values: int = 1) -> None:
        super().__init__()
        self.trunk = PaperTrunk(grid_size)
        self.head = init_layer(nn.Linear(128, n_values), gain=1.0)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(state))


# ---------------------------------------------------------------------------------------------
# compact architecture

N_PLANES = 8  # local planes: collaborative free/occupied/unknown, own-known, in comm square,
#               linked agent, self, off-map
N_COARSE = 4  # global planes: collaborative occupied/unknown, own-known, self
OFF_MAP = 4  # pad value of the raw observation outside the arena


def own_positions(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The agent's (y, x) from its transmission map (value 3 marks its own cell)."""
    n = obs.shape[-1]
    flat = (obs[:, 2] == 3).flatten(1).to(torch.uint8).argmax(dim=1)
    return flat // n, flat % n


def egocentric_crop(obs: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor, window: int,
                    fill: int = OFF_MAP) -> torch.Tensor:
    """[B, C, n, n] -> [B, C, window, window] centred on (ys, xs); cells outside the arena hold
    ``fill``. One batched gather (no Python loop over samples)."""
    half = window // 2
    padded = F.pad(obs, (half, half, half, half), value=fill)
    B, C, side = padded.shape[0], padded.shape[1], padded.shape[-1]
    ar = torch.arange(window, device=obs.device)
    flat = ((ys.to(obs.device)[:, None] + ar)[:, :, None] * side + (xs.to(obs.device)[:, None] + ar)[:, None, :])
    idx = flat.reshape(B, 1, window * window).expand(B, C, window * window)
    return padded.flatten(2).gather(2, idx).view(B, C, window, window)


def local_planes(crop: torch.Tensor) -> torch.Tensor:
    """One-hot float planes [B, 8, w, w] of a raw (cropped) observation."""
    spec, coll, trans = crop[:, 0], crop[:, 1], crop[:, 2]
    return torch.stack([coll == 0, coll == 1, coll == 2, spec < 2, trans == 1, trans == 2, trans == 3,
                        coll == OFF_MAP], dim=1).float()


COARSE_OF_LOCAL = (1, 2, 3, 6)  # the coarse planes among the local ones: occupied, unknown, own-known, self
N_CODES = (OFF_MAP + 1) ** 3  # a cell's (specific, collaborative, transmission) values, each 0..OFF_MAP
OFF_MAP_CODE = N_CODES - 1


def cell_codes(obs: torch.Tensor) -> torch.Tensor:
    """uint8 [B, 3, n, n] -> uint8 [B, n, n]: one code per cell, spec·25 + coll·5 + trans, so that
    every plane of the compact actor is a table lookup (plane_table()[code])."""
    base = OFF_MAP + 1
    o = obs.to(torch.uint8)
    return o[:, 0] * (base * base) + o[:, 1] * base + o[:, 2]


def plane_table() -> torch.Tensor:
    """float [N_CODES, 8]: the local planes of each cell code (local_planes applied to every code)."""
    base = OFF_MAP + 1
    codes = torch.arange(N_CODES)
    cells = torch.stack([codes // (base * base), (codes // base) % base, codes % base]).view(1, 3, 1, N_CODES)
    return local_planes(cells)[0, :, 0].T.contiguous()


def coarse_from_codes(codes: torch.Tensor, table: torch.Tensor, size: int) -> torch.Tensor:
    """Global-frame summary [B, 4·size·size] of a code map [B, n, n] (see coarse_planes)."""
    planes = F.embedding(codes.long(), table[:, list(COARSE_OF_LOCAL)]).permute(0, 3, 1, 2)
    n = codes.shape[-1]
    pooled = F.avg_pool2d(planes, n // size) if n % size == 0 else F.adaptive_avg_pool2d(planes, size)
    return pooled.flatten(1)


def coarse_planes(obs: torch.Tensor, size: int) -> torch.Tensor:
    """Global-frame summary [B, 4·size·size]: share of occupied / unknown / own-known cells and
    the agent's own cell per block."""
    return coarse_from_codes(cell_codes(obs), plane_table().to(obs.device), size)


class StridedConv(nn.Module):
    """Three 3×3 convs with stride 2 (padding 1) + ReLU, flattened."""

    def __init__(self, in_ch: int, side: int, channels: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        ch = in_ch
        for out in channels:
            layers += [init_layer(nn.Conv2d(ch, out, 3, stride=2, padding=1)), nn.ReLU(inplace=True)]
            ch = out
            side = conv_out(side, 3, 2, 1)
        self.net = nn.Sequential(*layers)
        self.out_features = ch * side * side

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).flatten(1)


@dataclass(frozen=True)
class CompactSpec:
    window: int
    coarse: int
    channels: tuple[int, ...] = (16, 32, 32)
    hidden: int = 128

    @staticmethod
    def for_grid(grid_size: int) -> "CompactSpec":
        return CompactSpec(window=grid_size, coarse=min(10, grid_size))


class CompactActor(nn.Module):
    def __init__(self, grid_size: int) -> None:
        super().__init__()
        spec = CompactSpec.for_grid(grid_size)
        self.spec = spec
        self.local = StridedConv(N_PLANES, spec.window, spec.channels)
        n_global = N_COARSE * spec.coarse * spec.coarse
        self.fc1 = init_layer(nn.Linear(self.local.out_features + n_global, spec.hidden))
        self.fc2 = init_layer(nn.Linear(spec.hidden, spec.hidden))
        self.head = init_layer(nn.Linear(spec.hidden, N_ACTIONS), gain=0.01)
        self.register_buffer("planes_of_code", plane_table(), persistent=False)  # not saved: policies keep their files

    # The trainer caches encode() (weight-free) once per update and runs forward_encoded() per
    # minibatch (explore_viz/learn/encoding.py); forward() is the two in a row.
    def encode(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(egocentric cell codes uint8 [B, window, window], coarse summary float [B, 4·coarse²])."""
        codes = cell_codes(obs)
        ys, xs = own_positions(obs)
        local = egocentric_crop(codes[:, None], ys, xs, self.spec.window, fill=OFF_MAP_CODE)[:, 0]
        return local, coarse_from_codes(codes, self.planes_of_code, self.spec.coarse)

    def forward_encoded(self, encoded: tuple[torch.Tensor, ...], mask: torch.Tensor | None = None) -> torch.Tensor:
        local_codes, coarse = encoded
        # The lookup yields [B, w, w, 8]: channels-last memory, in which CPU convs run ~2x faster.
        planes = F.embedding(local_codes.long(), self.planes_of_code).permute(0, 3, 1, 2)
        h = F.relu(self.fc1(torch.cat([self.local(planes), coarse], dim=1)))
        return apply_mask(self.head(F.relu(self.fc2(h))), mask)

    def forward(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.forward_encoded(self.encode(obs), mask)


class CompactCritic(nn.Module):
    """Centralised critic on env.state() (uint8 [B, 3, n, n], global frame).

    Each state channel is one-hot encoded over 0..N (team map 0/1/2, agent index + 1 on agent
    cells, how many agents know the cell).
    """

    def __init__(self, grid_size: int, n_values: int = 1, n_agents: int = 4) -> None:
        super().__init__()
        spec = CompactSpec.for_grid(grid_size)
        self.n_state_values = max(3, n_agents + 1)
        self.conv = StridedConv(3 * self.n_state_values, grid_size, spec.channels)
        self.fc1 = init_layer(nn.Linear(self.conv.out_features, spec.hidden))
        self.fc2 = init_layer(nn.Linear(spec.hidden, spec.hidden))
        self.head = init_layer(nn.Linear(spec.hidden, n_values), gain=1.0)
        v = self.n_state_values
        codes = torch.arange(v**3)
        table = torch.cat([F.one_hot(codes // (v * v), v), F.one_hot((codes // v) % v, v), F.one_hot(codes % v, v)], 1)
        self.register_buffer("onehot_table", table.float(), persistent=False)

    def encode(self, state: torch.Tensor) -> torch.Tensor:
        """One code per cell, c0·v² + c1·v + c2 (values clamped to v − 1): the one-hot planes are a
        table lookup. uint8 while it fits (cached by the trainer for the whole update)."""
        v = self.n_state_values
        s = state.long().clamp(max=v - 1)
        codes = s[:, 0] * (v * v) + s[:, 1] * v + s[:, 2]
        return codes.to(torch.uint8 if v**3 <= 256 else torch.int32)

    def forward_encoded(self, codes: torch.Tensor) -> torch.Tensor:
        onehot = F.embedding(codes.long(), self.onehot_table).permute(0, 3, 1, 2)  # channels-last, as in the actor
        h = F.relu(self.fc1(self.conv(onehot)))
        return self.head(F.relu(self.fc2(h)))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.forward_encoded(self.encode(state))


# ---------------------------------------------------------------------------------------------


def check_arch(arch: str) -> str:
    if arch not in ARCHS:
        raise ValueError(f"unknown architecture {arch!r}; choose one of {', '.join(ARCHS)}")
    return arch


def build_actor(arch: str, grid_size: int) -> nn.Module:
    if check_arch(arch) in GEODESIC_ARCHS:
        return GeodesicActor(grid_size, GeodesicSpec.for_arch(arch, grid_size))
    return PaperActor(grid_size) if arch == "paper" else CompactActor(grid_size)


def build_critic(arch: str, grid_size: int, n_values: int = 1, n_agents: int = 4) -> nn.Module:
    if check_arch(arch) == "paper":
        return PaperCritic(grid_size, n_values)
    if arch in ("geodesic_small", "assigned_small"):
        return PooledCritic(grid_size, n_values, n_agents)
    return CompactCritic(grid_size, n_values, n_agents)


def n_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


# ---------------------------------------------------------------------------------------------
# geodesic architecture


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

    @staticmethod
    def for_arch(arch: str, grid_size: int) -> "GeodesicSpec":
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
    comm square reaches past the egocentric window), linked agents per cell of the comm square's
    side, a failed link in range, and the shares of the map the agent knows by itself and in its
    collaborative map (what a comm could still add)."""
    B, n = obs.shape[0], obs.shape[-1]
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
        self.memory_size = MEMORY_SIZE if spec.memory else 0
        n_vector = N_GEODESIC_VECTOR + (N_ASSIGNED_VECTOR if spec.assigned_moves else 0) + self.memory_size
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
            vector = np.concatenate([vector, assigned_vector(raw, bits)], axis=1)
        if self.memory_size:
            if memory is None:
                clock = CommClock(raw.shape[0], 1).features()[:, 0]  # an episode's first step
            else:
                clock = memory.detach().cpu().numpy().astype(np.float32)
            vector = np.concatenate([vector, clock], axis=1)
        if spec.coarse_geodesic:  # compact's summary and the frontier planes, in the same numba pass
            coarse = torch.from_numpy(geo_coarse).flatten(1).to(obs.device)
        else:
            coarse = coarse_from_codes(cell_codes(obs), self.planes_of_code, spec.coarse)
        return torch.from_numpy(codes).to(obs.device), torch.from_numpy(vector).to(obs.device), coarse

    def forward_encoded(self, encoded: tuple[torch.Tensor, ...], mask: torch.Tensor | None = None) -> torch.Tensor:
        codes, vector, coarse = encoded
        # true division, as features.decode_planes: the same floats as geodesic_inputs
        planes = codes.float() / self.plane_divisor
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
