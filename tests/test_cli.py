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


def test_a_bad_value_is_one_line_in_a_real_run():
    r = subprocess.run([sys.executable, "-m", "explore_viz.cli", "evaluate", "--episodes", "abc"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == ["explore-viz: error: --episodes: invalid literal for int() with base 10: 'abc'; "
                                     "see explore-viz evaluate --help"]


def test_help_keeps_tyros_box(capsys):
    import pytest

    with pytest.raises(SystemExit) as exit_:
        main(["evaluate", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "usage: explore-viz evaluate" in out and "--episodes INT" in out and "(default: 100)" in out


def test_parse_error_box_to_one_line():
    from explore_viz.cli import parse_error_line

    wrapped = ("╭─ Unrecognized options ──────────╮\n"
               "│ Unrecognized options: --bogus,  │\n"
               "│ --other, 1                      │\n"
               "│ ─────────────────────────────── │\n"
               "│ Perhaps you meant:              │\n"
               "│     --episodes INT              │\n"
               "│         (default: 100)          │\n"
               "│ ─────────────────────────────── │\n"
               "│ For full helptext, run x --help │\n"
               "╰─────────────────────────────────╯\n")
    assert parse_error_line(wrapped) == "Unrecognized options: --bogus, --other, 1 (did you mean --episodes?)"
    value = ("╭─ Value error ─────────────────────────╮\n"
             "│ \x1b[1mError parsing --seed:\x1b[0m bad value 'x' │\n"
             "│ ───────────────────────────────────── │\n"
             "│ Argument helptext:                    │\n"
             "╰───────────────────────────────────────╯\n")
    assert parse_error_line(value) == "--seed: bad value 'x'"
    assert parse_error_line("") == "bad arguments"


def test_negative_seed_is_refused_for_every_command(capsys):
    # checked once the arguments are parsed, before any command starts its work
    for command in ("serve", "train", "evaluate", "simulate", "record"):
        argv = [command, "--seed", "-1"] + (["--policy", "random", "--out", "x.rrd"] if command == "record" else [])
        assert main(argv) == 2, command
        assert capsys.readouterr().err.strip() == "explore-viz: error: --seed must be a non-negative integer, got -1"
