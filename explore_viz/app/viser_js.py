"""The one place that sends the page a script (viser's private RunJavascriptMessage; pinned:
viser 1.1.1, as viser_png). The message is kept in the scene's state, so every tab that connects
later runs it too. On another viser version nothing is sent (the app works without it).
"""

from __future__ import annotations

from typing import Any

import viser

from explore_viz.app.viser_png import PINNED_VISER

# viser's camera moves on arrow keys caught at `document`; a focused slider thumb (Mantine,
# role="slider") handles them first (React listens at its root, below <body>). Stopping them at
# <body> leaves the slider its keys and the camera none of them.
SLIDER_KEYS_JS = """
if (!window.__exploreVizSliderKeys) {
  window.__exploreVizSliderKeys = true;
  document.body.addEventListener('keydown', (e) => {
    const t = e.target;
    if (e.code.startsWith('Arrow') && t && t.closest && t.closest('[role="slider"]')) e.stopPropagation();
  });
}
"""


def run_on_every_tab(server: viser.ViserServer, source: str) -> bool:
    """Run `source` in every tab, now and on connect; False where this viser is not the pinned one."""
    ws: Any = getattr(server, "_websock_server", None)
    if viser.__version__ != PINNED_VISER or ws is None:
        return False
    from viser import _messages

    ws.queue_message(_messages.RunJavascriptMessage(source=source))
    return True
