"""`--help` as a user reads it: each default said once, no type noise, the built-in policies named,
the study case called --case everywhere, and `--version`."""

from __future__ import annotations

import re
import subprocess
import sys
from importlib import metadata

import pytest

from explore_viz import __version__
from explore_viz.cli import COMMANDS, main

ENTRY = re.compile(r"^\s*(-h|--[a-z])")  # a line that starts an option's entry


def _help(command: str) -> str:
    """The text `explore-viz COMMAND --help` prints, box drawing removed, in a wide terminal."""
    env = {"COLUMNS": "200", "PATH": "/usr/bin:/bin", "PYTHONPATH": ":".join(sys.path)}
    done = subprocess.run([sys.executable, "-m", "explore_viz.cli", command, "--help"], capture_output=True,
                          text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    return "\n".join(line.strip().strip("│╭╮╰╯─").strip() for line in done.stdout.splitlines())


def _entries(text: str) -> dict[str, str]:
    """Each option's entry (its flags and its description, lines joined), by its first flag."""
    entries: dict[str, str] = {}
    current = None
    lines = text.splitlines()
    for line in lines[lines.index("options") + 1:]:  # the box's title line
        if ENTRY.match(line):
            current = line.split()[0].rstrip(",")
            entries[current] = line
        elif current and line:
            entries[current] += " " + line
    return entries


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_says_each_default_once_without_type_noise(command: str) -> None:
    text = _help(command)
    assert "(default: None)" not in text and "{None}|" not in text
    entries = _entries(text)
    assert len(entries) >= 5, entries
    for flag, entry in entries.items():
        assert entry.count("default") <= 1, entry
        assert entry.count("(repeatable)") <= 1, entry
        described = re.sub(r"\(default: [^)]*\)|\(required\)", "", entry).split()
        words = [w for w in described if not w.startswith("-") and not re.fullmatch(r"[A-Z0-9_.,\[\]{}|=]+", w)]
        assert words, f"{flag} has no description: {entry}"


def test_serve_help_names_every_built_in_policy_and_calls_the_case_case() -> None:
    entries = _entries(_help("serve"))
    for name in ("frontier", "coordinated", "random", "manual"):
        assert name in entries["--policy"], name
    assert "--study-case" in entries["--case"]  # the old spelling still works ...
    assert "--study-case" not in "".join(e for k, e in entries.items() if k != "--case")


def test_study_case_spellings_parse_to_one_field() -> None:
    import tyro

    from explore_viz.app.serve_args import ServeArgs

    assert tyro.cli(ServeArgs, args=["--case", "2"]).study_case == 2
    assert tyro.cli(ServeArgs, args=["--study-case", "3"]).study_case == 3


def test_train_help_starts_with_case_and_out_and_their_descriptions() -> None:
    entries = _entries(_help("train"))
    flags = list(entries)
    assert flags[1:3] == ["--case", "--out"], flags[:4]  # after -h
    assert "study case" in entries["--case"].lower()
    assert "(default: runs/caseK" in entries["--out"] and "policy folder" in entries["--out"]
    assert "(default: assigned_small)" in entries["--arch"]
    assert "2 cores" not in entries["--threads"]
    assert flags.index("--seed") < flags.index("--arch") < flags.index("--gamma")


def test_train_out_follows_the_case() -> None:
    import tyro

    from explore_viz.learn.train import TrainArgs

    assert str(tyro.cli(TrainArgs, args=["--case", "2"]).out) == "runs/case2"
    assert str(tyro.cli(TrainArgs, args=[]).out) == "runs/case4"
    assert str(tyro.cli(TrainArgs, args=["--case", "2", "--out", "elsewhere"]).out) == "elsewhere"
    assert TrainArgs().arch == "assigned_small"


def test_version_is_the_package_version(capsys) -> None:
    assert main(["--version"]) == 0
    try:
        expected = metadata.version("explore-viz")
    except metadata.PackageNotFoundError:
        expected = __version__
    assert capsys.readouterr().out.strip() == f"explore-viz {expected}"
