"""What an action may hand back for the tab that asked (no viser here): `App.act` shows a
`Notice` and sends a `Download`; anything else is the action's own result."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any


@dataclasses.dataclass(frozen=True)
class Notice:
    """A notification: to the tab that asked, or to every tab."""

    title: str
    body: str
    color: str = "blue"
    everyone: bool = False


@dataclasses.dataclass(frozen=True)
class Download:
    """A file for the tab that asked to save."""

    filename: str
    data: bytes


Act = Callable[..., Any]  # the app's act(client, fn, *args): fn(*args), a refusal told to `client`
