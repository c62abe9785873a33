"""Fair comparisons by construction (issue #32): one environment for every policy of a comparison,
resolved from the command line and the policy folders; disagreements refused or named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from explore_viz.cli import main
from explore_viz.env import EnvConfig
from explore_viz.errors import UserError
from explore_viz.learn import env_resolution
from explore_viz.learn.env_resolution import Span, TrainedUnder, resolve, running_note
from explore_viz.learn.networks import build_actor
from explore_viz.learn.policy import save_policy_folder
from explore_viz.learn.results import read_environments

SMALL = EnvConfig(grid_size=12, n_agents=2)
COMMON = ["--episodes", "2", "--max-steps", "60", "--num-envs", "2"]


def _folder(path: Path, config: EnvConfig) -> str:
    save_policy_folder(path, [build_actor("compact", config.grid_size) for _ in range(config.n_agents)],
                       "compact", config)
    return str(path)


@pytest.fixture()
def lossy_pair(tmp_path: Path) -> tuple[str, str]:
    """Two folders that differ only in comm_loss (0 and 0.2)."""
    return _folder(tmp_path / "plain", SMALL), _folder(tmp_path / "lossy", SMALL.replace(comm_loss=0.2))


def test_folders_that_differ_in_comm_loss_are_refused_in_one_line_naming_both_values(lossy_pair, capsys):
    plain, lossy = lossy_pair
    assert main(["evaluate", "--policy", plain, lossy, *COMMON]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "comm_loss" in err and f"{plain} 0," in err and f"{lossy} 0.2" in err and "--env comm_loss=" in err


def test_env_settles_it_and_the_header_names_who_runs_outside_its_training(lossy_pair, tmp_path, capsys):
    plain, lossy = lossy_pair
    out = tmp_path / "res"
    assert main(["evaluate", "--policy", plain, lossy, "frontier", *COMMON, "--env", "comm_loss=0",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    table = printed[printed.index("environment (every policy)"):]
    header, rows = table.split("policy ", 1)[0], table.split("policy ", 1)[1]
    assert f"! {lossy} runs outside its training condition: trained with comm_loss 0.2, running at 0" in header
    assert f"! {plain} " not in header and "! frontier" not in header and "frontier" in rows
    data = json.loads((out / "results.json").read_text())
    assert data["env_config"]["comm_loss"] == 0.0
    assert data["environments"][lossy]["note"] == "trained with comm_loss 0.2, running at 0"
    assert data["environments"][lossy]["outside_training"] == [{"field": "comm_loss", "trained": "0.2", "running": 0.0}]
    records = data["environments"]
    assert records[plain]["outside_training"] == [] and records["frontier"]["study_case"] is None
    assert {k: c.comm_loss for k, c in read_environments(out).items()} == {plain: 0.0, lossy: 0.0, "frontier": 0.0}
    assert "trained with comm_loss 0.2, running at 0" in (out / "results.md").read_text()


def test_agreeing_folders_give_their_condition_to_every_policy_baselines_included(tmp_path) -> None:
    a = _folder(tmp_path / "a", SMALL.replace(comm_loss=0.2, study_case=1, r_col=-5.0))
    b = _folder(tmp_path / "b", SMALL.replace(comm_loss=0.2, study_case=3))
    c = resolve([a, b, "frontier"], command={"max_steps": 77})
    assert c.config.comm_loss == 0.2 and c.config.grid_size == 12 and c.config.max_steps == 77
    assert c.outside == {}
    # the study case and the reward constants change no dynamics: each keeps its own
    assert (c.environments[a].study_case, c.environments[a].r_col) == (1, -5.0)
    assert (c.environments[b].study_case, c.environments[b].r_col) == (3, -10.0)
    assert c.environments["frontier"] == c.config and c.config.study_case == 4  # the cases differ: the default
    assert all(e.replace(study_case=4, r_col=-10.0) == c.config for e in c.environments.values())
    # --case sets every policy's
    forced = resolve([a, b], command={"max_steps": 77, "study_case": 2})
    assert {e.study_case for e in forced.environments.values()} == {2}


def test_study_cases_one_to_four_resolve_each_policy_labelled_with_its_own(tmp_path) -> None:
    folders = [_folder(tmp_path / f"case{k}", SMALL.replace(study_case=k)) for k in (1, 2, 3, 4)]
    c = resolve([*folders, "random"], command={"max_steps": 1000})
    assert [c.environments[f].study_case for f in folders] == [1, 2, 3, 4]
    assert c.header()[1] == ("study case (rewards only; each policy's own, baselines 4): "
                             + ", ".join(f"{f} {k}" for f, k in zip(folders, (1, 2, 3, 4))))
    assert not any(line.startswith("!") for line in c.header())


def test_evaluation_protocol_is_the_commands_not_a_folders(tmp_path) -> None:
    mix = _folder(tmp_path / "mix", SMALL.replace(arena_generator="mix", max_steps=200))
    c = resolve([mix], command={"max_steps": 1000})
    assert (c.config.arena_generator, c.config.max_steps) == ("rectangles", 1000) and c.outside == {}


def test_a_grid_size_disagreement_names_the_field_and_a_setting_outside_every_training_marks_all(tmp_path) -> None:
    a = _folder(tmp_path / "a", SMALL)
    b = _folder(tmp_path / "b", SMALL.replace(grid_size=14))
    with pytest.raises(UserError, match=rf"disagree on grid_size \({a} 12, {b} 14\)"):
        resolve([a, b])
    c = resolve([a], settled={"comm_latency": 3})
    assert c.note(a) == "trained with comm_latency 0, running at 3"
    swept = resolve([a], settled={}, swept={"comm_loss"})
    assert swept.outside == {}  # a swept field runs off-training on purpose: not marked


def test_a_folder_that_runs_anywhere_in_a_set_agrees_with_any_value_inside_it(tmp_path, monkeypatch) -> None:
    """The general-policy hook: a span accepts every value in it, refuses one outside."""
    a = _folder(tmp_path / "a", SMALL.replace(comm_loss=0.2))
    general = _folder(tmp_path / "general", SMALL)
    meta = json.loads((Path(general) / "policy.json").read_text())
    meta["train_configs"] = {"comm_loss": [0.0, 0.2, 0.4]}
    (Path(general) / "policy.json").write_text(json.dumps(meta))
    monkeypatch.setattr(env_resolution, "training_spans",  # the hook as the general architecture fills it
                        lambda m: {k: Span.of_values(v) for k, v in m.get("train_configs", {}).items()})
    c = resolve([a, general])
    assert c.config.comm_loss == 0.2 and c.outside == {}
    c = resolve([a, general], settled={"comm_loss": 0.3})
    assert c.note(general) == "trained with comm_loss 0, 0.2 or 0.4, running at 0.3"
    trained = {a: TrainedUnder(a, SMALL.replace(comm_loss=0.6)), general: c.trained[general]}
    with pytest.raises(UserError, match=rf"disagree on comm_loss \({a} 0.6, {general} 0, 0.2 or 0.4\)"):
        resolve([a, general], trained=trained)
    assert Span.between(2, 8).contains(8) and not Span.between(2, 8).contains(9)


def test_running_note_of_a_loaded_policy_against_the_sessions_environment() -> None:
    meta = {"grid_size": 12, "n_agents": 2, "env_config": SMALL.replace(comm_loss=0.2, study_case=1).to_dict()}
    assert running_note(meta, SMALL) == "trained with comm_loss 0.2, running at 0"
    assert running_note(meta, SMALL.replace(comm_loss=0.2, study_case=3, max_steps=999)) == ""
    assert running_note(None, SMALL) == "" and running_note({}, SMALL) == ""


def test_simulate_table_resolves_one_environment_and_names_who_runs_outside(tmp_path, capsys) -> None:
    from explore_viz.robots.world import load_world

    world = tmp_path / "paper.json"
    world.write_text(json.dumps(load_world("paper").to_dict()))
    plain = _folder(tmp_path / "plain", EnvConfig(study_case=1))
    lossy = _folder(tmp_path / "lossy", EnvConfig(comm_loss=0.2, study_case=2))
    argv = ["simulate", "--setup", "1", "--policy", plain, lossy, "frontier", "--world", str(world),
            "--max-steps", "2", "--workers", "1", "--out", str(tmp_path / "table")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"comm_loss ({plain} 0, {lossy} 0.2)" in err
    assert not (tmp_path / "table").exists()  # refused before --out was made
    assert main([*argv, "--env", "comm_loss=0"]) == 0
    md = (tmp_path / "table" / "table6.md").read_text()
    assert f"! {lossy} runs outside its training condition: trained with comm_loss 0.2, running at 0" in md
    summary = json.loads((tmp_path / "table" / "table6.json").read_text())
    assert summary["study_cases"] == [1, 2, None]
    envs = summary["environments"]
    assert [envs[k]["env_config"]["comm_loss"] for k in ("plain", "lossy", "frontier")] == [0.0, 0.0, 0.0]
    assert envs["lossy"]["note"] and not envs["plain"]["note"]


def test_sweep_says_when_a_cases_trials_ran_in_different_environments(tmp_path) -> None:
    from explore_viz.learn.sweep import write_tables

    two = _folder(tmp_path / "agents=2", SMALL)
    three = _folder(tmp_path / "agents=3", SMALL.replace(n_agents=3))
    rows = [{"trial": Path(f).name, "case": 4, "seed": 0, "config": {}, "status": "done", "updates": 1, "wall_s": 1.0,
             "val_n_steps": 10.0, "val_jaccard": 0.1, "val_robustness": r, "folder": f, "error": None}
            for f, r in ((two, 1.0), (three, 0.5))]
    text = write_tables(tmp_path, {}, rows, "done")
    split = json.loads((tmp_path / "sweep.json").read_text())["not_one_environment"]
    assert split == {"4": f"the policies disagree on n_agents ({two} 2, {three} 3)"}
    assert text == (tmp_path / "sweep.md").read_text()
    assert f"case 4: agents=2 (not one environment: {split['4']})" in text
    write_tables(tmp_path, {}, rows[:1], "done")
    assert "not_one_environment" not in json.loads((tmp_path / "sweep.json").read_text())


def test_sweep_validation_runs_the_trials_condition_on_the_validation_arenas(tmp_path, monkeypatch) -> None:
    from ray import tune

    from explore_viz.learn.sweep import SweepArgs, plan, run_trial

    (trial,) = plan(SweepArgs(case=[4], seed=[0], set=["episodes=2", "grid_size=12", "agents=2", "num_envs=2",
                                                       "max_steps=20"]))
    trial["train"]["env"] = ["arena_generator=mix", "comm_loss=0.1"]
    monkeypatch.setattr(tune, "get_checkpoint", lambda: None)
    monkeypatch.setattr(tune, "report", lambda metrics, checkpoint=None: None)
    root = tmp_path / "sw"
    run_trial({"trial": trial, "sweep": {"root": str(root), "val_episodes": 2, "val_max_steps": 30}})
    ran = json.loads((root / trial["name"] / "policy.json").read_text())["evaluation"]["env_config"]
    assert (ran["arena_generator"], ran["max_steps"], ran["comm_loss"], ran["grid_size"]) == ("rectangles", 30, 0.1, 12)


def test_app_compare_marks_a_policy_trained_in_another_environment(tmp_path) -> None:
    from explore_viz.app.panels_lab import runs_html
    from explore_viz.app.session import Session

    lossy = _folder(tmp_path / "lossy", SMALL.replace(comm_loss=0.2))
    same = _folder(tmp_path / "same", SMALL)
    s = Session(policy="frontier", seed=0, grid_size=12, n_agents=2)
    assert s.snapshot().trained_note == ""  # a single run: the main readout
    s.runs.compare(["frontier", lossy, same])
    s.step()
    snap = s.snapshot()
    assert [r.trained_note for r in snap.runs] == ["", "trained with comm_loss 0.2, running at 0", ""]
    assert s.config.comm_loss == 0.0 and all(r.config.comm_loss == 0.0 for r in snap.runs)  # nothing silently changes
    text = runs_html(snap)
    assert text.count("&#9888;") == 2 and '<div data-run-note="1"' in text and "data-run-note=\"2\"" not in text
    assert "trained with comm_loss 0.2, running at 0" in text


def test_one_study_case_for_every_policy_is_said_once(tmp_path) -> None:
    a = _folder(tmp_path / "a", SMALL.replace(study_case=2))
    b = _folder(tmp_path / "b", SMALL.replace(study_case=3))
    assert resolve([a, b], command={"study_case": 1}).header()[1] == "study case (rewards only): 1, every policy"
    assert resolve(["frontier"]).header()[1] == "study case (rewards only): 4, every policy"


def test_committed_results_record_each_policys_own_environment() -> None:
    """policies/results (the README's command over cases 1-4 and the baselines): every trained
    policy ran in its own training environment, evaluation max_steps and arenas, its own case."""
    from explore_viz.learn.policy import read_policy_meta

    root = Path(__file__).resolve().parents[1]
    out = root / "policies" / "results"
    ran = read_environments(out)
    assert list(ran) == [f"policies/case{k}" for k in (1, 2, 3, 4)] + ["frontier", "coordinated", "random"]
    for k in (1, 2, 3, 4):
        own = EnvConfig.from_dict(read_policy_meta(root / "policies" / f"case{k}")["env_config"])
        assert ran[f"policies/case{k}"] == own.replace(max_steps=1000, arena_generator="rectangles")
        assert ran[f"policies/case{k}"].study_case == k
    data = json.loads((out / "results.json").read_text())
    assert all(not r["outside_training"] for r in data["environments"].values())
    shared = {k: v for k, v in data["env_config"].items() if k in env_resolution.CONDITION_FIELDS}
    assert all({k: r["env_config"][k] for k in shared} == shared for r in data["environments"].values())
    assert ("study case (rewards only; each policy's own, baselines 4): policies/case1 1, policies/case2 2, "
            "policies/case3 3, policies/case4 4") in (out / "results.md").read_text()
