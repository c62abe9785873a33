"""The paper's reported figures, to hold our results against (Calzolari et al., Table 5)."""

from __future__ import annotations

import math
from typing import Mapping

# Table 5: 100 test environments, Gymnasium, max 1000 steps.
PAPER_TABLE5: dict[str, dict[str, float]] = {
    "paper case 1": {"n_steps_mean": 557.00, "n_steps_std": 169.07, "jaccard_mean": 0.28, "jaccard_std": 0.07,
                     "d_shared_mean": 475.50, "d_shared_std": 132.18, "robustness": 0.60},
    "paper case 2": {"n_steps_mean": 487.04, "n_steps_std": 233.63, "jaccard_mean": 0.25, "jaccard_std": 0.05,
                     "d_shared_mean": 489.70, "d_shared_std": 127.46, "robustness": 0.64},
    "paper case 3": {"n_steps_mean": 511.00, "n_steps_std": 168.10, "jaccard_mean": 0.25, "jaccard_std": 0.05,
                     "d_shared_mean": 0.00, "d_shared_std": 0.00, "robustness": 0.79},
    "paper case 4": {"n_steps_mean": 454.33, "n_steps_std": 184.85, "jaccard_mean": 0.25, "jaccard_std": 0.05,
                     "d_shared_mean": 574.43, "d_shared_std": 116.48, "robustness": 0.86},
}

_COLUMNS = ("n_steps_mean", "n_steps_std", "jaccard_mean", "jaccard_std", "d_shared_mean", "d_shared_std",
            "robustness")


def _cell(value: float | None, digits: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{value:.{digits}f}"


def markdown_table(summaries: Mapping[str, Mapping[str, float | None]], with_paper: bool = True) -> str:
    """Table 5 as Markdown: our rows, then the paper's."""
    head = ("| policy | n_steps mean | n_steps std | 𝒥 mean | 𝒥 std | D_shared mean | D_shared std "
            "| robustness |\n|---|---:|---:|---:|---:|---:|---:|---:|")
    rows = dict(summaries)
    if with_paper:
        rows.update(PAPER_TABLE5)
    lines = [head]
    for name, s in rows.items():
        digits = (2, 2, 3, 3, 1, 1, 2)
        cells = " | ".join(_cell(s.get(c), d) for c, d in zip(_COLUMNS, digits))
        lines.append(f"| {name} | {cells} |")
    return "\n".join(lines) + "\n"
