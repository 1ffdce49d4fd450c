"""Per-stage timings of the synthetic generator, in one process (no workers).

    .venv/bin/python examples/bench_synth.py --count 12

Prints wall and CPU milliseconds per frame for scene building, rendering (colour + true depth),
the depth model and encoding (JPEG + 16-bit PNG), and the resulting frames per second per core.
On a shared machine the CPU figures are the ones to compare.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hazviz.synth.depth import sensor_depth
from hazviz.synth.placards import placard_rgba
from hazviz.synth.protocols import build_scene, frame_specs
from hazviz.synth.render import render
from hazviz.synth.writer import encode_depth_png, encode_jpeg
from hazviz.synth.yolo import crop_jobs, crop_scene


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=12)
    p.add_argument("--crops", type=int, default=40)
    a = p.parse_args()
    t0 = time.perf_counter()
    for cid in range(1, 14):
        placard_rgba(cid)
    print(f"placard masters (13 x 1024 px, once per process): {time.perf_counter() - t0:.2f} s")
    stages = {k: [0.0, 0.0] for k in ("scene", "render", "depth", "encode")}
    specs = frame_specs("paper", 360, 0)[:: max(1, 360 // a.count)][: a.count]
    for spec in specs:
        rng = np.random.default_rng(spec.seed)
        marks = [(time.perf_counter(), time.process_time())]
        scene = build_scene(spec, rng)
        marks.append((time.perf_counter(), time.process_time()))
        r = render(scene, rng)
        marks.append((time.perf_counter(), time.process_time()))
        d = sensor_depth(r, float(scene.camera.K[0, 0]), rng)
        marks.append((time.perf_counter(), time.process_time()))
        encode_jpeg(r.rgb, 92), encode_depth_png(d)
        marks.append((time.perf_counter(), time.process_time()))
        for k, (m0, m1) in zip(stages, zip(marks, marks[1:])):
            stages[k][0] += m1[0] - m0[0]
            stages[k][1] += m1[1] - m0[1]
    n = len(specs)
    print(f"paper frames 1280x720 ({n}):  stage  wall ms  cpu ms")
    for k, (w, c) in stages.items():
        print(f"  {k:8s} {1000 * w / n:8.1f} {1000 * c / n:8.1f}")
    wall, cpu = sum(v[0] for v in stages.values()), sum(v[1] for v in stages.values())
    print(f"  total    {1000 * wall / n:8.1f} {1000 * cpu / n:8.1f}   -> {n / cpu:.2f} frames/s per core (CPU time)")
    jobs = crop_jobs(__import__("pathlib").Path("/tmp"), "train", a.crops, 0)
    w0, c0 = time.perf_counter(), time.process_time()
    for job in jobs:
        rng = np.random.default_rng(job.seed)
        encode_jpeg(render(crop_scene(job, rng), rng).rgb, 90)
    w, c = time.perf_counter() - w0, time.process_time() - c0
    print(f"YOLO crops 320x320 ({a.crops}): {1000 * w / a.crops:.1f} ms wall, {1000 * c / a.crops:.1f} ms cpu "
          f"-> {a.crops / c:.1f} crops/s per core (CPU time)")


if __name__ == "__main__":
    main()
