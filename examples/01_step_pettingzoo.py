"""Step the PettingZoo parallel env by hand: masked-random actions until every agent is done.

    python examples/01_step_pettingzoo.py --grid-size 20 --max-steps 100
"""

from __future__ import annotations

import argparse

import numpy as np

from explore_viz.env import EnvConfig, ExplorationEnv
from explore_viz.env.grid import ACTION_NAMES


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid-size", type=int, default=50)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    env = ExplorationEnv(EnvConfig(grid_size=args.grid_size, max_steps=args.max_steps))
    observations, infos = env.reset(seed=args.seed)  # the seed draws the arena and the starts
    first = observations["agent_0"]
    print(f"{len(env.agents)} agents; observation {first['observation'].shape} {first['observation'].dtype} "
          f"(agent-specific, collaborative, transmission map), action_mask {first['action_mask'].tolist()}")
    print("actions:", ", ".join(f"{k} {name}" for k, name in enumerate(ACTION_NAMES)))

    rng = np.random.default_rng(args.seed)
    returns = dict.fromkeys(env.agents, 0.0)
    while env.agents:  # everyone ends together: coverage target reached or max_steps
        actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in observations.items()}
        observations, rewards, terminations, truncations, infos = env.step(actions)
        for a, r in rewards.items():
            returns[a] += r
    ended = "coverage target reached" if any(terminations.values()) else "max_steps"
    print(f"{env.step_count} steps ({ended}), team coverage {env.team_coverage:.1%}, "
          f"{env.d_shared} cells shared")
    for a, r in returns.items():
        print(f"  {a}: return {r:7.1f}, its collaborative map knows {env.coverage[a]:.1%} of the free cells")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
