"""Detector timing: ms per tile at the model's input size, batched and one per ``run``, and per raw image at the baseline size.

    python -m hazviz.detect.speed [--model FILE] [--tiles 16] [--repeats 20]

Prints medians; the first runs are warm-up. On a shared machine run it with nothing else busy.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hazviz.detect.loading import load_detector_for
from hazviz.detect.onnx import OnnxDetector
from hazviz.params import DetectorParams


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def measure(detector: OnnxDetector, tiles: int = 16, repeats: int = 20, raw_size: tuple[int, int] = (1280, 720),
            baseline_size: int = 640) -> dict[str, float]:
    """Median ms per tile for one batched ``detect`` of ``tiles`` tiles and for one ``detect`` per tile,
    and ms per raw image (``raw_size``) through :func:`hazviz.detect.merge.detect_baseline`."""
    from hazviz.detect.merge import detect_baseline

    rng = np.random.default_rng(0)
    w, h = detector.input_size
    images = list(rng.integers(0, 256, (tiles, h, w, 3), dtype=np.uint8))
    raw = rng.integers(0, 256, (raw_size[1], raw_size[0], 3), dtype=np.uint8)
    params = DetectorParams(baseline_size=baseline_size)
    batch_size = detector.batch_size
    try:
        batched = median_ms(lambda: detector.detect(images, 0.3, 0.5), repeats) / tiles
        detector.batch_size = 1
        single = median_ms(lambda: detector.detect(images, 0.3, 0.5), repeats) / tiles
    finally:
        detector.batch_size = batch_size
    baseline = median_ms(lambda: detect_baseline(detector, raw, params), repeats)
    return {"ms_per_tile_batched": batched, "ms_per_tile_single": single, "ms_per_raw_image": baseline,
            "batch_size": float(batch_size), "tiles": float(tiles)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--model", default="")
    parser.add_argument("--tiles", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--baseline-size", type=int, default=640)
    args = parser.parse_args(argv)
    det = load_detector_for(DetectorParams(model=str(args.model)))
    r = measure(det, args.tiles, args.repeats, baseline_size=args.baseline_size)
    print(f"model {det.path} ({det.layout}, input {det.input_size}, dynamic {det.dynamic})")
    print(f"  {r['ms_per_tile_batched']:.2f} ms per {det.input_size[0]}x{det.input_size[1]} tile batched "
          f"({int(r['tiles'])} tiles, batches of {int(r['batch_size'])})")
    print(f"  {r['ms_per_tile_single']:.2f} ms per tile, one run per tile")
    print(f"  {r['ms_per_raw_image']:.2f} ms per 1280x720 raw image at long side {args.baseline_size}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
