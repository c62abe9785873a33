"""The World dropdown's choices: the grid world, and one per shipped TurtleBot3 world.

A choice is "grid", "turtlebot" (the paper's world, static/worlds/paper.json) or
"turtlebot:NAME" (static/worlds/NAME.json, e.g. "turtlebot:rooms").
"""

from __future__ import annotations

from explore_viz.app.snapshot import WORLD_GRID, WORLD_TURTLEBOT
from explore_viz.errors import UserError

PAPER_WORLD = "paper"
WORLD_NAME_SEP = ":"


def world_choice(world: str, name: str | None) -> str:
    """The dropdown entry of world kind `world` ("grid" / "turtlebot") and shipped world `name`."""
    if world != WORLD_TURTLEBOT:
        return WORLD_GRID
    if name in (None, PAPER_WORLD):
        return WORLD_TURTLEBOT
    return f"{WORLD_TURTLEBOT}{WORLD_NAME_SEP}{name}"


def shipped_world_names() -> list[str]:
    """The shipped TurtleBot3 worlds (paper first); none when robots/ cannot be imported."""
    try:
        from explore_viz.robots import TurtleBotEnv  # noqa: F401  (the choices need the simulation)
        from explore_viz.robots import shipped_worlds
    except ImportError:
        return []
    return shipped_worlds()


def available_worlds() -> list[str]:
    """Every World dropdown entry: grid, then each shipped TurtleBot3 world."""
    return [WORLD_GRID, *(world_choice(WORLD_TURTLEBOT, n) for n in shipped_world_names())]


def parse_world_choice(choice: str) -> tuple[str, str | None]:
    """("grid", None) or ("turtlebot", shipped world name); a UserError names the bad choice."""
    kind, sep, name = str(choice).strip().partition(WORLD_NAME_SEP)
    if kind == WORLD_GRID and not sep:
        return WORLD_GRID, None
    if kind == WORLD_TURTLEBOT:
        name = name.strip() if sep else PAPER_WORLD
        shipped = shipped_world_names()
        if not shipped:
            raise UserError("the TurtleBot3 simulation is not available: use the grid world")
        if name in shipped:
            return WORLD_TURTLEBOT, name
    raise UserError(f"unknown world {choice!r}: use one of {', '.join(available_worlds())}")
