"""The headline figures guarded: each shipped policy (and the two baselines) on the first 10 test
arenas (seed 0, max_steps 1000) takes exactly the per-episode n_steps of the committed results
(policies/results/episodes.csv). A change of behaviour anywhere on the path from the env to the
actors fails here."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from explore_viz.env import EnvConfig
from explore_viz.learn.evaluate import evaluate_policy, make_tasks

ROOT = Path(__file__).resolve().parents[1]
EPISODES = 10
POLICIES = ["policies/case1", "policies/case2", "policies/case3", "policies/case4", "frontier", "coordinated"]


def _committed(spec: str) -> list[int | None]:
    with open(ROOT / "policies" / "results" / "episodes.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["policy"] == spec]
    rows.sort(key=lambda r: int(r["episode"]))
    return [int(r["n_steps"]) if r["n_steps"] else None for r in rows[:EPISODES]]


@pytest.mark.parametrize("spec", POLICIES)
def test_shipped_policy_repeats_its_committed_episodes(spec: str, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)
    config = EnvConfig(max_steps=1000)
    results = evaluate_policy(spec, config, make_tasks(EPISODES, 0, None), seed=0, show_progress=False)
    assert [r.n_steps for r in results] == _committed(spec)
