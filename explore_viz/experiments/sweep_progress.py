"""What a sweep reports: its progress on the terminal, one line per trial event (running, done,
failed, a retry after a lost node, the best so far) while Ray's own output goes to OUT/ray.log,
and its tables (sweep.json, sweep.md)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from explore_viz.fileio import atomic_write_text
from explore_viz.learn import checkpoint as ckpt

# Where the progress lines go: the terminal's stderr while Ray's own output goes to OUT/ray.log
# (ray_cluster.logs_to). Not an attribute of the callback: Tune pickles its callbacks.
terminal: list[TextIO] = []  # the stream in use (set by the sweep for the time of the fit)


def say(text: str) -> None:
    print(text, file=terminal[-1] if terminal else sys.stderr, flush=True)


def progress_callback(n_trials: int, max_failures: int) -> Any:
    from ray import tune

    class SweepProgress(tune.Callback):
        """One terminal line per trial event (at most every 5 s for results): running, done, failed, best."""

        def __init__(self) -> None:
            self.last_print = 0.0
            self.best: tuple[float, str] | None = None
            self.ended: dict[str, str] = {}  # trial id -> done | failed (Tune updates its status later)

        def _line(self, trials: list[Any], force: bool = False) -> None:
            if not force and time.monotonic() - self.last_print < 5:
                return
            self.last_print = time.monotonic()
            state = [self.ended.get(t.trial_id) or {"TERMINATED": "done", "ERROR": "failed", "RUNNING": "running"}
                     .get(t.status, "pending") for t in trials]
            best = f" | best so far: {self.best[1]}" if self.best else ""
            say(f"sweep: {state.count('running')} running, {state.count('done')} done, {state.count('failed')} "
                 f"failed, {n_trials - len(trials) + state.count('pending')} pending of {n_trials}{best}")

        def on_trial_result(self, iteration: int, trials: list[Any], trial: Any, result: dict, **info: Any) -> None:
            if "val_robustness" in result:
                score = result["val_robustness"] * 1e4 - or_inf(result.get("val_n_steps"))
                text = (f"{trial.config['trial']['name']} validation robustness {result['val_robustness']:.2f}, "
                        f"n_steps {result.get('val_n_steps', math.nan):.1f}")
                if self.best is None or score > self.best[0]:
                    self.best = (score, text)
            self._line(trials)

        def on_trial_complete(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            if trial.error_file is None:  # a failing trial gets on_trial_error next
                error = (trial.last_result or {}).get("user_error")
                self.ended[trial.trial_id] = "failed" if error else "done"
                if error:
                    say(f"sweep: trial {trial.config['trial']['name']} failed: {error}")
                self._line(trials, force=True)

        def on_trial_recover(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            say(f"sweep: trial {trial.config['trial']['name']} lost its worker or node; retrying from its last "
                 f"checkpoint (retry {trial.run_metadata.num_failures} of {max_failures})")

        def on_trial_error(self, iteration: int, trials: list[Any], trial: Any, **info: Any) -> None:
            self.ended[trial.trial_id] = "failed"
            say(f"sweep: trial {trial.config['trial']['name']} failed")
            self._line(trials, force=True)

    return SweepProgress()


def or_inf(v: Any) -> float:
    return math.inf if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def best_per_case(rows: list[dict[str, Any]]) -> dict[str, str]:
    """Highest validation robustness, then fewest steps, among finished trials of each case."""
    best: dict[str, str] = {}
    for case in sorted({r["case"] for r in rows}):
        done = [r for r in rows if r["case"] == case and r["val_robustness"] is not None]
        if done:
            b = max(done, key=lambda r: (r["val_robustness"], -or_inf(r["val_n_steps"])))
            best[str(case)] = b["trial"]
    return best


def format_markdown(rows: list[dict[str, Any]], best: dict[str, str], split: dict[str, str] | None = None) -> str:
    f = lambda v, d: "—" if v is None else f"{v:.{d}f}"  # noqa: E731
    lines = ["| trial | case | seed | config | status | updates | wall-clock (s) | val n_steps | val 𝒥 | "
             "val robustness |", "|---|---:|---:|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        cfg = ", ".join(f"{k}={v}" for k, v in r["config"].items()) or "—"
        status = r["status"] if not r["error"] else f"error: {r['error'].replace('|', '/')}"
        lines.append(f"| {r['trial']} | {r['case']} | {r['seed']} | {cfg} | {status} | {r['updates']} | "
                     f"{r['wall_s']:.1f} | {f(r['val_n_steps'], 1)} | {f(r['val_jaccard'], 3)} | "
                     f"{f(r['val_robustness'], 2)} |")
    lines += ["", "Best trial per case (validation robustness, then n_steps): "
              + ("; ".join(f"case {c}: {n}" + (f" (not one environment: {split[c]})" if c in (split or {}) else "")
                           for c, n in best.items()) or "none finished")]
    return "\n".join(lines) + "\n"


def write_tables(root: Path, spec: dict[str, Any], rows: list[dict[str, Any]], state: str) -> str:
    """sweep.json and sweep.md (atomic); returns sweep.md's text. A case whose finished trials ran
    in different environments is said so (``env_resolution.disagreements``)."""
    from explore_viz.experiments.env_resolution import disagreements

    split = disagreements((r["case"], r["folder"]) for r in rows if r["val_robustness"] is not None)
    best, extra = best_per_case(rows), ({"not_one_environment": split} if split else {})
    ckpt.save_json_atomic(root / "sweep.json", {"spec": spec, "state": state, "trials": rows, "best": best, **extra})
    atomic_write_text(root / "sweep.md", text := format_markdown(rows, best, split))
    return text
