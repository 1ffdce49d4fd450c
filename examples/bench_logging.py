"""What logging one frame to rerun costs, entity family by entity family, and each logging lever
before/after: CPU time, measured in one process, A and B interleaved.

    python examples/bench_logging.py [--repeat 3]            # profile and levers
    python examples/bench_logging.py --whole [--repeat 3]     # FrameLogger.log alone, CPU ms per frame
    python examples/bench_logging.py --run                    # hazviz run's own loop into a file, as hazviz bench

Every frame of the bundled sample is run once through the pipeline (shipped defaults); the
results are then logged again and again to a file recording. ``--whole`` and ``--run`` use only
what every version of hazviz with a logging thread has, so the same command run against two
checkouts (``PYTHONPATH``), in turn, compares them. On a shared machine read the ratios, not the
absolute figures.
"""

from __future__ import annotations

import argparse
import functools
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.detect.loading import load_detector_for
from hazviz.params import Params
from hazviz.pipeline import Pipeline
from hazviz.viz.recording.static import log_static
from hazviz.viz.recording.stream import open_recording
from hazviz.viz.recording import frame_entities, frame_logger

ENTITY_WRITERS = ("log_camera", "log_views", "log_tiles", "log_cloud_and_planes", "log_scene_labels",
                  "log_detections", "log_numbers", "log_talk")
INNER = ("_log_view_image", "_log_crop", "_log_judged", "log_overlay", "park_view")


def sample_results():
    dataset = Dataset(SAMPLE_DIR)
    params = Params()
    pipeline = Pipeline(params, detector=load_detector_for(params.detector, dataset.categories))
    results = []
    for i in range(len(dataset)):
        pipeline.clear()
        results.append(pipeline.run(dataset[i]))
    return results, dict(dataset.categories)


def log_all(results, categories, jpeg_threads=None, in_order=True, timed=None):
    """Log ``results`` into a fresh file recording: (process CPU ms per frame, MB per frame)."""
    with tempfile.TemporaryDirectory() as tmp:
        recording = open_recording("bench-logging", save=Path(tmp) / "log.rrd", frames=len(results))
        log_static(recording.rec, categories)
        logger = frame_logger.FrameLogger.of(recording.rec)
        if jpeg_threads is not None:
            logger.jpegs.threads = jpeg_threads
        if hasattr(logger, "repeats"):
            logger.repeats.in_order = in_order
        c0 = time.process_time()
        for result in results:
            logger.log(result, class_names=categories)
        recording.close()
        cpu = time.process_time() - c0
        size = (Path(tmp) / "log.rrd").stat().st_size
    return 1e3 * cpu / len(results), size / 1e6 / len(results)


def profile(results, categories, repeat: int) -> None:
    """Thread CPU per frame of each entity writer, JPEGs encoded inline (so they count where they are made)."""
    spent = defaultdict(float)

    def timed(module, name, label):
        original = getattr(module, name)

        @functools.wraps(original)
        def wrapper(*args, **kwargs):
            t0 = time.thread_time()
            try:
                return original(*args, **kwargs)
            finally:
                spent[label] += time.thread_time() - t0
        setattr(module, name, wrapper)
        return original

    from hazviz.viz.recording import image_marks, jpeg as jpeg_module

    # the writers as FrameLogger calls them; the parts inside them where they are called from
    wrapped = [(frame_logger, name, name) for name in ENTITY_WRITERS]
    wrapped += [(frame_entities, name, f"  {name}") for name in INNER]
    wrapped += [(frame_entities, "png", "  PNG, no-depth mask"), (image_marks, "png", "  PNG, label overlays")]
    originals = {(module, name): timed(module, name, label) for module, name, label in wrapped}
    encode = jpeg_module.jpeg

    def jpeg_timed(rgb, quality):
        t0 = time.thread_time()
        try:
            return encode(rgb, quality)
        finally:
            spent[f"  JPEG {rgb.shape[1]}x{rgb.shape[0]}"] += time.thread_time() - t0
    jpeg_module.jpeg = jpeg_timed
    try:
        log_all(results[:2], categories, jpeg_threads=0)  # fonts, imports
        spent.clear()
        cpu = [log_all(results, categories, jpeg_threads=0)[0] for _ in range(repeat)]
    finally:
        jpeg_module.jpeg = encode
        for (module, name), original in originals.items():
            setattr(module, name, original)
    n = len(results) * repeat
    print(f"FrameLogger.log, JPEGs inline: {np.median(cpu):.1f} ms CPU per frame (all threads; load "
          f"{os.getloadavg()[0]:.1f})\n\n| part | thread CPU ms per frame |\n|---|---:|")
    for label, seconds in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(f"| {label} | {1e3 * seconds / n:.2f} |")


