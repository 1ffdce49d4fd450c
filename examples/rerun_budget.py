"""What recording costs: logging ms per frame, recording MB per frame, and the process's memory
over a long run (frames are cycled, so any dataset gives a long run).

    python examples/rerun_budget.py [DATASET] --count 200 [--out /tmp/budget.rrd]

DATASET defaults to the bundled sample. The shipped detector is used when it exists.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import psutil

from hazviz.data.sources.folder import Dataset
from hazviz.errors import ModelError
from hazviz.params import DetectorParams, Params
from hazviz.pipeline import Pipeline
from hazviz.viz.recording.stream import open_recording
from hazviz.viz.recording.frame_logger import log_frame
from hazviz.viz.recording.static import log_static


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default=None)
    parser.add_argument("--count", type=int, default=200, help="frames to record (the dataset is cycled)")
    parser.add_argument("--out", type=Path, default=None, help="recording to write (default: a temporary file)")
    args = parser.parse_args()

    dataset = Dataset(args.dataset) if args.dataset else Dataset()
    try:
        from hazviz.detect.loading import load_detector_for

        detector = load_detector_for(DetectorParams())
    except ModelError as exc:
        print(f"no detector ({exc}): geometry only")
        detector = None
    pipeline = Pipeline(Params(), detector=detector)
    out = args.out or Path(tempfile.mkdtemp()) / "budget.rrd"
    recording = open_recording("budget", save=out, frames=args.count)  # as hazviz run: no footer above 300 frames
    rec = recording.rec
    log_static(rec, dataset.categories)
    process = psutil.Process()
    log_ms, rss = [], []
    t0 = time.perf_counter()
    for n in range(args.count):
        frame = dataset[n % len(dataset)]
        result = pipeline.run(frame)
        # a running frame number, so that every logged frame is a new one
        log_ms.append(log_frame(rec, result, frame_time=n, class_names=dataset.categories))
        del result, frame
        if n % 25 == 0 or n == args.count - 1:
            rss.append((n, process.memory_info().rss / 2**20))
    recording.close()
    seconds = time.perf_counter() - t0
    w, h = dataset[0].size
    print(f"{args.count} frames of {dataset.root.name} ({w}x{h}) in {seconds:.1f} s")
    print(f"logging: mean {statistics.mean(log_ms):.1f} ms/frame, median {statistics.median(log_ms):.1f} ms")
    print(f"recording: {out.stat().st_size / 1e6 / args.count:.2f} MB/frame ({out.stat().st_size / 1e6:.1f} MB in {out})")
    print("RSS (MiB) by frame: " + ", ".join(f"{n}: {m:.0f}" for n, m in rss))


if __name__ == "__main__":
    main()
