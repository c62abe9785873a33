"""Which policies the app offers and how it loads one (learn/ is imported only when asked)."""

from __future__ import annotations

from typing import Any

from explore_viz.errors import UserError
from explore_viz.paths import policies_dirs

MANUAL = "manual"


def default_policy() -> str:
    """`policies/case4` (in the working folder, else the shipped one), else frontier."""
    for d in policies_dirs():
        if (d / "case4" / "policy.json").is_file():
            return str(d / "case4")
    return "frontier"


def policy_choices() -> list[str]:
    """Every policy folder in policies/, then the baselines (frontier, coordinated, random), and manual."""
    from explore_viz.learn.policy import available_policies

    found = [p for d in policies_dirs() for p in available_policies(d)] + available_policies(None)
    return [*dict.fromkeys(found), MANUAL]


def make_policy(spec: str, config: Any, seed: int) -> Any:
    """A learn.policy Policy for `spec`, or None for manual; UserError when it cannot load."""
    if spec == MANUAL:
        return None
    from explore_viz.learn.policy import load_policy

    try:
        return load_policy(spec, config, seed=seed)
    except (UserError, ValueError, OSError) as err:
        msg = str(err)
        raise UserError(msg if spec in msg else f"cannot load policy {spec}: {msg}") from err
