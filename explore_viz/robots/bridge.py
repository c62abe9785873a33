"""The paper's Algorithm 3: from a robot's occupancy grid to its agent-specific map.

For each cell of the agent's detection field, the robot's (RL-resolution) occupancy grid says:
-1 unknown (left as it is), 0..49 free, >= 50 obstacle — unless another robot stands on that
cell, which is then free. The result is written into both the agent-specific and the
collaborative map (own detections overwrite; maps merge by :func:`explore_viz.env.grid.merge_maps`).
"""

from __future__ import annotations

import numpy as np

from explore_viz.env.grid import FREE, OCCUPIED, UNKNOWN

OBSTACLE_THRESHOLD = 50  # ROS occupancy (percent) from which a cell is an obstacle


def detection_update(occupancy: np.ndarray, position: tuple[int, int], pad: int,
                     other_positions: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray, np.ndarray]:
    """Algorithm 3 for one agent.

    occupancy ``int8[n, n]`` ROS values; position ``(y, x)``; ``pad`` the detection padding in
    cells; other_positions ``int[M, 2]`` the other agents' cells. Returns the window (a pair of
    slices into ``[n, n]``), the map values there (``uint8``: FREE / OCCUPIED / UNKNOWN) and the
    mask of cells the grid knows (only those are written).
    """
    n = occupancy.shape[0]
    y, x = int(position[0]), int(position[1])
    y0, y1 = max(0, y - pad), min(n, y + pad + 1)
    x0, x1 = max(0, x - pad), min(n, x + pad + 1)
    win = (slice(y0, y1), slice(x0, x1))
    occ = occupancy[win].astype(np.int16)
    known = occ > -1
    obstacle = occ >= OBSTACLE_THRESHOLD
    for oy, ox in np.asarray(other_positions, dtype=np.int64).reshape(-1, 2):
        if y0 <= oy < y1 and x0 <= ox < x1:
            obstacle[oy - y0, ox - x0] = False  # another robot stands there: free
    values = np.where(known, np.where(obstacle, OCCUPIED, FREE), UNKNOWN).astype(np.uint8)
    return win, values, known
