"""Which policies the app offers and how it loads one (learn/ is imported only when asked)."""

from __future__ import annotations

from typing import Any

from explore_viz.errors import UserError
from explore_viz.paths import policies_dirs

MANUAL = "manual"
# User code (FILE.py:NAME, package.module:NAME) runs only when named on serve's command line:
# never from a field or a file the browser sends.
_command_line_code: list[str] = []


def is_user_code(spec: str) -> bool:
    """True when ``spec`` names the user's Python (``FILE.py:NAME``, ``package.module:NAME``)."""
    from explore_viz.learn.user_policy import user_policy_spec  # no torch: env and numpy only

    name = str(spec).partition(":")[0]
    return name not in ("frontier", "coordinated", "random") and user_policy_spec(spec) is not None


def allow_command_line_code(specs: list[str]) -> None:
    """serve's --policy / --compare: the user code they name may run (and is offered in the app)."""
    for spec in specs:
        if is_user_code(spec) and spec not in _command_line_code:
            _command_line_code.append(spec)


def default_policy(config: Any = None) -> str:
    """At the paper's configuration (50 x 50, 4 agents, r_c 5 m, r_d 1 m; or no config given):
    `policies/case4` (in the working folder, else the shipped one). Elsewhere `policies/general`,
    which runs any team, arena and range. Else frontier."""
    paper = config is None or (config.grid_size, config.n_agents, config.comm_range, config.detection_range) == (
        50, 4, 5.0, 1.0)
    for name in (("case4",) if paper else ("general",)):
        for d in policies_dirs():
            if (d / name / "policy.json").is_file():
                return str(d / name)
    return "frontier"


def policy_choices() -> list[str]:
    """Every policy folder in policies/, then the baselines (frontier, coordinated, random), and manual."""
    from explore_viz.learn.policy import available_policies

    found = [p for d in policies_dirs() for p in available_policies(d)] + available_policies(None)
    return [*dict.fromkeys(found), *_command_line_code, MANUAL]


def make_policy(spec: str, config: Any, seed: int) -> Any:
    """A learn.policy Policy for `spec`, or None for manual; UserError when it cannot load."""
    if spec == MANUAL:
        return None
    if is_user_code(spec) and spec not in _command_line_code:
        raise UserError(f"policy {spec}: your own code runs only when named on the command line "
                        f"(explore-viz serve --policy {spec})")
    from explore_viz.learn.policy import load_policy

    try:
        return load_policy(spec, config, seed=seed)
    except (UserError, ValueError, OSError) as err:
        msg = str(err)
        raise UserError(msg if spec in msg else f"cannot load policy {spec}: {msg}") from err
