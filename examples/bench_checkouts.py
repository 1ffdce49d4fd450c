"""Cold per-stage times of two or more hazviz checkouts on the same frames, run in turn (a benchmark, not a test).

    python examples/bench_checkouts.py data/paper --frames 0:360:15 --rounds 2 \
        old=/tmp/old-checkout new=.

Each round runs every checkout once, in a process of its own with ``PYTHONPATH`` set to it, so
one machine's drifting load falls on all of them alike. Every frame is run ``--repeat`` times
with the pipeline's cache cleared (the baselines off), and each run's stage times
(``FrameResult.timings_ms``), its process CPU time over all threads, its detector pixels and the
load average go to ``--out`` as JSON lines. The summary prints each stage's p50 (p95), end to end
(cloud .. merge) and CPU p50 per checkout.

It reads only what every hazviz checkout since dense inference has (``Pipeline.run``, the frame
sources, ``timings_ms``), so an older checkout can be measured beside today's.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

STAGES = ("cloud", "planes", "view", "tiles", "warp", "detector", "merge")


def measure(source: str, frames: list[int], repeat: int, tag: str, out: str, updates: dict) -> None:
    """The child process: time ``frames`` of ``source`` with the imported checkout's pipeline."""
    from hazviz.data.sources import as_source
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline

    src = as_source(source)
    params = Params().update({"detector.baseline": False, **updates})
    try:
        from hazviz.detect.loading import load_detector_for
        detector = load_detector_for(params.detector, categories=src.categories)
    except ImportError:  # checkouts before the one detector loader
        from hazviz.detect.onnx import load_detector
        detector = load_detector(params.detector.model, names=params.detector.names, categories=src.categories)
    pipeline = Pipeline(params, detector=detector)
    pipeline.run(src[frames[0]], params)  # warm-up: sessions, allocator
    with open(out, "a") as f:
        for i in frames:
            frame = src[i]
            for _ in range(repeat):
                pipeline.clear()
                cpu = time.process_time()
                result = pipeline.run(frame, params)
                images = getattr(result, "region_images", None) or []
                f.write(json.dumps({"tag": tag, "frame": i, "t": result.timings_ms,
                                    "cpu": (time.process_time() - cpu) * 1e3,
                                    "px": sum(im.shape[0] * im.shape[1] for im in images),
                                    "load": os.getloadavg()[0]}) + "\n")


def summary(out: str) -> str:
    """One line per checkout: each stage's p50 (p95) ms, end to end p50 / p95, CPU p50, pixels p50."""
    rows: dict[str, list[dict]] = {}
    for line in Path(out).read_text().splitlines():
        row = json.loads(line)
        rows.setdefault(row["tag"], []).append(row)
    lines = ["checkout " + "".join(f"{s:>14}" for s in STAGES) + "   e2e p50 / p95   CPU p50  px p50   load"]
    for tag, rs in rows.items():
        times = {s: np.array([r["t"].get(s, 0.0) for r in rs]) for s in STAGES}
        e2e = sum(times.values())
        cells = "".join(f"{np.median(t):7.1f}({np.percentile(t, 95):5.1f})" for t in times.values())
        lines.append(f"{tag:8} {cells} {np.median(e2e):7.1f} / {np.percentile(e2e, 95):6.1f} "
                     f"{np.median([r['cpu'] for r in rs]):8.1f} {np.median([r['px'] for r in rs]) / 1e3:6.0f}k "
                     f"{np.mean([r['load'] for r in rs]):6.2f}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", help="a dataset folder (or any source hazviz reads)")
    ap.add_argument("checkouts", nargs="+", metavar="NAME=PATH", help="checkouts to compare, each a name and a path")
    ap.add_argument("--frames", default="0:18", metavar="A:B[:STEP]", help="frame indices, Python slice rules")
    ap.add_argument("--repeat", type=int, default=1, help="cold runs per frame in each round")
    ap.add_argument("--rounds", type=int, default=2, help="rounds of every checkout in turn")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a parameter for every checkout")
    ap.add_argument("--out", default="data/bench/checkouts.jsonl", help="JSON lines, appended to")
    ap.add_argument("--child", nargs=2, metavar=("TAG", "FRAMES"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    updates = {}
    for kv in args.set:
        key, value = kv.split("=", 1)
        try:
            updates[key] = json.loads(value)
        except json.JSONDecodeError:
            updates[key] = value
    if args.child:
        measure(args.source, [int(i) for i in args.child[1].split(",")], args.repeat, args.child[0], args.out, updates)
        return
    n = len(__import__("hazviz.data.sources", fromlist=["as_source"]).as_source(args.source))
    frames = list(range(n))[slice(*(int(p) if p else None for p in args.frames.split(":")))]
    out = Path(args.out).resolve()  # the children run in / so that no checkout is imported from the cwd
    out.parent.mkdir(parents=True, exist_ok=True)
    source = str(Path(args.source).resolve()) if Path(args.source).exists() else args.source
    for _ in range(args.rounds):
        for spec in args.checkouts:
            tag, path = spec.split("=", 1)
            env = {**os.environ, "PYTHONPATH": str(Path(path).resolve())}
            subprocess.run([sys.executable, str(Path(__file__).resolve()), source, spec, "--child", tag,
                            ",".join(map(str, frames)), "--repeat", str(args.repeat), "--out", str(out),
                            *[word for kv in args.set for word in ("--set", kv)]], env=env, check=True, cwd="/")
    print(summary(str(out)))


if __name__ == "__main__":
    main()