def interleaved(name, before, after, items, repeat: int) -> None:
    """One table row: ms per item of ``before`` (A) and ``after`` (B), interleaved."""
    for f in (before, after):
        for item in items[:2]:
            f(item)
    b, a = _pair(before, after, items, repeat)
    print(f"| {name} | {b:.2f} | {a:.2f} | {a - b:+.2f} |", flush=True)


def capture(results, categories):
    """The overlays (RGBA, rectangles drawn) and the label chips (their arguments) of one logging pass."""
    from hazviz.viz import canvas_draw

    overlays, chips = [], []
    log_overlay, chip = frame_entities.log_overlay, canvas_draw._chip

    def keep_overlay(rec, path, rgba, origin=(0, 0), drawn=None):
        overlays.append((rgba.copy(), drawn))
        return log_overlay(rec, path, rgba, origin, drawn)

    def keep_chip(*args):
        chips.append(args)
        return chip(*args)
    frame_entities.log_overlay, canvas_draw._chip = keep_overlay, keep_chip
    try:
        log_all(results, categories, jpeg_threads=0)
    finally:
        frame_entities.log_overlay, canvas_draw._chip = log_overlay, chip
    return overlays, chips


def levers(results, categories, repeat: int) -> None:
    from hazviz.viz.canvas import rectify, view_canvas, view_image_transform
    from hazviz.viz.canvas_draw import _chip
    from hazviz.viz.outcomes import judge
    from hazviz.viz.recording.image_marks import PNG_OPTIONS, drawn_region
    from hazviz.viz.recording.jpeg import JPEG_QUALITY, jpeg

    def invalid(r):
        d = np.clip(np.rint(r.frame.depth[::2, ::2] * 1000.0), 0, 65535)
        return (d < r.params.cloud.depth_min * 1000) | (d > r.params.cloud.depth_max * 1000)
    holes = [invalid(r) for r in results]

    def png(rgba, options):
        return cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA), options)

    def mask_by_reshape(inv):
        h2, w2 = (inv.shape[0] + 1) // 2, (inv.shape[1] + 1) // 2
        padded = np.zeros((2 * h2, 2 * w2), bool)
        padded[:inv.shape[0], :inv.shape[1]] = inv
        mask = np.zeros((h2, w2, 4), np.uint8)
        mask[padded.reshape(h2, 2, w2, 2).any(axis=(1, 3)), 3] = 255
        png(mask, [cv2.IMWRITE_PNG_COMPRESSION, 1])

    def cut(rgba, rects, options):
        x0, y0, x1, y1 = drawn_region(rgba, rects)
        png(np.ascontiguousarray(rgba[y0:y1, x0:x1]), options)

    def views_at(side):
        def warp_and_encode(r):
            canvas = view_canvas(r.frame.size, side)
            for v in r.views:
                A, (w, h) = view_image_transform(v.box, canvas)
                img = np.zeros((canvas[1], canvas[0], 3), np.uint8)
                img[:h, :w] = rectify(r.frame.rgb, v.H, A, (w, h))
                jpeg(img, JPEG_QUALITY)
        return warp_and_encode

    overlays, chips = capture(results, categories)
    print("\n| lever (each: A, then B) | A ms per frame | B ms per frame | B - A |\n|---|---:|---:|---:|")
    per_frame = len(overlays) / len(results)
    interleaved("no-depth mask: a reshape's any() + PNG with row filters, then strided blocks + PNG "
                "without filters", mask_by_reshape, lambda inv: png(frame_entities.no_depth_mask(inv), PNG_OPTIONS),
                holes, repeat)
    t = _pair(lambda o: cut(o[0], None, [cv2.IMWRITE_PNG_COMPRESSION, 1]), lambda o: cut(o[0], o[1], PNG_OPTIONS),
              overlays, repeat)
    print(f"| label overlays: cut by scanning alpha + PNG with row filters, then cut to the drawn rectangles + "
          f"PNG without filters | {t[0] * per_frame:.2f} | {t[1] * per_frame:.2f} | {(t[1] - t[0]) * per_frame:+.2f} |")

    def drawn_once_each(run):  # a fresh cache for each pass over the frames: first draws count
        _chip.cache_clear()
        for args in run:
            _chip(*args)
    t = _pair(lambda run: [_chip.__wrapped__(*args) for args in run], drawn_once_each, [chips], repeat)
    n = len(results)
    print(f"| label chips: drawn with Pillow every time, then once per text, colour and size (over the "
          f"{n} frames) | {t[0] / n:.2f} | {t[1] / n:.2f} | {(t[1] - t[0]) / n:+.2f} |", flush=True)
    interleaved("rectified views: warp + JPEG on an 800 px canvas, then on 640 px", views_at(800), views_at(640),
                results, repeat)
    interleaved("judging a frame twice (the layout's bounds, the log), then once",
                lambda r: (judge(r, diagnose=False), judge(r)), judge, results, repeat)
    whole = [[], []]
    for _ in range(repeat):
        for k, in_order in enumerate((False, True)):
            whole[k].append(log_all(results, categories, in_order=in_order)[0])
    a, b = (float(np.median(w)) for w in whole)
    print(f"| FrameLogger.log, process CPU: everything logged, then (frames in order) the pinholes, no-depth "
          f"mask and empty view slots only when changed | {a:.1f} | {b:.1f} | {b - a:+.1f} |")
    print(f"\nload average {os.getloadavg()[0]:.1f}")


