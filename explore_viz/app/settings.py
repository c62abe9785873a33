"""The ranges of the app's settings, checked on the server whatever the browser sent."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from explore_viz.errors import UserError

SPEED_RANGE = (0.5, 240.0)  # steps per second while playing (the slider offers 1-60)
SCENE_HZ_RANGE = (1.0, 60.0)  # 3-D scene redraws per second while playing (slider and --scene-hz)
SEED_LIMIT = 2**32  # seeds are 0 .. SEED_LIMIT - 1 (numpy needs >= 0, torch < 2**64)
BRUSH_MAX = 7  # the brush slider's largest square (cells)


def _in_range(value: Any, lo: float, hi: float) -> float | None:
    """`value` as a float when it is a number in lo..hi, else None."""
    if isinstance(value, bool):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and lo <= v <= hi else None


def checked_seed(seed: Any) -> int:
    """`seed` as an int when it is a whole number in 0 .. SEED_LIMIT - 1, else UserError."""
    numeric = isinstance(seed, (int, float, np.integer, np.floating))
    v = _in_range(seed, 0, SEED_LIMIT - 1) if numeric else None
    if v is None or not v.is_integer():
        raise UserError(f"seed must be a whole number 0..{SEED_LIMIT - 1}, got {seed!r}")
    return int(seed)


def checked_speed(steps_per_s: Any) -> float:
    """`steps_per_s` as a float when it is a number in SPEED_RANGE, else UserError."""
    v = _in_range(steps_per_s, *SPEED_RANGE)
    if v is None:
        raise UserError(f"speed must be {SPEED_RANGE[0]:g}..{SPEED_RANGE[1]:g} steps per second, got {steps_per_s!r}")
    return v


def checked_whole(value: Any, what: str, lo: int, hi: int) -> int:
    """`value` as an int when it is a whole number in lo..hi (2.5, NaN, 1e12 refused), else
    UserError naming `what` and the range."""
    numeric = isinstance(value, (int, float, np.integer, np.floating))
    v = _in_range(value, lo, hi) if numeric else None
    if v is None or not v.is_integer():
        raise UserError(f"{what} must be a whole number {lo}..{hi}, got {value!r}")
    return int(v)


def checked_fraction(value: Any, what: str) -> float:
    """`value` as a float in 0..1, else UserError naming `what`."""
    v = _in_range(value, 0.0, 1.0) if isinstance(value, (int, float, np.integer, np.floating)) else None
    if v is None:
        raise UserError(f"{what} must be a number 0..1, got {value!r}")
    return v


def checked_choice(value: Any, what: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise UserError(f"{what} must be one of {', '.join(choices)}, got {value!r}")
    return str(value)


def checked_comm(cfg: Any, loss: Any, latency: Any, bandwidth: Any) -> tuple[Any, Any, Any]:
    """The comm knobs a tab sent (None: keep), checked for `cfg`: NaN, 2.5 steps or 1e12 cells
    are refused (UserError naming the knob)."""
    return (None if loss is None else checked_fraction(loss, "comm loss"),
            None if latency is None else checked_whole(latency, "comm latency (steps)", 0, cfg.max_steps),
            None if bandwidth is None else checked_whole(bandwidth, "comm bandwidth (cells, 0 = all)", 0,
                                                         cfg.grid_size**2))


def checked_length(value: Any, what: str, lo: float, hi: float) -> float:
    """A length in metres in lo..hi (box sizes), else UserError."""
    v = _in_range(value, lo, hi) if isinstance(value, (int, float, np.integer, np.floating)) else None
    if v is None:
        raise UserError(f"{what} must be {lo:g}..{hi:g} m, got {value!r}")
    return v


def checked_scene_hz(hz: Any, flag: str = "--scene-hz") -> float:
    """`hz` as a float when it is in SCENE_HZ_RANGE, else UserError naming `flag`."""
    v = _in_range(hz, *SCENE_HZ_RANGE)
    if v is None:
        lo, hi = SCENE_HZ_RANGE
        raise UserError(f"{flag} {hz!r} is not in {lo:g}..{hi:g} (3-D redraws per second while playing)")
    return v


AGENTS_RANGE = (1, 16)  # the Settings folder and serve --agents (16 distinct colours)
GRID_RANGE = (16, 128)  # cells per side (serve --grid-size)
PAPER_FREE_CELLS_PER_AGENT = 50 * 50 / 4  # the paper's configuration, where the app runs 1000 steps
APP_BASE_STEPS = 1000


def checked_range_m(value: Any, cell_size: float, grid_size: int, what: str) -> float:
    """A range in metres that is a whole number of cells (1 .. the arena's side), else UserError."""
    side = grid_size * cell_size
    v = _in_range(value, cell_size, side)
    cells = None if v is None else v / cell_size
    if cells is None or abs(cells - round(cells)) > 1e-9:
        raise UserError(f"{what} must be a whole number of {cell_size:g} m cells, {cell_size:g}..{side:g} m, "
                        f"got {value!r}")
    return round(cells) * cell_size


def app_max_steps(grid_size: int, n_agents: int) -> int:
    """The app's episode length: 1000 steps at the paper's free area per agent (50x50, 4 agents),
    growing with the area per agent (a lone agent on 128x128 needs far more), never below 1000."""
    try:
        per_agent = float(grid_size) ** 2 / max(1.0, float(n_agents))
    except (TypeError, ValueError):
        return APP_BASE_STEPS  # EnvConfig then names the bad value
    return max(APP_BASE_STEPS, int(round(APP_BASE_STEPS * per_agent / PAPER_FREE_CELLS_PER_AGENT)))
