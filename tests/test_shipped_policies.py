"""The trained policies shipped in policies/: what their folders say, that it agrees with the
results tables (docs/results.md, policies/results/results.md, the README's short one), and that
they load and act within the action mask."""

from __future__ import annotations

from pathlib import Path

import pytest
from safetensors import safe_open

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.learn.policy import load_policy, read_policy_meta

ROOT = Path(__file__).resolve().parents[1]
CASES = (1, 2, 3, 4)
PAPER_FIELDS = ("grid_size", "cell_size", "n_agents", "detection_range", "comm_range",
                "r_rep", "r_bou", "r_col", "r_ndi", "r_exp", "coverage_target", "use_action_mask")


def _table_row(markdown: str, policy: str) -> list[str]:
    rows = [line for line in markdown.splitlines() if line.startswith(f"| {policy} |")]
    assert len(rows) == 1, f"{policy}: {len(rows)} rows in the table"
    return [c.strip() for c in rows[0].strip("|").split("|")]


@pytest.mark.parametrize("case", CASES)
def test_folder_states_its_case_training_and_paper_parameters(case: int) -> None:
    meta = read_policy_meta(ROOT / "policies" / f"case{case}")
    assert meta["study_case"] == case and meta["env_config"]["study_case"] == case
    paper = EnvConfig(study_case=case).to_dict()
    for key in PAPER_FIELDS:
        assert meta["env_config"][key] == paper[key], key
    training = meta["training"]
    assert f"--case {case}" in training["command"]
    assert isinstance(training["seed"], int) and training["updates"] > 0
    assert 0 < training["wall_clock_s"] <= 2 * 3600  # each case trains in at most ~2 h here


@pytest.mark.parametrize("case", CASES)
def test_shipped_evaluation_is_the_docs_table(case: int) -> None:
    """policy.json's evaluation, the results tables of docs/results.md, policies/results/results.md
    and the README: one run."""
    summary = read_policy_meta(ROOT / "policies" / f"case{case}")["evaluation"]["summary"]
    assert summary["episodes"] == 100
    name = f"policies/case{case}"
    for doc in ((ROOT / "docs" / "results.md").read_text(), (ROOT / "policies" / "results" / "results.md").read_text()):
        row = _table_row(doc, name)
        assert float(row[1]) == pytest.approx(summary["n_steps_mean"], abs=0.006)
        assert float(row[3]) == pytest.approx(summary["jaccard_mean"], abs=0.0006)
        assert float(row[7]) == pytest.approx(summary["robustness"], abs=0.006)
    row = _table_row((ROOT / "README.md").read_text(), name)  # policy | steps to 90 % | J | robustness
    assert float(row[1]) == pytest.approx(summary["n_steps_mean"], abs=0.051)
    assert float(row[2]) == pytest.approx(summary["jaccard_mean"], abs=0.0006)
    assert float(row[3]) == pytest.approx(summary["robustness"], abs=0.006)


@pytest.mark.parametrize("case", CASES)
def test_weights_are_half_on_disk_float32_loaded_and_act_within_the_mask(case: int) -> None:
    folder = ROOT / "policies" / f"case{case}"
    with safe_open(str(folder / "agent_0.safetensors"), framework="pt") as f:
        dtypes = {str(f.get_tensor(k).dtype) for k in f.keys()}
    assert dtypes == {"torch.float16"}
    cfg = EnvConfig(study_case=case)
    policy = load_policy(str(folder), cfg, seed=0)
    assert all(p.dtype.is_floating_point and str(p.dtype) == "torch.float32"
               for actor in policy.actors for p in actor.parameters())
    env = ExplorationEnv(cfg)
    obs, _ = env.reset(seed=3)
    starts = dict(env.positions)
    for _ in range(25):
        actions = policy.act(obs)
        for agent, action in actions.items():
            assert obs[agent]["action_mask"][action] == 1, (agent, action)
        obs, _, terms, truncs, _ = env.step(actions)
        if any(terms.values()) or any(truncs.values()):
            break
    assert any(tuple(env.positions[a]) != tuple(starts[a]) for a in env.possible_agents)  # they went somewhere
