"""The learning algorithm: networks (paper / compact / geodesic / general), features, the comm
clock, HAPPO (MAPPO with a shared actor), imitation, baselines (frontier / coordinated / random),
policy folders and files, checkpoints. What is built on it (training runs, evaluation, sweeps) is
in :mod:`explore_viz.experiments`. Import the submodules directly, e.g.
``from explore_viz.learn.policy import load_policy`` (this package imports nothing eagerly, so
``import explore_viz.learn`` stays cheap)."""
