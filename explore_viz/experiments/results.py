"""Evaluation results on disk: ``results.json`` (arguments, exact summaries, one line per
episode) and ``curves.npz`` (every episode's per-step team coverage, compressed), small enough to
commit (a 100-episode evaluation of six policies: under 500 kB each) and diffed by line."""

from __future__ import annotations

import io
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from explore_viz.env import EnvConfig, metrics
from explore_viz.errors import UserError
from explore_viz.fileio import atomic_write_bytes, atomic_write_text, read_json

def nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, dict):
        return {k: nan_to_none(v) for k, v in x.items()}
    if isinstance(x, list):
        return [nan_to_none(v) for v in x]
    return x


RESULTS_FORMAT = "explore-viz-results"
RESULTS_VERSION = 2  # 1: coverage curves inline in results.json; 2: in curves.npz
CURVE_SCALE = 10_000  # curves are rounded to 4 decimals: stored exactly as integers of 1e-4


def save_results(out: Path, config: EnvConfig, args_dict: dict[str, Any],
                 results: dict[str, list[metrics.EpisodeResult]], summaries: dict[str, dict[str, Any]],
                 environments: dict[str, dict[str, Any]] | None = None) -> None:
    """``results.json`` (arguments, summaries, one line per episode) and ``curves.npz`` (every
    episode's per-step team coverage, compressed): small enough to commit, re-evaluations diff by
    line. The curves are written first; ``read_results`` checks that the two agree. ``environments``:
    per result, the environment it ran in, its study case and where it ran outside its training
    condition (``env_resolution.Comparison.record``); ``env_config`` is the comparison's shared one."""
    out.mkdir(parents=True, exist_ok=True)
    names = list(results)
    arrays: dict[str, np.ndarray] = {"policies": np.array(names, dtype=str)}
    for i, name in enumerate(names):
        parts = []
        for r in results[name]:
            units = np.rint(np.asarray(r.coverage_curve, dtype=np.float64) * CURVE_SCALE).astype(np.int64)
            parts.append(np.diff(units, prepend=0))  # steady curves: mostly zeros, they compress well
        arrays[f"coverage_delta_{i}"] = (np.concatenate(parts) if parts else np.zeros(0)).astype(np.int32)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(out / "curves.npz", buf.getvalue())
    head = {"format": RESULTS_FORMAT, "version": RESULTS_VERSION, "args": args_dict, "env_config": config.to_dict(),
            **({"environments": environments} if environments is not None else {}), "summary": summaries,
            "curves": "curves.npz: coverage_delta_<i> (policy i of 'policies'), per episode in order, "
                      f"steps_run steps each, int differences of coverage x {CURVE_SCALE}"}
    text = json.dumps(nan_to_none(head), indent=2)[:-2] + ',\n  "episodes": {'
    blocks = []
    for name in names:
        lines = [json.dumps(nan_to_none({k: v for k, v in asdict(r).items() if k != "coverage_curve"}))
                 for r in results[name]]
        blocks.append(f"\n    {json.dumps(name)}: [\n      " + ",\n      ".join(lines) + "\n    ]")
    atomic_write_text(out / "results.json", text + ",".join(blocks) + "\n  }\n}\n")


def read_results(out: Path) -> tuple[EnvConfig, dict[str, Any], dict[str, list[metrics.EpisodeResult]],
                                       dict[str, dict[str, Any]]]:
    """(env config, arguments, episodes, summaries) of an evaluation folder, either version."""
    out = Path(out)
    data = read_json(out / "results.json", "results")
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), dict):
        raise UserError(f"{out / 'results.json'}: not an explore-viz results file")
    fields = {f for f in metrics.EpisodeResult.__dataclass_fields__}
    results = {name: [metrics.EpisodeResult(**{k: v for k, v in e.items() if k in fields}) for e in eps]
               for name, eps in data["episodes"].items()}
    if data.get("version", 1) >= 2:
        try:
            with np.load(out / "curves.npz", allow_pickle=False) as z:
                stored = [str(n) for n in z["policies"]]
                deltas = [z[f"coverage_delta_{i}"] for i in range(len(stored))]
        except (OSError, KeyError, ValueError) as e:
            raise UserError(f"{out / 'curves.npz'}: cannot read ({e})") from None
        if stored != list(results):
            raise UserError(f"{out / 'curves.npz'} does not match results.json (policies {stored})")
        for (name, rs), delta in zip(results.items(), deltas):
            lengths = [r.steps_run for r in rs]
            if sum(lengths) != len(delta):
                raise UserError(f"{out / 'curves.npz'} does not match results.json ({name}: {len(delta)} steps, "
                                f"the episodes ran {sum(lengths)})")
            for r, part in zip(rs, np.split(delta.astype(np.int64), np.cumsum(lengths)[:-1])):
                r.coverage_curve = (np.cumsum(part) / CURVE_SCALE).tolist()
    try:
        config = EnvConfig.from_dict(data["env_config"])
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{out / 'results.json'}: bad env_config ({e})") from None
    return config, data.get("args", {}), results, data.get("summary", {})


def read_environments(out: Path) -> dict[str, EnvConfig]:
    """The environment every policy of an evaluation folder ran in (older folders, without a
    record per policy: the shared ``env_config`` for each)."""
    config, _, results, _ = read_results(out)
    data = read_json(Path(out) / "results.json", "results")
    records = data.get("environments") or {}
    try:
        return {name: EnvConfig.from_dict(records[name]["env_config"]) if name in records else config
                for name in results}
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{Path(out) / 'results.json'}: bad environments record ({e})") from None


def compact_results(out: Path) -> None:
    """Rewrite an evaluation folder's results in the current format (plots and CSV untouched):
    ``python -c "from explore_viz.experiments.results import compact_results; compact_results('DIR')"``."""
    config, args_dict, results, summaries = read_results(Path(out))
    environments = read_json(Path(out) / "results.json", "results").get("environments")
    save_results(Path(out), config, args_dict, results, summaries, environments=environments)


__all__ = ["save_results", "read_results", "read_environments", "compact_results", "nan_to_none", "RESULTS_FORMAT",
           "RESULTS_VERSION"]
