"""A TurtleBot3 world from a ROS map: occupied cells merged into few wall boxes that rasterize
back to the map's grid; simulate --world map.yaml runs Table 6 on it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from explore_viz.cli import main
from explore_viz.env import Arena, EnvConfig, generate_arena, save_arena
from explore_viz.robots.map_boxes import merge_rectangles, wall_boxes
from explore_viz.robots.world import MAP_WALL_MARGIN, load_world, rasterize, world_from_arena


def grid_of(rows: list[str]) -> np.ndarray:
    return np.flipud(np.array([[c == "#" for c in r] for r in rows], dtype=np.uint8)).copy()


def test_merge_rectangles_covers_each_occupied_cell_once() -> None:
    g = grid_of(["##..",
                 "##..",
                 "###.",
                 "...."])
    rects = merge_rectangles(g)
    # row 1 (from the bottom) runs x 0..2, then rows 2-3 hold the 2x2 block above its left part
    assert rects == [(1, 0, 1, 3), (2, 0, 2, 2)]
    cover = np.zeros_like(g)
    for y, x, h, w in rects:
        cover[y:y + h, x:x + w] += 1
    np.testing.assert_array_equal(cover, g)


def test_wall_faces_are_drawn_back_only_towards_free_cells() -> None:
    g = grid_of(["...",
                 ".#.",
                 "..."])
    (x, y, w, h), = wall_boxes(g, 0.5, MAP_WALL_MARGIN)
    assert (x, y) == pytest.approx((0.75, 0.75))
    assert (w, h) == pytest.approx((0.5 - 2 * MAP_WALL_MARGIN,) * 2)
    g = grid_of(["#..",
                 "...",
                 "..."])  # the top-left corner: its left and top faces are the map's border
    (x, y, w, h), = wall_boxes(g, 0.5, MAP_WALL_MARGIN)
    assert (x - w / 2, y + h / 2) == pytest.approx((0.0, 1.5))
    assert (w, h) == pytest.approx((0.5 - MAP_WALL_MARGIN,) * 2)


@pytest.mark.parametrize("generator,seed", [("rooms", 0), ("rooms", 1), ("rectangles", 2), ("rectangles", 3)])
def test_a_world_from_an_arena_rasterizes_back_to_its_grid(generator: str, seed: int) -> None:
    config = EnvConfig(grid_size=30, arena_generator=generator)
    grid, starts = generate_arena(np.random.default_rng(seed), config)
    world = world_from_arena(Arena("a", grid, 0.5, starts))
    np.testing.assert_array_equal(rasterize(world), grid)
    assert len(world.boxes) < int(grid.sum())  # merged: fewer boxes than occupied cells
    assert world.setups[1] == [((x + 0.5) * 0.5, (y + 0.5) * 0.5) for y, x in starts]


def test_a_map_without_starts_draws_them_from_the_seed(tmp_path: Path) -> None:
    grid = np.zeros((12, 12), dtype=np.uint8)
    grid[4:8, 5] = 1
    save_arena(Arena("lab", grid, 0.5), tmp_path / "lab.yaml")
    a, b, c = (load_world(tmp_path / "lab.yaml", n_agents=3, seed=s) for s in (0, 0, 1))
    assert a.setups == b.setups and a.setups != c.setups and len(a.setups[1]) == 3
    assert a.size == 6.0 and a.name == "lab"


@pytest.mark.slow
def test_simulate_runs_table6_and_records_on_a_map(tmp_path: Path, capsys) -> None:
    grid = np.zeros((12, 12), dtype=np.uint8)
    grid[3:9, 6] = 1
    grid[0:2, 0:3] = 1
    save_arena(Arena("lab", grid, 0.5, starts=[(3, 2), (3, 9), (9, 2), (9, 9)]), tmp_path / "lab.yaml")
    out = tmp_path / "run.json"
    rec = tmp_path / "run.rrd"
    assert main(["simulate", "--world", str(tmp_path / "lab.yaml"), "--max-steps", "12", "--out", str(out),
                 "--record", str(rec)]) == 0
    m = json.loads(out.read_text())
    assert m["world"] == "lab" and m["starts_m"] == [[1.25, 1.75], [4.75, 1.75], [1.25, 4.75], [4.75, 4.75]]
    assert 0 < m["map_coverage"] <= 1 and len(m["jaccard"]) == 6 and m["steps"] <= 12
    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(rec).stream().to_chunks()}
    assert paths  # the recording reads back
