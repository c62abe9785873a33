"""Evaluation results depend only on the seed and the episode index (blocks), however spread."""

from __future__ import annotations

from dataclasses import asdict

import pytest
import torch

from ray_helpers import ray_temp_dir, stale_cluster_file  # noqa: F401 (a fixture)

from explore_viz.env import EnvConfig
from explore_viz.learn.evaluate import EVAL_BLOCK, block_seed, evaluate_policy, make_tasks
from explore_viz.learn.networks import build_actor
from explore_viz.learn.policy import save_policy_folder

CFG = EnvConfig(grid_size=12, n_agents=2, max_steps=25)


@pytest.fixture(scope="module")
def network_folder(tmp_path_factory):
    torch.manual_seed(3)  # random weights: a stochastic policy whose samples matter
    actors = [build_actor("compact", 12) for _ in range(2)]
    return str(save_policy_folder(tmp_path_factory.mktemp("pol") / "net", actors, "compact", CFG))


def rows(results):
    return [asdict(r) for r in results]


def test_block_seed_depends_on_seed_and_block_only() -> None:
    assert block_seed(0, 1) == block_seed(0, 1)
    assert len({block_seed(s, b) for s in range(3) for b in range(3)}) == 9


@pytest.mark.parametrize("spec", ["frontier", "random", "network"])
def test_result_does_not_depend_on_workers_num_envs_or_episode_count(spec, network_folder) -> None:
    spec = network_folder if spec == "network" else spec
    tasks = make_tasks(EVAL_BLOCK + 3, 0, None)  # two blocks, the second one partial
    one = rows(evaluate_policy(spec, CFG, tasks, seed=0, num_envs=10, workers=1, show_progress=False))
    assert rows(evaluate_policy(spec, CFG, tasks, seed=0, num_envs=3, workers=1, show_progress=False)) == one
    assert rows(evaluate_policy(spec, CFG, tasks, seed=0, num_envs=10, workers=2, show_progress=False)) == one
    # fewer episodes: the first three are the same episodes (old code: a 3-slot batch, other draws)
    assert rows(evaluate_policy(spec, CFG, tasks[:3], seed=0, show_progress=False)) == one[:3]
    # the episodes are not all the same (the comparison above could not pass by accident)
    assert len({(r["steps_run"], r["final_coverage"], r["d_shared"]) for r in one}) > 1


def test_evaluate_ray_equals_workers_2(network_folder, ray_temp_dir) -> None:
    """Also: a stale cluster file (an earlier `ray start`'s) is not joined (evaluate --ray's connect)."""
    pytest.importorskip("ray")
    from explore_viz.learn import ray_cluster

    stale_cluster_file(ray_temp_dir)
    tasks = make_tasks(EVAL_BLOCK + 2, 1, None)
    two = rows(evaluate_policy(network_folder, CFG, tasks, seed=1, workers=2, show_progress=False))
    ray_cluster.connect(None, num_cpus=2)
    try:
        on_ray = rows(evaluate_policy(network_folder, CFG, tasks, seed=1, use_ray=True, show_progress=False))
    finally:
        ray_cluster.disconnect()
    assert on_ray == two
