"""Benchmarks, one module per layer measured (``explore-viz bench env|policy|train|sweep|robots|app|record``):
env, learn (policy, train), features, sweep, robots, app, record. They sit above every layer they measure
and nothing in the package imports them but the CLI."""
