"""How long the live app takes from a slider move to the updated result logged to rerun.

Runs the app's worker with no GUI (the same code path the panel drives) on a 1280x720 dataset,
changes one parameter at a time back and forth, and prints p50/p95 of the time from the request
to the pipeline and rerun logging having finished. Caches are warm, exactly as while dragging.

    .venv/bin/python examples/bench_app_latency.py [DATASET] [--repeats 24]

"pipeline" is the median of the stages' own time; the rest is rerun logging and the worker.
Targets (2-core machine): tile/detector parameters p50 <= 150 ms, plane parameters p50 <= 300 ms.
"""

from __future__ import annotations

import argparse

from hazviz.data.sources.folder import Dataset
from hazviz.bench import LATENCY_CHANGES, measure_latency

TARGETS_MS = {"tiles": 150, "detector": 150, "view": 150, "merge": 150, "planes": 300, "cloud": 300}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default=None, help="dataset folder (default: the bundled sample)")
    parser.add_argument("--repeats", type=int, default=24)
    parser.add_argument("--frame", type=int, default=0)
    args = parser.parse_args()
    dataset = Dataset(args.dataset)
    w, h = dataset.intrinsics.width, dataset.intrinsics.height
    print(f"{dataset.root}: frame {args.frame}, {w}x{h}")
    out = measure_latency(dataset, changes=LATENCY_CHANGES, repeats=args.repeats, frame=args.frame)
    print(f"{'parameter':28s} {'p50 ms':>8s} {'p95 ms':>8s} {'target':>7s} {'pipeline':>9s}  re-ran")
    for key, s in out.items():
        target = TARGETS_MS[key.split(".")[0]]
        print(f"{key:28s} {s['p50']:8.1f} {s['p95']:8.1f} {target:7d} {s['pipeline_p50']:9.1f}  {s['stages'] or 'nothing (no detector model)'}  (n={s['n']})")


if __name__ == "__main__":
    main()
