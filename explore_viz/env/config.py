"""Every constant of the grid model, with the paper's defaults (Table 3, §2–§3, §5.1)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

from explore_viz.errors import UserError

STUDY_CASES = (1, 2, 3, 4)
ARENA_GENERATORS = ("rectangles", "rooms", "mix")
# The largest arena side (cells): the one bound every command, policy.json, world and app
# setting is checked against. 1024² cells is ~1 MB per map and agent; 100,000² would be 10 GB.
MAX_GRID_SIZE = 1024


def check_study_case(case: Any, flag: str = "study case") -> int:
    """``case`` as an int when it is one of STUDY_CASES, else a UserError naming ``flag``."""
    if isinstance(case, bool) or case not in STUDY_CASES:
        listed = ", ".join(map(str, STUDY_CASES[:-1])) + f" or {STUDY_CASES[-1]}"
        raise UserError(f"{flag} must be {listed}, got {case!r}")
    return int(case)


@dataclass(frozen=True)
class EnvConfig:
    """Grid exploration environment parameters. Lengths in metres, counts in cells."""

    grid_size: int = 50  # n
    cell_size: float = 0.5  # l (m)
    n_agents: int = 4
    detection_range: float = 1.0  # r_d (m): padding 2 cells -> 5x5 window
    comm_range: float = 5.0  # r_c (m): padding 10 cells
    study_case: int = 4
    max_steps: int = 200  # paper's training episode length; evaluation uses 1000
    coverage_target: float = 0.9  # share of free cells (§5.1)
    # Reward constants (Table 3). r_ndi and r_exp are magnitudes, as in the paper.
    r_rep: float = -1.0
    r_bou: float = -1.0
    r_col: float = -10.0
    r_ndi: float = 0.2
    r_exp: float = 0.3
    # Random arenas: rectangles covering a share of cells drawn from this range.
    obstacle_density: tuple[float, float] = (0.1, 0.3)
    obstacle_size: tuple[int, int] = (1, 8)  # side lengths of rectangles, cells
    # Generated arenas: "rectangles" (above), "rooms" (walls, doors, corridors, loops: env/structured.py)
    # or "mix" (one of the two per episode, drawn from the env's seeded RNG).
    arena_generator: str = "rectangles"
    use_action_mask: bool = True  # False: every action_mask is all ones
    # Communication that can fail (docs/design.md "Extensions"); the defaults are the paper's model.
    comm_loss: float = 0.0  # probability that a direct link fails for one step, each link independently
    comm_latency: int = 0  # steps between an exchange and its maps landing in the receivers' maps
    comm_bandwidth: int = 0  # most cells a receiver gets per exchange, nearest first (0: unlimited)

    def __post_init__(self) -> None:
        if self.study_case not in STUDY_CASES:
            raise ValueError(f"study_case must be one of {STUDY_CASES}, got {self.study_case!r}")
        for name in ("grid_size", "n_agents", "max_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("cell_size", "detection_range", "comm_range"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.grid_size < 3:
            raise ValueError(f"grid_size must be at least 3, got {self.grid_size}")
        if self.grid_size > MAX_GRID_SIZE:
            raise ValueError(f"grid_size must be at most {MAX_GRID_SIZE}, got {self.grid_size}")
        if self.n_agents > self.grid_size**2 // 2:
            raise ValueError(f"n_agents={self.n_agents} does not fit a {self.grid_size}x{self.grid_size} arena")
        if not 0.0 < self.coverage_target <= 1.0:
            raise ValueError(f"coverage_target must be in (0, 1], got {self.coverage_target!r}")
        lo, hi = self.obstacle_density
        if not 0.0 <= lo <= hi < 0.9:
            raise ValueError(f"obstacle_density must be 0 <= low <= high < 0.9, got {self.obstacle_density!r}")
        smin, smax = self.obstacle_size
        if not 1 <= smin <= smax:
            raise ValueError(f"obstacle_size must be 1 <= min <= max, got {self.obstacle_size!r}")
        if self.arena_generator not in ARENA_GENERATORS:
            raise ValueError(f"arena_generator must be one of {', '.join(ARENA_GENERATORS)}, "
                             f"got {self.arena_generator!r}")
        for name in ("detection_range", "comm_range"):
            cells = getattr(self, name) / self.cell_size
            if abs(cells - round(cells)) > 1e-9:
                raise ValueError(f"{name} must be a whole number of cells ({getattr(self, name)} m / "
                                 f"{self.cell_size} m = {cells:g})")

        if not (isinstance(self.comm_loss, (int, float)) and not isinstance(self.comm_loss, bool)
                and 0.0 <= self.comm_loss <= 1.0):
            raise ValueError(f"comm_loss must be a probability in [0, 1], got {self.comm_loss!r}")
        if not _whole(self.comm_latency) or not 0 <= self.comm_latency <= self.max_steps:
            raise ValueError(f"comm_latency must be a whole number of steps in [0, max_steps={self.max_steps}], "
                             f"got {self.comm_latency!r}")
        if not _whole(self.comm_bandwidth) or self.comm_bandwidth < 0:
            raise ValueError(f"comm_bandwidth must be a whole number of cells >= 0 (0: unlimited), "
                             f"got {self.comm_bandwidth!r}")

    @property
    def detection_pad(self) -> int:
        """Detection padding in cells (r_d / l): the window is (2·pad+1)²."""
        return int(round(self.detection_range / self.cell_size))

    @property
    def comm_pad(self) -> int:
        """Communication padding in cells (r_c / l)."""
        return int(round(self.comm_range / self.cell_size))

    @property
    def e_max(self) -> int:
        """Largest discovery one unit step can make: 4·r_d/l + 1 (paper Eq. for e_max)."""
        return 4 * self.detection_pad + 1

    @property
    def agent_names(self) -> list[str]:
        return [f"agent_{k}" for k in range(self.n_agents)]

    def replace(self, **changes: Any) -> "EnvConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["obstacle_density"] = list(self.obstacle_density)
        d["obstacle_size"] = list(self.obstacle_size)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EnvConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown EnvConfig fields: {sorted(unknown)}")
        kwargs = dict(d)
        for key in ("obstacle_density", "obstacle_size"):
            if key in kwargs:
                kwargs[key] = tuple(kwargs[key])
        return cls(**kwargs)


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def parse_env_overrides(items: Sequence[str], several: bool = False) -> dict[str, Any]:
    """``["key=value", ...]`` (``--env`` on the command line) -> ``{field: value}`` typed like the
    EnvConfig field; with ``several`` each item may list values ``key=v1,v2`` and every value is a
    list. Tuple fields take ``low:high``. Unknown keys and unparsable values raise UserError
    naming the key; range checks are EnvConfig's (ValueError)."""
    from explore_viz.errors import UserError

    defaults = {f.name: getattr(EnvConfig(), f.name) for f in dataclasses.fields(EnvConfig)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = str(item).partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not text.strip():
            raise UserError(f"--env {item!r}: expected key=value")
        if key not in defaults:
            raise UserError(f"--env {key}: not an EnvConfig field (choose from {', '.join(defaults)})")
        texts = text.split(",") if several else [text]
        try:
            values = [_parse_value(defaults[key], t.strip()) for t in texts]
        except ValueError:
            raise UserError(f"--env {key}={text}: expected {_type_name(defaults[key])}") from None
        out[key] = values if several else values[0]
    return out


def _parse_value(default: Any, text: str) -> Any:
    if isinstance(default, bool):
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(text)
    if isinstance(default, int):
        return int(text)
    if isinstance(default, float):
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(text)
        return value
    if isinstance(default, tuple):
        parts = text.split(":")
        if len(parts) != len(default):
            raise ValueError(text)
        return tuple(_parse_value(d, p.strip()) for d, p in zip(default, parts))
    if isinstance(default, str):  # e.g. arena_generator; EnvConfig checks the name
        return text
    raise ValueError(text)


def _type_name(default: Any) -> str:
    if isinstance(default, bool):
        return "true or false"
    if isinstance(default, tuple):
        return ":".join(_type_name(d) for d in default)
    return {int: "an integer", float: "a number"}.get(type(default), type(default).__name__)