def _pair(before, after, items, repeat: int) -> tuple[float, float]:
    """ms per item of ``before`` and ``after``, interleaved."""
    spent = [0.0, 0.0]
    for _ in range(repeat):
        for k, f in enumerate((before, after)):
            t0 = time.thread_time()
            for item in items:
                f(item)
            spent[k] += time.thread_time() - t0
    return tuple(1e3 * s / repeat / max(len(items), 1) for s in spent)


def run_figures() -> None:
    """``hazviz bench``'s "hazviz run to a file" line alone: the sample's 18 frames, overlapped."""
    from hazviz.viz.recording.run_bench import measure_run

    dataset = Dataset(SAMPLE_DIR)
    params = Params()
    pipeline = Pipeline(params, detector=load_detector_for(params.detector, dataset.categories))
    c0 = time.process_time()
    run = measure_run(dataset, range(len(dataset)), pipeline)
    cpu = time.process_time() - c0
    log_ms, chunks = run["logging_thread_ms"], run.get("chunks") or {}
    print(f"{Path(frame_logger.__file__).parents[3]}: {run['fps']:.2f} frames/s, logging thread p50 "
          f"{log_ms['p50']:.1f} p95 {log_ms['p95']:.1f} ms, {run['mb_per_frame']:.3f} MB per frame, "
          f"{chunks.get('chunks')} chunks (lower bound {chunks.get('lower_bound')}), "
          f"{1e3 * cpu / run['frames']:.0f} ms CPU per frame, load average {os.getloadavg()[0]:.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--whole", action="store_true", help="FrameLogger.log alone: CPU ms and MB per frame")
    parser.add_argument("--run", action="store_true", help="hazviz run's loop into a file: frames/s, logging thread")
    args = parser.parse_args()
    if args.run:
        run_figures()
        return
    results, categories = sample_results()
    if args.whole:
        log_all(results[:2], categories)
        runs = [log_all(results, categories) for _ in range(args.repeat)]
        print(f"{Path(frame_logger.__file__).parents[3]}: FrameLogger.log {np.median([c for c, _ in runs]):.1f} ms "
              f"CPU per frame (runs {', '.join(f'{c:.1f}' for c, _ in runs)}), {runs[0][1]:.3f} MB per frame, "
              f"load average {os.getloadavg()[0]:.1f}")
        return
    profile(results, categories, args.repeat)
    levers(results, categories, args.repeat)


if __name__ == "__main__":
    main()
