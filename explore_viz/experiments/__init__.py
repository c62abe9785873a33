"""Experiments built on the learning algorithm (explore_viz.learn): training runs, evaluation on
seeded test arenas, episodes, sweeps (Ray Tune), env grids and sweeps, Pareto fronts, result files
and the paper's tables. Import the submodules directly, e.g.
``from explore_viz.experiments.evaluate import run_evaluate`` (this package imports nothing eagerly)."""
