"""Your own policy, from its own file (examples/my_policy.py), evaluated beside the built-in
baselines on the same seeded test arenas, then the command that compares them in the app.

    python examples/02_my_policy.py --episodes 20
"""

from __future__ import annotations

import argparse
from pathlib import Path

from explore_viz.cli import main as explore_viz

HERE = Path(__file__).resolve().parent
MINE = f"{HERE / 'my_policy.py'}:NearestUnknown"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--grid-size", type=int, default=50)
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=Path("examples-out/02_my_policy"))
    args = parser.parse_args(argv)

    code = explore_viz(["evaluate", "--policy", MINE, "--policy", "frontier", "--policy", "random",
                        "--episodes", str(args.episodes), "--max-steps", str(args.max_steps),
                        "--env", f"grid_size={args.grid_size}", "--out", str(args.out)])
    if code:
        return code
    print(f"\nresults and plots in {args.out}/ (results.md, steps.png, coverage.png)")
    print("compare them live in the browser (your code is taken only from this command line):")
    print(f"  explore-viz serve --policy {MINE} --compare {MINE},frontier")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
