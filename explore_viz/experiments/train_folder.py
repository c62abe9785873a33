"""A training run's folder on disk (``explore-viz train --out``): its checkpoint, its curve
(train.csv, train.png), what of a policy or a run it already holds, and the refusal of an --out that
this run would destroy."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from explore_viz.errors import UserError
from explore_viz.experiments.train_args import TrainArgs, run_identity
from explore_viz.fileio import atomic_write_bytes, atomic_write_text, check_writable_output
from explore_viz.learn import checkpoint as ckpt
from explore_viz.learn.happo import Happo

CSV_FIELDS = ["update", "agent_steps", "episodes", "wall_s", "ep_return", "ep_coverage", "ep_success", "ep_length",
              "mean_reward", "policy_loss", "value_loss", "entropy", "clip_frac", "approx_kl", "collect_s", "train_s"]


class Run:
    """The state of one training run on disk."""

    def __init__(self, args: TrainArgs) -> None:
        self.args = args
        self.out = Path(args.out)
        self.ckpt_dir = self.out / "checkpoint"
        self.csv_path = self.out / "train.csv"

    def save(self, trainer: Happo, wall_s: float, extra: dict[str, Any]) -> None:
        tensors, meta = trainer.state_tensors()
        meta.update({"identity": run_identity(self.args), "wall_s": wall_s, "extra": extra})
        ckpt.save_checkpoint(self.ckpt_dir, tensors, meta)

    def load(self, trainer: Happo) -> dict[str, Any]:
        meta = ckpt.read_checkpoint_state(self.ckpt_dir)
        ident = run_identity(self.args)
        saved = meta.get("identity", {})
        defaults = run_identity(TrainArgs())
        # A key newer than the checkpoint matches when it holds its default.
        diff = [k for k in ident if saved.get(k, defaults[k]) != ident[k]]
        if diff:
            k = diff[0]
            raise UserError(f"--resume: {k} is {ident[k]!r} but the checkpoint in {self.ckpt_dir} used "
                            f"{saved.get(k, defaults[k])!r}")
        trainer.load_state_tensors(ckpt.load_tensors(self.ckpt_dir / ckpt.CHECKPOINT_FILE), meta)
        return meta

    def holds(self) -> list[str]:
        """What of a policy or a run ``out`` already holds (files this run would replace)."""
        if not self.out.is_dir():
            return []
        found = ["checkpoint"] if ckpt.has_checkpoint(self.ckpt_dir) else []  # not a half-written first one
        found += [n for n in ("policy.json", "train.csv", "train.png") if (self.out / n).exists()]
        return found + (["agent_<k>.safetensors"] if any(self.out.glob("agent_*.safetensors")) else [])

    def csv_rows(self) -> list[dict[str, str]]:
        if not self.csv_path.is_file():
            return []
        with open(self.csv_path, newline="") as fh:
            return list(csv.DictReader(fh))

    def write_csv(self, rows: list[dict[str, Any]]) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        fh = io.StringIO(newline="")
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
        atomic_write_text(self.csv_path, fh.getvalue())  # a full disk leaves the old file, no temp

    def plot(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        x = np.array([float(r["agent_steps"]) for r in rows]) / 1e6
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
        for ax, key, label in zip(axes, ("ep_return", "ep_coverage", "ep_success"),
                                  ("episode return (mean over agents)", "team coverage at episode end",
                                   "share of episodes reaching the target")):
            y = np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])
            ax.plot(x, y, lw=0.8, alpha=0.5)
            if len(y) >= 5:
                k = max(1, len(y) // 20)
                smooth = np.convolve(np.nan_to_num(y, nan=np.nanmean(y)), np.ones(k) / k, mode="valid")
                ax.plot(x[k - 1:], smooth, lw=1.6)
            ax.set_xlabel("agent-steps (millions)")
            ax.set_title(label, fontsize=10)
        fig.suptitle(f"HAPPO, study case {self.args.case}, seed {self.args.seed}")
        fig.tight_layout()
        png = io.BytesIO()
        fig.savefig(png, format="png", dpi=100)
        plt.close(fig)
        atomic_write_bytes(self.out / "train.png", png.getvalue())


def check_out(run: Run, args: TrainArgs) -> None:
    """Refuse an --out that cannot be written, or whose policy or run this one would destroy."""
    try:
        check_writable_output(run.out, "--out")
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.resume and args.overwrite:
        raise UserError("--resume continues the run in --out, --overwrite starts over: pass one of them")
    has_ckpt = ckpt.has_checkpoint(run.ckpt_dir)
    if args.resume:
        if not has_ckpt:
            raise UserError(f"--resume: no checkpoint in {run.ckpt_dir}")
        return
    held = run.holds()
    if held and not args.overwrite:
        if has_ckpt:
            raise UserError(f"{run.out} already holds a training run: pass --resume to continue it, "
                            "--overwrite to start over, or choose another --out")
        raise UserError(f"{run.out} already holds a policy ({', '.join(held)}): pass --overwrite to replace it "
                        "or choose another --out")
