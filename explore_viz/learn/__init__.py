"""Learning: networks (paper / compact), HAPPO, baselines (frontier / random), policy folders,
checkpoints, training and evaluation. Import the submodules directly, e.g.
``from explore_viz.learn.policy import load_policy`` (this package imports nothing eagerly, so
``import explore_viz.learn`` stays cheap)."""
