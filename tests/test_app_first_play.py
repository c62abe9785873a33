"""The app's first minute (#28): the kernels the first Play calls are compiled before the app says
"ready", so Play answers at once. Checked without a clock: in a fresh process on a fresh numba cache
directory, the session's first steps after "ready" add no numba specialization (no compile, no
cache load) to any kernel of the package."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import json, sys
from numba.core.registry import CPUDispatcher
from explore_viz.app.server import App
from explore_viz.app.session import Session

session = Session(seed=0)  # the default policy (policies/case4), as `explore-viz serve` starts
app = App(session, port=0)
try:
    assert app.ready.wait(900), "never ready"
    kernels = [obj for name, mod in list(sys.modules.items()) if name.startswith("explore_viz")
               for obj in vars(mod).values() if isinstance(obj, CPUDispatcher)]
    before = {id(k): len(k.signatures) for k in kernels}
    session.set_playing(False)
    for _ in range(30):  # what Play does, step by step
        if not session.step():
            session.reset()
        app.refresh()
    late = sorted({k.__name__ for k in kernels if len(k.signatures) != before[id(k)]})
    print(json.dumps({"kernels": len(kernels), "compiled_after_ready": late, "policy": session.runs[0].policy_spec}))
finally:
    app.stop()
"""


@pytest.mark.timeout(1200)
def test_the_first_play_after_ready_compiles_nothing(tmp_path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}  # a first launch
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))), timeout=1100)
    assert done.returncode == 0, done.stderr[-2000:]
    facts = json.loads(next(line for line in done.stdout.splitlines() if line.startswith('{"kernels"')))
    assert facts["kernels"] > 10  # the package's kernels were found (env, baselines, features)
    assert facts["compiled_after_ready"] == []
    assert facts["policy"].endswith("case4")
