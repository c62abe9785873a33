"""The grid exploration model: arenas, the batched core, the PettingZoo env and metrics.

Imports neither torch nor viser.
"""

from explore_viz.env import metrics
from explore_viz.env.arena import (
    Arena,
    generate_arena,
    load_arena,
    repair_connectivity,
    save_arena,
    validate_arena,
    validate_starts,
)
from explore_viz.env.config import STUDY_CASES, EnvConfig
from explore_viz.env.core import BatchedExplorationEnv
from explore_viz.env.pz_env import ExplorationEnv

__all__ = [
    "Arena", "BatchedExplorationEnv", "EnvConfig", "ExplorationEnv", "STUDY_CASES", "generate_arena",
    "load_arena", "metrics", "repair_connectivity", "save_arena", "validate_arena", "validate_starts",
]
