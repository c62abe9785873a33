"""Actor and critic networks.

Six architectures, chosen by name:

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
  network of the previous training configuration.
* ``assigned_small`` — ``geodesic_small`` plus 13 more vector inputs (``assigned_vector``): the
  first-move bits towards the frontier target the coordinated assignment
  (``baselines.coordinated_first_moves``, Burgard et al.) gives the agent among the agents its own
  transmission map shows linked, whether and how many agents are linked, and how much of the map
  it knows alone and with what it received. Still computed from the agent's own observation;
  navigation and the split of the frontier come as inputs, what to do with them — and when to
  communicate — is learned. Its actor also takes a clock (memory.py): the episode step's phase
  and the steps since its own last comm, which the observation lacks.
* ``general`` — ``assigned_small``'s inputs made independent of the team size N, the arena size n
  and the ranges (``_general_nets.py``): a fixed 11-cell window at every n, the coarse summary
  adaptively pooled to 8 × 8, distances in moves / n, the linked-agent count as linked / (1 +
  linked) instead of / 4, the comm range read off the transmission map as an input, and a
  critic pooled over agents and cells (``GeneralCritic``). One actor for all agents (parameter
  sharing), so one policy runs any team on any arena (``policies/general``).

Both actors return *masked* logits: forbidden actions get a large negative logit, so sampling and
log-probabilities honour the action mask (an all-zero mask row is treated as all-allowed).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# Re-exported: the shared blocks and the geodesic networks live in private modules.
from explore_viz.learn._general_nets import GENERAL_EXTRA_NAMES as GENERAL_EXTRA_NAMES
from explore_viz.learn._general_nets import GeneralCritic as GeneralCritic
from explore_viz.learn._general_nets import general_vector as general_vector
from explore_viz.learn._geodesic_nets import ASSIGNED_EXTRA_NAMES as ASSIGNED_EXTRA_NAMES
from explore_viz.learn._geodesic_nets import N_ASSIGNED_VECTOR as N_ASSIGNED_VECTOR
from explore_viz.learn._geodesic_nets import GeodesicActor as GeodesicActor
from explore_viz.learn._geodesic_nets import GeodesicSpec as GeodesicSpec
from explore_viz.learn._geodesic_nets import PooledCritic as PooledCritic
from explore_viz.learn._geodesic_nets import assigned_vector as assigned_vector
from explore_viz.learn._layers import COARSE_OF_LOCAL as COARSE_OF_LOCAL
from explore_viz.learn._layers import MASKED_LOGIT as MASKED_LOGIT
from explore_viz.learn._layers import N_ACTIONS as N_ACTIONS
from explore_viz.learn._layers import N_CODES as N_CODES
from explore_viz.learn._layers import N_COARSE as N_COARSE
from explore_viz.learn._layers import N_PLANES as N_PLANES
from explore_viz.learn._layers import OFF_MAP as OFF_MAP
from explore_viz.learn._layers import OFF_MAP_CODE as OFF_MAP_CODE
from explore_viz.learn._layers import CompactSpec as CompactSpec
from explore_viz.learn._layers import StridedConv as StridedConv
from explore_viz.learn._layers import apply_mask as apply_mask
from explore_viz.learn._layers import cell_codes as cell_codes
from explore_viz.learn._layers import coarse_from_codes as coarse_from_codes
from explore_viz.learn._layers import coarse_planes as coarse_planes
from explore_viz.learn._layers import conv_out as conv_out
from explore_viz.learn._layers import egocentric_crop as egocentric_crop
from explore_viz.learn._layers import init_layer as init_layer
from explore_viz.learn._layers import local_planes as local_planes
from explore_viz.learn._layers import own_positions as own_positions
from explore_viz.learn._layers import plane_table as plane_table

ARCHS = ("paper", "compact", "geodesic", "geodesic_small", "assigned_small", "general")
GEODESIC_ARCHS = ("geodesic", "geodesic_small", "assigned_small", "general")  # GeodesicActor
# Architectures whose weights do not depend on the grid size, the team size or the ranges: one
# actor shared by every agent (parameter sharing; trained by MAPPO's update, see happo.py).
SHARED_ARCHS = ("general",)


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
    if arch == "general":
        return GeneralCritic(n_values)
    if arch in ("geodesic_small", "assigned_small"):
        return PooledCritic(grid_size, n_values, n_agents)
    return CompactCritic(grid_size, n_values, n_agents)


def n_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
