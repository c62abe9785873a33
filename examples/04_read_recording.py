"""Record a headless episode to a rerun .rrd file, then read it back with rerun's own reader
(``rerun.chunk.RrdReader``): every entity, and the team-coverage curve.

    python examples/04_read_recording.py --steps 100
    rerun examples-out/04_read_recording/episode.rrd     # to look at it
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from rerun.chunk import RrdReader

from explore_viz.cli import main as explore_viz


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="frontier")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--out", type=Path, default=Path("examples-out/04_read_recording"))
    args = parser.parse_args(argv)

    args.out.mkdir(parents=True, exist_ok=True)
    rrd = args.out / "episode.rrd"
    code = explore_viz(["record", "--policy", args.policy, "--out", str(rrd), "--steps", str(args.steps),
                        "--no-progress"])
    if code:
        return code

    rows: Counter[str] = Counter()
    coverage: dict[int, float] = {}
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        batch = chunk.to_record_batch()  # a pyarrow RecordBatch: one column per component (and timeline)
        rows[chunk.entity_path] += batch.num_rows
        if chunk.entity_path == "/metrics/team_coverage" and "Scalars:scalars" in batch.schema.names:
            steps = batch.column("step").to_pylist()
            values = batch.column("Scalars:scalars").to_pylist()
            coverage.update((s, v[0]) for s, v in zip(steps, values) if v)
    print(f"{rrd}: {len(rows)} entities")
    for path, count in sorted(rows.items()):
        print(f"  {path:<36} {count:5d} rows")
    last = max(coverage)
    print(f"team coverage: step 1 {coverage[min(coverage)]:.3f} ... step {last} {coverage[last]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
