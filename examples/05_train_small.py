"""A small HAPPO training run (seconds, not hours), then the trained policy evaluated against the
frontier baseline on the same arenas. Scale --episodes, --grid-size and --agents up for real runs
(the shipped policies: 50x50, 4 agents, thousands of episodes).

    python examples/05_train_small.py --episodes 40
"""

from __future__ import annotations

import argparse
from pathlib import Path

from explore_viz.cli import main as explore_viz


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--grid-size", type=int, default=12)
    parser.add_argument("--agents", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("examples-out/05_train_small"))
    args = parser.parse_args(argv)

    run = args.out / "policy"
    code = explore_viz(["train", "--case", "4", "--out", str(run), "--episodes", str(args.episodes),
                        "--grid-size", str(args.grid_size), "--agents", str(args.agents), "--max-steps", "50",
                        "--num-envs", "4", "--eval-episodes", "0", "--overwrite", "--no-progress"])
    if code:
        return code
    print(f"\ntrained policy in {run}/ (policy.json, agent_<k>.safetensors, train.csv, train.png)")
    return explore_viz(["evaluate", "--policy", str(run), "--policy", "frontier", "--episodes", "10",
                        "--max-steps", "200"])


if __name__ == "__main__":
    raise SystemExit(main())
