"""``SimConfig``: everything physical about the TurtleBot3 world (the RL rules stay in ``EnvConfig``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from explore_viz.robots.controller import ControllerConfig
from explore_viz.robots.laser import LaserConfig
from explore_viz.robots.localization import ScanMatchConfig
from explore_viz.robots.mapper import MapperConfig
from explore_viz.robots.robot import BurgerSpec


@dataclass(frozen=True)
class SimConfig:
    """Everything physical about the TurtleBot3 world (the RL rules stay in ``EnvConfig``)."""

    dt: float = 0.04  # s per physics/control tick (25 Hz; a scan every 5 ticks)
    spec: BurgerSpec = field(default_factory=BurgerSpec)
    laser: LaserConfig = field(default_factory=LaserConfig)
    mapper: MapperConfig = field(default_factory=MapperConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    # A scan is integrated into the map once the robot moved or turned this much since the last
    # one (slam_toolbox's minimum_travel_distance / _heading, 0.5 m / 0.5 rad by default).
    min_travel_distance: float = 0.1
    min_travel_heading: float = 0.2
    start_yaw: float = 0.0  # rad, every robot's heading at reset (Table 4 gives none)
    clearance_margin: float = 0.1  # m beyond 2 radii under which two robots' paths conflict
    lockstep_margin: float = 0.01  # m beyond 2 radii a rotation driven in lockstep must keep
    end_on_contact: bool = True
    # Optional realism, off by default (a world file's "realism" turns it on, see ``with_realism``):
    # the mapper's pose from noisy wheel odometry, (translation m/√m, rotation rad/√rad).
    odometry_noise: tuple[float, float] = (0.0, 0.0)
    # "scan_matching": each robot's estimate (odometry corrected by registering each scan against
    # its own map) drives its mapper, its controller and its RL cell; "" keeps the above.
    localization: str = ""
    scan_match: ScanMatchConfig = field(default_factory=ScanMatchConfig)

    def __post_init__(self) -> None:
        if not 0 < self.dt <= 0.1:
            raise ValueError(f"dt must be in (0, 0.1] s, got {self.dt}")
        if self.localization not in ("", "scan_matching"):
            raise ValueError(f"localization must be '' or 'scan_matching', got {self.localization!r}")

    def with_realism(self, realism: dict[str, Any]) -> "SimConfig":
        """This config with a world file's ``realism`` block applied (``odometry_noise``:
        ``[translation, rotation]``, ``laser_dropout``: a share of beams, ``localization``:
        ``"scan_matching"``, ``loop_closure``: true or false); {} changes nothing."""
        out = self
        if "localization" in realism:
            out = dataclasses.replace(out, localization=str(realism["localization"]))
        if "loop_closure" in realism:
            out = dataclasses.replace(out, scan_match=dataclasses.replace(
                out.scan_match, loop_closure=bool(realism["loop_closure"])))
        if "odometry_noise" in realism:
            t, r = realism["odometry_noise"]
            out = dataclasses.replace(out, odometry_noise=(float(t), float(r)))
        if "laser_dropout" in realism:
            out = dataclasses.replace(out, laser=dataclasses.replace(out.laser, dropout=float(realism["laser_dropout"])))
        return out

    @property
    def scan_every(self) -> int:
        """Ticks between two scans."""
        return max(1, int(round(1.0 / (self.laser.rate_hz * self.dt))))
