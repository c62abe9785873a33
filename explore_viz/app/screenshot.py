"""The README's pictures of the app, taken in real headless Chromium (regenerate, don't hand-make):

    python -m explore_viz.app.screenshot docs/app.png              # compare session mid-episode
    python -m explore_viz.app.screenshot docs/turtlebot.png --world turtlebot

The grid picture: policies/case4 (else frontier) against frontier (else random) in lockstep on
seed 3's arena, 120 steps in, with the scene, the runs' readouts, the agents' maps and the
overlaid plots. The TurtleBot3 picture: the paper's world, frontier, 150 steps in.
"""

from __future__ import annotations

import argparse
import io
import shutil
import sys
from pathlib import Path

from explore_viz.app.chromium import CHROMIUM, open_app_page
from explore_viz.errors import UserError

VIEWPORT = {"width": 1500, "height": 1850}  # tall: scene, readouts, plots and maps in one picture
MAX_BYTES = 400_000  # what the README can carry


def _session(world: str):  # noqa: ANN202
    from explore_viz.app.policies import default_policy
    from explore_viz.app.session import Session

    if world == "turtlebot":
        return Session(policy="frontier", seed=0, world="turtlebot"), 150
    first = default_policy()
    s = Session(policy=first, seed=3)
    s.runs.compare([first, "frontier" if first != "frontier" else "random"])
    return s, 120


def take_screenshot(path: str | Path, world: str = "grid") -> Path:
    """Serve a prepared session, open it in Chromium, save a PNG (palette-quantized to stay small)."""
    from PIL import Image

    from explore_viz.app.server import App

    if shutil.which(CHROMIUM) is None:
        raise UserError(f"screenshots need Chromium at {CHROMIUM}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    session, steps = _session(world)
    for _ in range(steps):
        session.step()
    app = App(session, port=0)
    try:
        with open_app_page(app.url, VIEWPORT, timeout_ms=60_000) as page:
            # The panel is long: fold the folders a newcomer needs least so plots and maps show.
            for title in ("Communication", "View"):
                page.get_by_text(title, exact=True).first.click()
            close = page.locator(".mantine-Notification-closeButton, button.mantine-CloseButton-root")
            for k in range(close.count()):  # the "software WebGL" warning
                close.nth(k).click()
            app.frame_all()
            app.refresh(sync_inputs=True, force_agents=True)
            page.wait_for_timeout(4000)  # software WebGL: a few slow frames
            png = page.screenshot()
    finally:
        app.stop()
    img = Image.open(io.BytesIO(png)).convert("RGB")
    img.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    if out.stat().st_size > MAX_BYTES:
        img.resize((img.width * 3 // 4, img.height * 3 // 4), Image.Resampling.LANCZOS).quantize(
            colors=256).save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m explore_viz.app.screenshot", description=__doc__.splitlines()[0])
    ap.add_argument("path", help="PNG to write, e.g. docs/app.png")
    ap.add_argument("--world", choices=("grid", "turtlebot"), default="grid")
    args = ap.parse_args(argv)
    try:
        p = take_screenshot(args.path, args.world)
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {p} ({p.stat().st_size // 1000} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
