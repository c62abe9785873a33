"""Ray faults on real local Ray: a stale ``ray_current_cluster`` file (what an earlier ``ray start``
leaves) is not joined by embedded Ray (here; `sweep` and `evaluate --ray` meet one in
test_sweep.py and test_evaluate_ray.py), and a sweep on a two-node cluster that loses its worker node
mid-trial finishes every trial in the same command, Ray's own output in OUT/ray.log."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ray_helpers import ray_temp_dir, stale_cluster_file  # noqa: F401 (a fixture)

pytest.importorskip("ray")
ROOT = Path(__file__).resolve().parents[1]
TINY = ["--set", "grid_size=12", "--set", "agents=2", "--set", "num_envs=2", "--set", "max_steps=20"]


def cli(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "explore_viz.cli", *args], env=env, cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_ray_output_on_stdout_and_stderr_goes_to_the_log(tmp_path, capfd) -> None:
    """Ray's driver prints the raylet's error messages (a dying node's state dump) to stdout and
    its loggers write to stderr: both go to the log; the yielded stream is the terminal's stderr."""
    from explore_viz.learn import ray_cluster

    log = tmp_path / "ray.log"
    with ray_cluster.logs_to(log) as terminal:
        print("(raylet) [state-dump] on stdout")
        os.write(1, b"C++ core worker on fd 1\n")
        print("logger on stderr", file=sys.stderr)
        os.write(2, b"C++ core worker on fd 2\n")
        print("sweep: 1 running", file=terminal)
    print("after")
    out, err = capfd.readouterr()
    assert out == "after\n" and err == "sweep: 1 running\n"
    assert log.read_text().splitlines() == ["(raylet) [state-dump] on stdout", "C++ core worker on fd 1",
                                            "logger on stderr", "C++ core worker on fd 2"]


def test_embedded_ray_does_not_join_a_stale_cluster_file(ray_temp_dir) -> None:
    import ray

    from explore_viz.learn import ray_cluster

    stale_cluster_file(ray_temp_dir)
    with pytest.raises(ValueError, match="existing cluster"):  # the file is read: a bare init would join it
        ray.init(num_cpus=1)
    ray_cluster.connect(None, num_cpus=1)
    try:
        assert ray.get(ray.remote(lambda: 6 * 7).remote(), timeout=120) == 42
        assert ray.cluster_resources().get("CPU") == 1.0  # its own Ray: the CPUs it was given
    finally:
        ray_cluster.disconnect()


@pytest.mark.slow
@pytest.mark.timeout(900)  # a cluster, a sweep and its retries: ~5 min on a 2-core machine at load 9
def test_a_sweep_that_loses_its_worker_node_mid_trial_finishes_every_trial(ray_temp_dir, tmp_path) -> None:
    """Head node without CPUs, worker node A with two: both trials run on A. Once a trial has
    reported a checkpoint A is killed (every process of it) and node B joins: Tune retries both
    trials there from their last checkpoint (FailureConfig), the one command ends 2/2 done, exit 0,
    and the raylet's dying words (its state dump) go to OUT/ray.log, not to the terminal."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False},
                      enable_token_auth=False)  # token mode would write ~/.ray/auth_token
    try:
        node_a = cluster.add_node(num_cpus=2)
        out = tmp_path / "sw"
        # four updates a trial, a checkpoint after each: A dies with three or more still to run
        p = cli("sweep", "--case", "4", "--seed", "0", "1", "--out", str(out), "--address", cluster.address,
                "--set", "episodes=8", "--set", "checkpoint_every=1", *TINY, "--val-episodes", "0")
        deadline = time.monotonic() + 600
        while p.poll() is None and time.monotonic() < deadline and not list(out.glob(".tune/sweep/*/checkpoint_*")):
            time.sleep(0.1)
        assert p.poll() is None, p.communicate()[0]
        cluster.remove_node(node_a, allow_graceful=False)
        cluster.add_node(num_cpus=2)
        text, _ = p.communicate(timeout=600)
    finally:
        cluster.shutdown()
    assert p.returncode == 0, text
    assert "lost its worker or node; retrying from its last checkpoint" in text
    assert "2/2 trials done" in text
    rows = json.loads((out / "sweep.json").read_text())["trials"]
    assert [(r["status"], r["updates"]) for r in rows] == [("done", 4), ("done", 4)]
    assert "state-dump" not in text and "(raylet)" not in text  # Ray's words went to OUT/ray.log


def test_embedded_ray_that_cannot_start_says_so_not_address_none(monkeypatch) -> None:
    import ray

    from explore_viz.errors import UserError
    from explore_viz.learn import ray_cluster

    def refuse(**kwargs):
        raise RuntimeError("Failed to start the GCS server\nmore lines")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", refuse)
    with pytest.raises(UserError) as err:
        ray_cluster.connect(None, num_cpus=1)
    assert str(err.value) == "cannot start embedded Ray (Failed to start the GCS server)"
