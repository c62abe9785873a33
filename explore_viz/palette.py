"""The colours of agents and maps, shared by the browser app and the rerun recordings so both
look alike. numpy only: any layer may import it."""

from __future__ import annotations

import numpy as np

# Map cell classes (docs/design.md): 0 free, 1 occupied, 2 unknown.
MAP_COLORS = np.array([[238, 240, 244], [52, 56, 68], [150, 156, 172]], dtype=np.uint8)
# Transmission-map values: 0 outside own comm square, 1 inside, 2 linked agents, 3 own cell,
# 4 agent in range whose link failed this step (grid.TM_FAILED_LINK, only with comm_loss > 0).
TX_COLORS = np.array([[44, 48, 58], [118, 168, 222], [250, 204, 64], [232, 80, 80], [196, 64, 214]],
                     dtype=np.uint8)
FAILED_LINK_COLOR = tuple(int(v) for v in TX_COLORS[4])  # links that failed this step, as in the map
AGENT_COLORS = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40],
    [148, 103, 189], [140, 86, 75], [227, 119, 194], [23, 190, 207],
    # agents 8-15 (the app runs up to 16): darker / lighter hues of their own, none a repeat
    [188, 189, 34], [127, 127, 127], [0, 82, 147], [174, 199, 232],
    [152, 223, 138], [255, 152, 150], [197, 176, 213], [120, 60, 0],
], dtype=np.uint8)
MERGE_COLOR = (255, 215, 0)  # maps merged this step


def agent_color(i: int) -> tuple[int, int, int]:
    """Agent i's colour: 16 distinct ones (the app's most agents), then the palette cycles."""
    c = AGENT_COLORS[i % len(AGENT_COLORS)]
    return int(c[0]), int(c[1]), int(c[2])
