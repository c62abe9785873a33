"""`explore-viz bench app`: what one displayed step costs and what a browser actually gets.

1. Server side: session step (env + policy) and the scene/GUI update for 4 agents x 3 maps
   (every map re-encoded and sent), per displayed step.
2. A connected headless Chromium (Playwright, /usr/bin/chromium): the app plays as fast as it
   can for a few seconds; a MutationObserver in the page counts the distinct step numbers the
   readout showed and the updates of each of the 12 map images (``img[data-map]`` whose PNG
   data URL changed), against the changes the server sent for each (``map_changes_shown_share``:
   1.0 = the page showed every map change; a map that did not change in a step sends nothing).
3. Edit latency: a click on the arena canvas -> the toggled cell's edit counter changing in
   the page (same websocket window as the scene update), timed inside the page.
4. Compare and fork: the server cost per displayed step with 2 and 4 runs side by side, and
   the time a fork takes to copy a 50x50 run's state.
"""

from __future__ import annotations

import os
import shutil
import statistics
import time

from explore_viz.app.chromium import CHROMIUM, open_app_page
from explore_viz.errors import UserError

VIEWPORT = {"width": 1280, "height": 800}

_OBSERVER_JS = """
() => {
  const st = window.__bench = {steps: new Set(), imgs: new Map(), src: new Map(), edits: [], clickT: null, lastEdits: null};
  const find = () => Array.from(document.querySelectorAll('p, div')).find(
      e => e.children.length < 12 && /Team coverage/.test(e.textContent) && /Step\\s+\\d+/.test(e.textContent));
  let el = find();
  const read = () => {
    if (!el || !el.isConnected) el = find();
    if (!el) return;
    const t = el.textContent;
    const m = /Step\\s+(\\d+)/.exec(t); if (m) st.steps.add(+m[1]);
    const e = /Edits\\s+(\\d+)/.exec(t);
    if (e && st.lastEdits !== null && +e[1] !== st.lastEdits && st.clickT !== null) {
      st.edits.push(performance.now() - st.clickT); st.clickT = null;
    }
    if (e) st.lastEdits = +e[1];
  };
  const maps = () => {
    for (const img of document.querySelectorAll('img[data-map]')) {
      const k = img.dataset.map, src = img.getAttribute('src');
      if (st.src.has(k) && st.src.get(k) !== src) st.imgs.set(k, (st.imgs.get(k) || 0) + 1);
      st.src.set(k, src);
    }
  };
  new MutationObserver(() => { maps(); read(); }).observe(document.body, {subtree: true, childList: true, characterData: true});
  window.addEventListener('pointerup', () => { st.clickT = performance.now(); }, true);
  maps();
  read();
}
"""


def server_side(steps: int = 150, runs: int = 1, agents: int = 4, grid_size: int = 50) -> dict[str, float]:
    """Per displayed step with `runs` random-policy runs side by side (compare), `agents` agents
    on a `grid_size` arena."""
    from explore_viz.app.server import App
    from explore_viz.app.session import Session

    s = Session(policy="random", seed=0, n_agents=agents, grid_size=grid_size)
    if runs > 1:
        s.runs.compare(["random"] * runs)
    app = App(s, port=0)
    try:
        for _ in range(10):
            s.step()
            app.refresh()
        t_env = t_draw = 0.0
        for _ in range(steps):
            t0 = time.perf_counter()
            if not s.step():
                s.reset()
            t1 = time.perf_counter()
            app.refresh()
            t2 = time.perf_counter()
            t_env += t1 - t0
            t_draw += t2 - t1
    finally:
        app.stop()
    return {"env_policy_ms": 1e3 * t_env / steps, "draw_ms": 1e3 * t_draw / steps,
            "server_ms_per_step": 1e3 * (t_env + t_draw) / steps,
            "server_max_steps_per_s": steps / (t_env + t_draw)}


def _fork_ms(repeats: int = 20) -> float:
    """Median time to fork a 50x50 run mid-episode (copy of the env state, episode and policy)."""
    from explore_viz.app.session import Session

    s = Session(policy="random", seed=0)
    for _ in range(100):
        s.step()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        s.runs.fork(0)
        times.append(time.perf_counter() - t0)
        s.runs.single_run()
    return 1e3 * statistics.median(times)


