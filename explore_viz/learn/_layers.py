"""Building blocks the architectures of ``networks.py`` share: HARL's layer init, action
masking, strided convs, and compact's cell codes (one code per cell, every plane a table lookup)
with its egocentric crop and coarse global summary."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

N_ACTIONS = 10  # fixed by the action space (8 moves, stay, comm)
MASKED_LOGIT = -1e8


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
