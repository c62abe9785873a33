"""Modules that moved keep their old import path: the old name is an alias of the very same module.

The rule (docs/design.md, "Layout"): code inside explore_viz imports the new path; the old one stays
for scripts, notebooks and docs written against it. ``import explore_viz.learn.train`` and
``from explore_viz.learn import evaluate`` give the module object of ``explore_viz.experiments.train``
and ``explore_viz.experiments.evaluate``, so a ``monkeypatch.setattr`` through the old path patches
the module the code runs. No file stands at an old path: an alias is a line of ``MOVED``, not a shim.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
from types import ModuleType

_EXPERIMENTS = ("train", "evaluate", "episodes", "env_resolution", "env_sweep", "env_grid", "sweep",
                "sweep_progress", "ray_cluster", "pareto", "paper", "results")

# old dotted name -> where the module lives now
MOVED: dict[str, str] = {
    **{f"explore_viz.learn.{name}": f"explore_viz.experiments.{name}" for name in _EXPERIMENTS},
    "explore_viz.learn.bench": "explore_viz.bench.learn",
    "explore_viz.learn.bench_features": "explore_viz.bench.features",
    "explore_viz.learn.bench_sweep": "explore_viz.bench.sweep",
    "explore_viz.env.bench": "explore_viz.bench.env",
    "explore_viz.robots.bench": "explore_viz.bench.robots",
    "explore_viz.app.bench": "explore_viz.bench.app",
    "explore_viz.record.bench": "explore_viz.bench.record",
}

MOVED_FROM: dict[str, str] = {new: old for old, new in MOVED.items()}


class MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds an old name of ``MOVED`` and loads it as the module at its new name."""

    def __init__(self) -> None:
        self._own_specs: dict[str, importlib.machinery.ModuleSpec] = {}

    def find_spec(self, fullname: str, path=None, target=None) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        module = importlib.import_module(MOVED[spec.name])
        self._own_specs[spec.name] = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        # the module ran when it was imported under its new name; the import system has just set its
        # __spec__ to the alias's: give it back its own, so that it still names its own file and name
        module.__spec__ = self._own_specs.pop(MOVED_FROM[module.__name__])


def install() -> None:
    """Put the finder on ``sys.meta_path`` once (``import explore_viz`` calls it)."""
    if not any(isinstance(finder, MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())
