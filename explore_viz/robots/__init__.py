"""TurtleBot3 Burger world: pymunk physics, LDS-01 laser, occupancy mapping, the paper's
Algorithms 3-5 (§5.3) without ROS."""

from explore_viz.robots.env import SimConfig, TurtleBotEnv
from explore_viz.robots.world import (
    Box,
    World,
    load_world,
    rasterize,
    save_world,
    shipped_worlds,
    validate_world,
    world_from_dict,
    world_to_arena,
)

__all__ = ["Box", "SimConfig", "TurtleBotEnv", "World", "load_world", "rasterize", "save_world",
           "shipped_worlds", "validate_world", "world_from_dict", "world_to_arena"]
