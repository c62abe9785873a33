"""Cached input encodings and device placement for any actor or critic module.

A network may split its forward pass in two (the compact networks do):

* ``encode(x) -> tensor or tuple of tensors`` — the weight-free part (egocentric crop, one-hot
  codes, summaries): a pure function of the observation, so the trainer computes it once per
  update instead of once per epoch and minibatch;
* ``forward_encoded(encoded, *rest)`` — the rest, with ``forward(x, *rest) ==
  forward_encoded(encode(x), *rest)``.

A network without them is used as is (its encoding is the input itself), so every architecture
trains through the same code.
"""

from __future__ import annotations

from typing import Any, Union

import torch
from torch import nn

Encoded = Union[torch.Tensor, tuple[torch.Tensor, ...]]
DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when present, else CPU; ``cuda`` without a GPU is a clear error."""
    if name not in DEVICES:
        raise ValueError(f"--device must be one of {', '.join(DEVICES)}, got {name!r}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available (use --device cpu or auto)")
    return torch.device(name)


def module_device(module: nn.Module) -> torch.device:
    for p in module.parameters():
        return p.device
    return torch.device("cpu")


def memory_size(module: nn.Module) -> int:
    """Width of the actor's memory input (memory.py); 0 for a memoryless network."""
    return int(getattr(module, "memory_size", 0))


def comm_phases(module: nn.Module) -> int:
    """The period of the actor's comm clock (memory.py); the baselines' period for any other."""
    from explore_viz.learn.memory import COMM_PHASES

    return int(getattr(module, "comm_phases", COMM_PHASES))


def encode(module: nn.Module, x: torch.Tensor, memory: torch.Tensor | None = None) -> Encoded:
    """The module's weight-free encoding of ``x``; ``memory`` [B, memory_size] joins it for an
    actor with memory (None there: every agent's clock at its episode start)."""
    fn = getattr(module, "encode", None)
    if fn is None:
        return x
    return fn(x, memory) if memory_size(module) else fn(x)


def forward_encoded(module: nn.Module, encoded: Encoded, *rest: Any) -> torch.Tensor:
    fn = getattr(module, "forward_encoded", None)
    return module(encoded, *rest) if fn is None else fn(encoded, *rest)


def take(encoded: Encoded, idx: Any) -> Encoded:
    """Rows ``idx`` of an encoding (a tensor or a tuple of tensors)."""
    return encoded[idx] if isinstance(encoded, torch.Tensor) else tuple(t[idx] for t in encoded)


def cat(parts: list[Encoded]) -> Encoded:
    if isinstance(parts[0], torch.Tensor):
        return torch.cat(parts)
    return tuple(torch.cat([p[j] for p in parts]) for j in range(len(parts[0])))


@torch.no_grad()
def encode_all(module: nn.Module, x: torch.Tensor, chunk: int, memory: torch.Tensor | None = None) -> Encoded:
    """``encode`` of a large (CPU) batch in chunks, each moved to the module's device first."""
    device = module_device(module)
    return cat([encode(module, x[i:i + chunk].to(device), None if memory is None else memory[i:i + chunk].to(device))
                for i in range(0, x.shape[0], chunk)])
