"""A ROS map_server map (the map.yaml + PGM that slam_toolbox / map_saver write): load it,
evaluate on it, save it back as a map_server pair.

This script first draws a small lab as map_saver would (0.05 m per pixel, 254 free, 0 occupied,
205 unknown around the scanned area), so it runs anywhere; point --map at your own map.yaml.

    python examples/03_ros_map.py --episodes 4
    python examples/03_ros_map.py --map ~/maps/lab.yaml
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from explore_viz.cli import main as explore_viz
from explore_viz.env import load_arena, save_arena


def draw_lab(folder: Path) -> Path:
    """A 10 m x 8 m lab at 0.05 m per pixel: 0.5 m walls, a partition with a 1 m door, a table, and
    a corner the scan never reached (unknown). Walls thinner than half a cell (0.25 m) would vanish
    at 0.5 m cells: a cell is occupied when at least half of its pixels are occupied or unknown."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = 160, 200  # pixels: 8 m x 10 m; row 0 of the image is the top of the map
    img = np.full((h, w), 254, dtype=np.uint8)  # free floor
    img[:10, :] = img[-10:, :] = img[:, :10] = img[:, -10:] = 0  # outer walls
    img[:100, 100:110] = img[120:, 100:110] = 0  # a partition with a door between image rows 100 and 120
    img[40:60, 140:170] = 0  # a table
    img[10:30, 170:190] = 205  # unknown: never scanned
    Image.fromarray(img).save(folder / "lab.pgm")
    meta = {"image": "lab.pgm", "mode": "trinary", "resolution": 0.05, "origin": [-5.0, -4.0, 0.0],
            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196,
            "starts": [[2, 2], [2, 5], [5, 2], [5, 5]]}  # our extension: cells [y, x], row 0 at the bottom
    (folder / "lab.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return folder / "lab.yaml"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--map", type=Path, default=None, help="your map.yaml (default: draw a small lab)")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--out", type=Path, default=Path("examples-out/03_ros_map"))
    args = parser.parse_args(argv)

    path = args.map or draw_lab(args.out)
    arena = load_arena(path)  # resampled to the env's 0.5 m cells: a cell is occupied when at least half its pixels are
    n = arena.grid.shape[0]
    print(f"{path}: {n}x{n} cells of {arena.cell_size} m, {int((arena.grid == 0).sum())} free, starts {arena.starts}")
    for row in np.flipud(arena.grid):  # top row first, as the image
        print("  " + "".join("#" if v else "." for v in row))

    # evaluate takes the map's size when no --env grid_size is given
    code = explore_viz(["evaluate", "--arenas", str(path), "--policy", "frontier", "--policy", "coordinated",
                        "--episodes", str(args.episodes), "--out", str(args.out / "evaluate")])
    if code:
        return code

    saved = args.out / "lab-cells.yaml"
    save_arena(arena, saved)  # a map_server pair: lab-cells.yaml + lab-cells.pgm (254 free, 0 occupied)
    again = load_arena(saved)
    assert np.array_equal(again.grid, arena.grid) and again.starts == arena.starts
    print(f"saved {saved} and {saved.with_suffix('.pgm').name}; they read back to the same grid")
    print(f"the same map in the TurtleBot3 world:  explore-viz simulate --world {path} --max-steps 200")
    print(f"and in the app:                        explore-viz serve --arena {path} --policy frontier")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