def browser_side(play_s: float = 5.0, speed: float = 30.0, clicks: int = 5,
                  scene_hz: float | None = None) -> dict[str, float]:
    from explore_viz.app.server import DEFAULT_SCENE_HZ, App
    from explore_viz.app.session import Session

    if shutil.which(CHROMIUM) is None:
        raise UserError(f"bench app needs Chromium at {CHROMIUM}")
    s = Session(policy="random", seed=0)
    app = App(s, port=0, scene_hz=DEFAULT_SCENE_HZ if scene_hz is None else scene_hz)
    out: dict[str, float] = {}
    try:
        with open_app_page(app.url, VIEWPORT, timeout_ms=30_000) as page:
            page.wait_for_timeout(2000)  # first software-WebGL frames
            page.evaluate(_OBSERVER_JS)
            n_img = page.evaluate("() => document.querySelectorAll('img[data-map]').length")
            s.set_speed(speed)
            step0, scenes0 = s.snapshot().step, app.scenes_drawn
            page.evaluate("() => { window.__bench.steps.clear(); window.__bench.imgs.clear(); }")
            sent0 = dict(app.panels.map_changes)
            t0 = time.perf_counter()
            app.act(None, s.set_playing, True)
            time.sleep(play_s)
            s.set_playing(False)
            elapsed = time.perf_counter() - t0
            page.wait_for_timeout(300)
            got = page.evaluate("() => [window.__bench.steps.size, Object.fromEntries(window.__bench.imgs)]")
            stepped = s.snapshot().step - step0
            upd = sorted(got[1].values())
            # share of each map's changes the page showed (a skipped one was overwritten before display)
            sent = {k: v - sent0.get(k, 0) for k, v in app.panels.map_changes.items()}
            shown = [min(1.0, got[1].get(k, 0) / v) for k, v in sent.items() if v > 0]
            out.update({"browser_steps_per_s": got[0] / elapsed, "server_steps_per_s_while_viewed": stepped / elapsed,
                        "scene_updates_per_s": (app.scenes_drawn - scenes0) / elapsed,
                        "map_images": float(n_img), "images_updating": float(len(upd)),
                        "slowest_map_updates_per_s": (upd[0] / elapsed) if len(upd) >= 12 else 0.0,
                        "map_changes_shown_min_share": min(shown) if shown else float("nan"),
                        "map_changes_shown_share": (sum(min(got[1].get(k, 0), v) for k, v in sent.items())
                                                    / max(1, sum(sent.values())))})
            # Edit latency: click the arena (toggles a cell), wait until the page shows the edit.
            s.reset()
            app.refresh(sync_inputs=True)
            page.wait_for_timeout(500)
            box = page.locator("canvas").first.bounding_box()
            page.mouse.click(box["x"] + 5, box["y"] + box["height"] - 5)  # warm-up: the first click is slow
            page.wait_for_timeout(500)
            lat = []
            for k in range(clicks):
                edits = s.edits
                page.mouse.click(box["x"] + box["width"] * (0.30 + 0.04 * k), box["y"] + box["height"] * 0.55)
                deadline = time.perf_counter() + 5.0
                while s.edits == edits and time.perf_counter() < deadline:
                    time.sleep(0.01)
                # Wait for the page to show it (not a fixed pause: a loaded machine is slower).
                from playwright.sync_api import TimeoutError as PageTimeout

                try:
                    page.wait_for_function(f"() => window.__bench.edits.length > {len(lat)}", timeout=10_000)
                except PageTimeout:  # not shown within 10 s: counted as not timed
                    pass
                vals = page.evaluate("() => window.__bench.edits")
                if len(vals) > len(lat):
                    lat = list(vals)
            out["edit_latency_ms_median"] = statistics.median(lat) if lat else float("nan")
            out["edit_latency_ms_max"] = max(lat) if lat else float("nan")
            out["edits_timed"] = float(len(lat))
    finally:
        app.stop()
    return out


def bench_app(browser: bool = True, team: bool = True) -> dict[str, float]:
    """Figures for the live app; prints a small table and returns them.

    Args:
        browser: also measure in headless Chromium (steps shown per second).
        team: also the server side at 8 agents on 80 x 80 and 16 agents on 128 x 128 (the Settings' far end).
    """
    res = server_side()
    if team:
        for agents, n in ((8, 80), (16, 128)):
            side = server_side(agents=agents, grid_size=n)
            res[f"server_max_steps_per_s_{agents}_agents_{n}x{n}"] = side["server_max_steps_per_s"]
    for runs in (2, 4):  # compare: every run steps; 12 maps of the selected run, a scene copy per run
        side = server_side(runs=runs)
        res[f"server_ms_per_step_{runs}_runs"] = side["server_ms_per_step"]
        res[f"server_max_steps_per_s_{runs}_runs"] = side["server_max_steps_per_s"]
    res["fork_ms_50x50"] = _fork_ms()
    if browser:
        res.update(browser_side(speed=30.0))
        fast = browser_side(speed=240.0, clicks=0)
        res.update({f"{k}_unthrottled": v for k, v in fast.items()
                    if k in ("browser_steps_per_s", "server_steps_per_s_while_viewed", "slowest_map_updates_per_s",
                             "map_changes_shown_share")})
        # Software WebGL spends ~100 ms per 3-D frame: what the maps and readouts get when the
        # 3-D scene redraws once a second while playing (the "3-D updates/s" slider at 1)
        slow3d = browser_side(speed=30.0, clicks=0, scene_hz=1.0)
        res.update({f"{k}_3d_at_1hz": v for k, v in slow3d.items()
                    if k in ("browser_steps_per_s", "slowest_map_updates_per_s", "map_changes_shown_share")})
    try:
        res["load_average_1min"] = float(os.getloadavg()[0])  # the figures depend on it (shared CPU)
    except OSError:
        pass
    width = max(len(k) for k in res)
    print(f"explore-viz bench app (4 agents x 3 maps, random policy, 50x50, {os.cpu_count()} CPUs)")
    for k, v in res.items():
        print(f"  {k:<{width}}  {v:10.2f}")
    return res


if __name__ == "__main__":
    bench_app()
