"""Where the shipped files live, wherever the command is started from."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
SHIPPED_POLICIES = REPO_ROOT / "policies"
STATIC_DIR = REPO_ROOT / "static"


def policies_dirs() -> list[Path]:
    """``./policies`` (the user's own, when started elsewhere) and the shipped folder, once each."""
    dirs = [Path("policies"), SHIPPED_POLICIES]
    out: list[Path] = []
    for d in dirs:
        if d.is_dir() and d.resolve() not in [o.resolve() for o in out]:
            out.append(d)
    return out
