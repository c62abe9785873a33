"""The grid step in phases over one bundle (#29): a core that replaces only the physical phase
gets the grid world's links, exchange, masks and rewards; a step's outputs are the caller's to keep."""

from __future__ import annotations

import numpy as np

from explore_viz.env.config import EnvConfig
from explore_viz.env.core import BatchedExplorationEnv
from explore_viz.env.grid import COMM, STAY, UNKNOWN

OPEN = np.zeros((12, 12), dtype=np.uint8)  # no obstacle


class Teleporting(BatchedExplorationEnv):
    """A world whose physics puts agent 1 beside agent 0 at its first step, detecting nothing."""

    full_transmission = True  # agent 1 jumps across the arena

    def move_and_detect(self) -> None:
        out = self.step_arrays
        out.old_positions[:] = self.positions
        self.positions[0, 1] = self.positions[0, 0] + (0, 1)
        out.collided[:] = False
        out.discovered[:] = 0
        out.discovered_free[:] = 0


def test_a_core_that_replaces_only_the_physical_phase_gets_the_shared_rules() -> None:
    # Agents 0 and 1 start 10 cells apart (comm_pad 2: out of range); after the teleport they are
    # neighbours, both take comm: linked, and each learns the other's 5x5 detection window
    # as detected at the reset (the windows do not overlap).
    cfg = EnvConfig(grid_size=12, n_agents=2, comm_range=1.0)  # detection pad 2, comm pad 2
    env = Teleporting(cfg, num_envs=1, autoreset=False)
    env.reset(arenas=[OPEN], starts=[[(1, 1), (1, 11)]])
    before = (env.maps[0, :, 1] != UNKNOWN).sum(axis=(1, 2)).tolist()
    assert before == [16, 12]  # windows clipped by the arena's edge
    _, _, rewards, _, _, info = env.step(np.array([[COMM, COMM]]))
    assert env.links[0].tolist() == [[False, True], [True, False]]
    assert info["exchange"][0].tolist() == [[False, True], [True, False]]
    assert info["comm_gain"][0].tolist() == [12, 16]
    assert int(env.d_shared[0]) == 28
    assert (env.maps[0, 0, 2] == 3).sum() == 1 and env.maps[0, 0, 2, 1, 2] == 2  # own cell, the linked agent
    assert env.maps[0, 1, 2, 1, 11] == 0  # agent 1's old square cleared
    assert (rewards[0] > 0).all()  # case 4: r_com rewards the gain


def test_a_step_hands_out_copies_the_next_step_does_not_touch() -> None:
    cfg = EnvConfig(grid_size=12, n_agents=2, comm_range=1.0)
    env = BatchedExplorationEnv(cfg, num_envs=1, autoreset=False)
    env.reset(arenas=[OPEN], starts=[[(5, 2), (5, 6)]])
    _, _, rewards, _, _, info = env.step(np.array([[2, 6]]))  # towards each other: both discover
    kept = {"rewards": rewards.copy(), "discovered": info["discovered"].copy(),
            "collided": info["collided"].copy(), "r_exp": info["reward_terms"]["r_exp"].copy()}
    env.step(np.array([[STAY, STAY]]))  # discovers nothing
    assert (rewards == kept["rewards"]).all() and (info["discovered"] == kept["discovered"]).all()
    assert (info["collided"] == kept["collided"]).all()
    assert (info["reward_terms"]["r_exp"] == kept["r_exp"]).all()
    assert kept["discovered"][0].tolist() == [5, 5]
