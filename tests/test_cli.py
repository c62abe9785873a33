"""The CLI's dispatch and its one-line errors."""

from __future__ import annotations

import subprocess
import sys

from explore_viz.cli import main


def test_no_command_prints_usage_and_fails(capsys):
    assert main([]) == 2
    assert "usage: explore-viz" in capsys.readouterr().out


def test_help_succeeds(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("serve", "train", "evaluate", "simulate", "record", "bench"):
        assert name in out


def test_unknown_command_is_one_line(capsys):
    assert main(["fly"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["explore-viz: error: unknown command 'fly'; choose one of serve, train, evaluate, sweep, simulate, record, bench"]


def test_unknown_benchmark_is_one_line(capsys):
    assert main(["bench", "warp"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_console_script_runs_as_a_module():
    r = subprocess.run([sys.executable, "-m", "explore_viz.cli", "fly"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr


def test_repeated_policy_flags_collect_their_values():
    from explore_viz.cli import _merge_repeated

    argv = ["--policy", "a", "--episodes", "3", "--policy", "b", "c", "--policy=d"]
    assert _merge_repeated(argv, "--policy") == ["--episodes", "3", "--policy", "a", "b", "c", "d"]
    assert _merge_repeated(["--seed", "1"], "--policy") == ["--seed", "1"]
