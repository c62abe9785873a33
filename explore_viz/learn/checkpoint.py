"""Atomic, code-free persistence: safetensors for tensors, JSON for everything else.

Nothing here unpickles: loading a checkpoint or a policy folder never runs code.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save

from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_bytes, atomic_write_text, read_json


def save_tensors_atomic(path: str | Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # safetensors refuses shared / non-contiguous storage: hand it clean copies.
    clean = {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}
    atomic_write_bytes(path, save(clean, metadata=metadata))


def save_json_atomic(path: str | Path, data: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def load_tensors(path: str | Path) -> dict[str, torch.Tensor]:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"missing weights file: {path}")
    try:
        return load_file(str(path))
    except Exception as exc:  # corrupt / not a safetensors file
        raise UserError(f"cannot read weights {path}: {exc}") from None


def load_json(path: str | Path) -> Any:
    """Parse a JSON file; a UserError naming the file if it is missing, binary or malformed."""
    path = Path(path)
    if not path.exists():  # a FIFO or a device is refused by read_json, in words of its own
        raise UserError(f"missing file: {path}")
    try:
        return read_json(path)
    except ValueError as exc:
        raise UserError(str(exc)) from None


# --- training checkpoints ----------------------------------------------------------------------
# One file, ``<folder>/state.safetensors``: the tensors, with the JSON state in its header. It is
# written atomically, so a kill at any instant leaves the previous checkpoint or the new one.
# Checkpoints of the earlier two-file layout (the JSON state in ``state.json`` next to it) still load.

CHECKPOINT_FILE = "state.safetensors"
LEGACY_STATE_FILE = "state.json"


def has_checkpoint(folder: str | Path) -> bool:
    folder = Path(folder)
    return (folder / CHECKPOINT_FILE).is_file() or (folder / LEGACY_STATE_FILE).is_file()


def save_checkpoint(folder: str | Path, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> None:
    folder = Path(folder)
    header = {"update": str(state.get("update_idx", -1)), "state": json.dumps(state)}
    save_tensors_atomic(folder / CHECKPOINT_FILE, tensors, metadata=header)
    (folder / LEGACY_STATE_FILE).unlink(missing_ok=True)  # stale once the new file is in place


def read_checkpoint_state(folder: str | Path) -> dict[str, Any]:
    """The JSON state of the checkpoint in ``folder`` (UserError naming the problem)."""
    from safetensors import safe_open

    folder = Path(folder)
    path = folder / CHECKPOINT_FILE
    if not path.is_file():
        raise UserError(f"missing checkpoint file: {path}")
    try:
        with safe_open(str(path), "pt") as f:
            header = f.metadata() or {}
    except Exception as exc:  # corrupt / not a safetensors file
        raise UserError(f"cannot read checkpoint {path}: {exc}") from None
    if "state" in header:
        try:
            state = json.loads(header["state"])
        except json.JSONDecodeError as exc:
            raise UserError(f"checkpoint {path}: bad state ({exc})") from None
    else:  # the two-file layout
        state = load_json(folder / LEGACY_STATE_FILE)
    if not isinstance(state, dict) or "update_idx" not in state:
        raise UserError(f"checkpoint {path}: no training state in it")
    saved_update = int(header.get("update", -1))
    if saved_update != int(state["update_idx"]):
        raise UserError(f"checkpoint {folder} is inconsistent (weights of update {saved_update}, "
                        f"state of update {state['update_idx']}); delete it to start over")
    return state


def load_checkpoint(folder: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    state = read_checkpoint_state(folder)
    return load_tensors(Path(folder) / CHECKPOINT_FILE), state


# --- module weights -------------------------------------------------------------------------


def module_tensors(module: torch.nn.Module, prefix: str = "", half: bool = False) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in module.state_dict().items():
        t = v.detach()
        if half and t.is_floating_point():
            t = t.half()
        out[prefix + k] = t
    return out


def load_module_tensors(module: torch.nn.Module, tensors: dict[str, torch.Tensor], prefix: str = "", source: str = "") -> None:
    """Load tensors (float16 restored to float32) into module; a shape mismatch is a UserError."""
    own = module.state_dict()
    sub = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    missing = sorted(set(own) - set(sub))
    if missing:
        raise UserError(f"weights {source} lack {len(missing)} tensors (e.g. {missing[0]}): wrong architecture?")
    for k, v in own.items():
        if tuple(sub[k].shape) != tuple(v.shape):
            raise UserError(
                f"weights {source}: {k} has shape {tuple(sub[k].shape)}, the network expects {tuple(v.shape)}"
            )
    module.load_state_dict({k: sub[k].to(own[k].dtype) for k in own}, strict=True)


# --- optimizer state -------------------------------------------------------------------------


def optimizer_tensors(opt: torch.optim.Optimizer, prefix: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Adam-style state as tensors + the JSON-able rest (param_groups)."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    for pid, st in sd["state"].items():
        for name, val in st.items():
            t = val if torch.is_tensor(val) else torch.tensor(val)
            tensors[f"{prefix}{pid}.{name}"] = t
    return tensors, {"param_groups": sd["param_groups"]}


def load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any], prefix: str) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, val in tensors.items():
        if not key.startswith(prefix):
            continue
        pid, name = key[len(prefix):].split(".", 1)
        state.setdefault(int(pid), {})[name] = val
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


# --- RNG state ---------------------------------------------------------------------------------


def numpy_rng_state(rng: np.random.Generator) -> dict[str, Any]:
    return _jsonable(rng.bit_generator.state)


def set_numpy_rng_state(rng: np.random.Generator, state: dict[str, Any]) -> None:
    rng.bit_generator.state = state


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x
