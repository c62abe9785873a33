"""Structured arenas: rooms split by walls with doors, corridors and loops (the layouts of indoor
benchmarks such as Explore-Bench's, generated, not copied).

``rooms_grid(rng, n)`` returns only the obstacle grid; :func:`explore_viz.env.arena.generate_arena`
joins it to the common path (connectivity repair, given starts, start draw). Layout:

1. Cut the side into intervals: rooms of ``ROOM_SIDE`` cells, sometimes a corridor of
   ``CORRIDOR_SIDE`` cells, separated by walls of one wall thickness (1 or 2 cells) per arena.
   The rows × columns of intervals give a grid of rectangular rooms; everything between them is wall.
2. Room graph: a random spanning tree of the room adjacencies gets a door (rarely an opening: the
   wall segment removed, merging the two rooms), so every room is reachable; every other adjacency
   gets a door with ``P_LOOP_DOOR`` (loops) or an opening with ``P_OPEN``. A corridor row (column)
   is open along its length.
3. Furniture: rooms get small blocks or one large central pillar (a loop around it), kept off the
   room's outermost ring of cells, which therefore stays free and joins every door of the room.

Free space is connected by step 2 (rooms via doors and openings) and step 3 (each room's ring);
the only pockets are cells that furniture encloses, which the common path fills.
"""

from __future__ import annotations

import numpy as np

ROOM_SIDE = (6, 16)  # room interval lengths, cells (scaled down for small grids)
CORRIDOR_SIDE = (2, 3)
P_CORRIDOR = 0.2  # an interval is a corridor
DOOR_WIDTH = (2, 3)
P_OPEN = 0.1  # an adjacency is a wall opening rather than a door
P_LOOP_DOOR = 0.3  # a non-tree adjacency gets a door: the room graph gets loops
P_FURNITURE = 0.5  # a room gets 1-3 blocks of side 1-4
P_PILLAR = 0.15  # a room gets a central pillar with a free band of 2-3 cells around it


def _intervals(rng: np.random.Generator, n: int, wall: int) -> list[tuple[int, int]]:
    """Half-open intervals [a, b) covering 0..n with ``wall`` cells between consecutive ones."""
    lo, hi = ROOM_SIDE
    scale = min(1.0, n / 50)
    lo, hi = max(2, int(lo * scale)), max(3, int(hi * scale))
    out: list[tuple[int, int]] = []
    a = 0
    while a < n:
        if rng.random() < P_CORRIDOR:
            side = int(rng.integers(CORRIDOR_SIDE[0], CORRIDOR_SIDE[1] + 1))
        else:
            side = int(rng.integers(lo, hi + 1))
        if n - (a + side) < lo + wall:  # too little left for another room: this one takes the rest
            side = n - a
        out.append((a, a + side))
        a += side + wall
    return out


def _spanning_tree(rng: np.random.Generator, rows: int, cols: int) -> set[tuple[int, int]]:
    """Edges (as pairs of room ids r·cols + c) of a random spanning tree of the rows × cols grid
    (randomized Kruskal: edges in random order, joined when they link two components)."""
    edges = [(r * cols + c, r * cols + c + 1) for r in range(rows) for c in range(cols - 1)]
    edges += [(r * cols + c, (r + 1) * cols + c) for r in range(rows - 1) for c in range(cols)]
    parent = list(range(rows * cols))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    tree = set()
    for e in rng.permutation(len(edges)).tolist():
        u, v = edges[e]
        ru, rv = root(u), root(v)
        if ru != rv:
            parent[ru] = rv
            tree.add(edges[e])
    return tree


def _furnish(rng: np.random.Generator, grid: np.ndarray, y: tuple[int, int], x: tuple[int, int]) -> None:
    """Blocks or a pillar inside room [y0, y1) × [x0, x1), off its outermost ring."""
    (y0, y1), (x0, x1) = y, x
    h, w = y1 - y0, x1 - x0
    u = rng.random()
    if u < P_PILLAR:
        band = int(rng.integers(2, 4))
        if h - 2 * band >= 2 and w - 2 * band >= 2:
            grid[y0 + band: y1 - band, x0 + band: x1 - band] = 1
    elif u < P_PILLAR + P_FURNITURE and h >= 5 and w >= 5:
        for _ in range(int(rng.integers(1, 4))):
            bh = int(rng.integers(1, min(4, h - 2) + 1))
            bw = int(rng.integers(1, min(4, w - 2) + 1))
            by = int(rng.integers(y0 + 1, y1 - 1 - bh + 1))
            bx = int(rng.integers(x0 + 1, x1 - 1 - bw + 1))
            grid[by: by + bh, bx: bx + bw] = 1


def _door(rng: np.random.Generator, span: tuple[int, int]) -> tuple[int, int]:
    """A gap [a, b) of DOOR_WIDTH cells inside the wall segment ``span``."""
    s0, s1 = span
    width = min(int(rng.integers(DOOR_WIDTH[0], DOOR_WIDTH[1] + 1)), s1 - s0)
    a = int(rng.integers(s0, s1 - width + 1))
    return a, a + width


def rooms_grid(rng: np.random.Generator, n: int) -> np.ndarray:
    """A rooms-and-corridors obstacle grid ``uint8[n, n]`` (1 occupied); see the module doc."""
    wall = int(rng.integers(1, 3))
    ys, xs = _intervals(rng, n, wall), _intervals(rng, n, wall)
    rows, cols = len(ys), len(xs)
    grid = np.ones((n, n), dtype=np.uint8)
    for y0, y1 in ys:
        for x0, x1 in xs:
            grid[y0:y1, x0:x1] = 0
    corridor_row = [b - a <= CORRIDOR_SIDE[1] for a, b in ys]
    corridor_col = [b - a <= CORRIDOR_SIDE[1] for a, b in xs]
    tree = _spanning_tree(rng, rows, cols)
    for r in range(rows):
        for c in range(cols):
            for dr, dc in ((0, 1), (1, 0)):
                r2, c2 = r + dr, c + dc
                if r2 >= rows or c2 >= cols:
                    continue
                edge = (r * cols + c, r2 * cols + c2)
                along = corridor_row[r] if dc else corridor_col[c]
                u = rng.random()
                if along or u < P_OPEN:
                    kind = "open"
                elif edge in tree or u < P_OPEN + P_LOOP_DOOR:
                    kind = "door"
                else:
                    continue
                if dc:  # the wall between columns c and c + 1, along room row r
                    wx = slice(xs[c][1], xs[c2][0])
                    a, b = ys[r] if kind == "open" else _door(rng, ys[r])
                    grid[a:b, wx] = 0
                else:
                    wy = slice(ys[r][1], ys[r2][0])
                    a, b = xs[c] if kind == "open" else _door(rng, xs[c])
                    grid[wy, a:b] = 0
    for r in range(rows):
        for c in range(cols):
            _furnish(rng, grid, ys[r], xs[c])
    return grid
