"""Modules that moved keep their old import path as an alias of the same module (explore_viz/moved.py)."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from explore_viz.moved import MOVED

PACKAGE = Path(__file__).resolve().parents[1] / "explore_viz"


@pytest.mark.parametrize("old", sorted(MOVED))
def test_an_old_path_is_the_new_module(old: str) -> None:
    module = importlib.import_module(old)
    assert module is importlib.import_module(MOVED[old])
    assert module.__name__ == MOVED[old] and module.__spec__.name == MOVED[old]  # its own name and file kept
    assert module.__file__ == str(PACKAGE.joinpath(*MOVED[old].split(".")[1:])) + ".py"
    assert not PACKAGE.joinpath(*old.split(".")[1:]).with_suffix(".py").exists()  # no shim file


def test_old_paths_in_a_fresh_process() -> None:
    # first import through the old path, as a script would: names, private names and patching all reach the module
    code = ("from explore_viz.learn import evaluate; from explore_viz.learn.train import TrainArgs, run_train; "
            "import explore_viz.experiments.evaluate as e, explore_viz.experiments.train as t; "
            "from explore_viz.learn.evaluate import _FLAG_OF_FIELD; "
            "evaluate.marker = 1; assert e.marker == 1 and t.TrainArgs is TrainArgs; "
            "from explore_viz.env.bench import bench_env; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_an_unknown_submodule_is_still_not_found() -> None:
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("explore_viz.learn.no_such_module")
