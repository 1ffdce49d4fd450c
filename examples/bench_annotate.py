"""Autosave cost of ``hazviz annotate``: one change (a label added to a frame) written to a COCO file
of a 1000-frame source whose every frame is labelled with 13 signs, as the panel does after every
change. Prints the median, 95th percentile and worst time per change, and the file size.

    PYTHONPATH=. python examples/bench_annotate.py [--frames 1000] [--changes 200] [--dir data/bench_annotate]

The file is written through hazviz.safe_io (temp file, fsync, rename), so the figure includes the
disk: run it on the disk your labels will live on.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hazviz.labelling.outline import box_outline
from hazviz.labelling.store import FrameLabels, FrameSlot, Label, LabelStore


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--changes", type=int, default=200)
    ap.add_argument("--dir", default="data/bench_annotate")
    args = ap.parse_args()
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "annotations.json"
    path.unlink(missing_ok=True)
    rng = np.random.default_rng(0)
    slots = [FrameSlot(f"{i:06d}", f"color/{i:06d}.png", i + 1) for i in range(args.frames)]
    store = LabelStore(path, slots, (1280, 720))

    def sign() -> Label:
        x, y = rng.uniform(0, 1200), rng.uniform(0, 640)
        return Label(int(rng.integers(1, 14)), box_outline(np.array([x, y, x + 60, y + 70])), "view")

    for i in range(args.frames):
        store.set(i, FrameLabels(True, tuple(sign() for _ in range(13))), save=False)
    store.save(overwrite=True)
    wall, cpu = [], []
    for _ in range(args.changes):
        i = int(rng.integers(0, args.frames))
        labels = store[i]
        t0, c0 = time.perf_counter(), time.process_time()
        store.set(i, replace(labels, labels=labels.labels[1:] + (sign(),)))  # one change, autosaved
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    t, c = np.array(wall), np.array(cpu)
    load = os.getloadavg()[0]
    # on a shared machine the wall time mostly measures the wait for a core; the CPU time is this process's own
    print(f"{args.frames} frames x 13 signs ({path.stat().st_size / 1e6:.1f} MB), {args.changes} changes: autosave "
          f"per change wall p50 {np.median(t):.1f} ms, p95 {np.percentile(t, 95):.1f} ms, max {t.max():.1f} ms; "
          f"CPU p50 {np.median(c):.1f} ms, p95 {np.percentile(c, 95):.1f} ms (load average {load:.1f})")


if __name__ == "__main__":
    main()
