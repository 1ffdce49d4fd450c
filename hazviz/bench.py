"""``hazviz bench``: per-stage timings at default parameters beside the paper-faithful configuration.

Both configurations run on the same frames in one process, interleaved frame by frame, so the
ratio is measured under the same machine load. Every measurement clears the pipeline cache first:
these are cold per-frame costs, not cache hits.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from hazviz.data.frames import select_frames
from hazviz.data.sources import FrameSource, as_source
from hazviz.data.sources.cli import add_source_arguments, source_from_args
from hazviz.eval.provenance import model_path, provenance
from hazviz.flags import positive_int
from hazviz.params import STAGES, Params, stage
from hazviz.params_cli import add_cli_arguments, add_model_arguments, from_cli
from hazviz.frame_runs import run_overlapped
from hazviz.pipeline import RECTIFIED_STAGES, RECTIFY_STAGES, Pipeline
from hazviz.safe_io import check_writable, refuse_input_overwrite, write_text
from hazviz.viz.recording.stream import open_recording
from hazviz.viz.recording.frame_logger import log_frame
from hazviz.viz.recording.static import log_static
from hazviz.viz.recording.sink import RerunSink
from hazviz.viz.app.worker import AppWorker
from hazviz.viz.recording.run_bench import measure_replay, measure_run, percentiles, run_lines, run_rows

log = logging.getLogger(__name__)

# The stages one frame costs end to end; the baselines are timed apart (see _time_detector) and
# "logging" is timed here, not in the pipeline.
BENCH_STAGES = RECTIFIED_STAGES


@dataclass
class ConfigTimings:
    """Timings of one parameter configuration over all measured frames."""

    stages: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in BENCH_STAGES})
    rectify: list[float] = field(default_factory=list)
    end_to_end: list[float] = field(default_factory=list)
    tiles: list[int] = field(default_factory=list)

    def add(self, timings_ms: dict[str, float], n_tiles: int) -> None:
        for name in BENCH_STAGES:
            if name in timings_ms:
                self.stages[name].append(timings_ms[name])
        self.rectify.append(sum(timings_ms[s] for s in RECTIFY_STAGES))
        self.end_to_end.append(sum(timings_ms.get(s, 0.0) for s in BENCH_STAGES))
        self.tiles.append(n_tiles)


def _measure(pipeline: Pipeline, frame: Any, params: Params, out: ConfigTimings) -> Any:
    pipeline.clear()
    result = pipeline.run(frame, params)
    out.add(result.timings_ms, len(result.tiles))
    return result


def _time_logging(results: list[Any], categories: dict[int, str]) -> tuple[list[float], float]:
    """ms per frame to log a FrameResult into an in-memory rerun recording, and its MB per frame."""
    recording = open_recording("bench")
    log_static(recording.rec, categories)
    times = [log_frame(recording.rec, result) for result in results]
    recording.rec.flush()
    size = len(recording.memory.drain_as_bytes())
    recording.close()
    return times, size / 1e6 / max(len(results), 1)


def _time_detector(detector: Any, result: Any, repeat: int) -> dict[str, Any]:
    """Detector alone: one tile, a batch of the frame's tiles, and the raw image for the baseline."""
    p = result.params.detector
    side = result.params.tiles.tile_size
    tiles = list(result.tile_images) or [np.zeros((side, side, 3), np.uint8)]
    out: dict[str, Any] = {}

    def timed(fn) -> list[float]:
        fn()  # warm
        ts = []
        for _ in range(max(repeat, 5)):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
        return ts

    from hazviz.detect.merge import detect_baseline

    out["per_tile_single_ms"] = percentiles(timed(lambda: detector.detect(tiles[:1], p.confidence, p.nms_iou)))
    batch = timed(lambda: detector.detect(tiles, p.confidence, p.nms_iou))
    out["per_tile_batched_ms"] = percentiles([t / len(tiles) for t in batch])
    out["batch_tiles"] = len(tiles)
    out["raw_image_ms"] = percentiles(timed(lambda: detect_baseline(detector, result.frame.rgb, p)))
    out["raw_image_size"] = p.baseline_size
    if result.regions is not None:
        from hazviz.geometry.dense import pixels, warp_regions

        images = warp_regions(result.frame.rgb, result.regions)
        out["dense_frame_ms"] = percentiles(timed(lambda: detector.detect(images, p.confidence, p.nms_iou)))
        out["dense_regions"] = len(images)
        out["dense_pixels"] = pixels(result.regions)
        out["tile_pixels"] = pixels(result.tiles)
    return out


def _time_throughput(pipeline: Pipeline, frames: list[Any], params: Params, repeat: int) -> dict[str, Any]:
    """Frames per second over ``frames``, one after another and with :func:`run_overlapped`
    (geometry of frame t+1 beside the detector of frame t), alternating, cold caches."""
    serial: list[float] = []
    overlapped: list[float] = []
    for _ in range(max(1, repeat)):
        pipeline.clear()
        t0 = time.perf_counter()
        for frame in frames:
            pipeline.run(frame, params)
        serial.append(len(frames) / (time.perf_counter() - t0))
        pipeline.clear()
        t0 = time.perf_counter()
        for _ in run_overlapped(pipeline, frames, params):
            pass
        overlapped.append(len(frames) / (time.perf_counter() - t0))
    return {"serial": round(float(np.median(serial)), 2), "overlapped": round(float(np.median(overlapped)), 2),
            "frames": len(frames), "repeat": max(1, repeat)}


def run_bench(dataset: Any, params: Params, count: int, repeat: int, detector_loader: Any = None,
              app_latency: bool = True, progress: bool = True, candidates: Sequence[int] | None = None) -> dict[str, Any]:
    """Benchmark ``count`` frames ``repeat`` times each; returns the JSON report (see the module docstring).

    The frames are spread evenly over ``candidates`` (default: every frame of the dataset).
    """
    from tqdm import tqdm

    # The baseline is not part of either configuration's end-to-end time; bench times it alone.
    params, paper = params.update({"detector.baseline": False}), _paper_params(params)
    pipeline = Pipeline(params, detector=detector_loader)
    default_t, paper_t = ConfigTimings(), ConfigTimings()
    indices = _spread(list(range(len(dataset))) if candidates is None else list(candidates), count)
    results = []
    loaded = [dataset[int(i)] for i in indices]
    if loaded:
        pipeline.run(loaded[0], params)  # warm-up: model load, first-session costs, allocator
    for frame in tqdm(loaded, desc="bench", unit="frame", disable=not progress, file=sys.stderr):
        for _ in range(repeat):
            result = _measure(pipeline, frame, params, default_t)
            _measure(pipeline, frame, paper, paper_t)
        results.append(result)
    report = _timings_report(default_t, paper_t, len(indices), repeat, loaded[0].size if loaded else None)
    if results:
        _add_extras(report, pipeline, params, results, loaded, dataset.categories, repeat)
        # hazviz run as a whole: its loop, a file recording, the baseline on as the layout shows it
        run_pipeline = Pipeline(params.update({"detector.baseline": True}), detector=detector_loader)
        report["run"] = measure_run(dataset, [int(i) for i in indices], run_pipeline)
        report["run_serial"] = measure_run(dataset, [int(i) for i in indices], run_pipeline, overlap=False, chunks=False)
        report["replay"] = measure_replay(dataset, run_pipeline, len(indices))
    if app_latency and loaded:
        # The latency of a typical frame: the one with the median tile count, not the emptiest.
        typical = int(indices[int(np.argsort([len(r.tiles) for r in results])[len(results) // 2])])
        report["app_latency_frame"] = typical
        report["app_latency_ms"] = measure_latency(dataset, params, frame=typical, detector_loader=detector_loader)
    report["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    return report


def _paper_params(params: Params) -> Params:
    """The paper-faithful configuration with ``params``' detector and thresholds, baseline off."""
    return Params.load("paper").update({"detector.model": params.detector.model,
                                        "detector.names": params.detector.names,
                                        "detector.confidence": params.detector.confidence,
                                        "detector.nms_iou": params.detector.nms_iou,
                                        "detector.baseline": False})


def _spread(candidates: list[int], count: int) -> list[int]:
    """``count`` of ``candidates`` (all of them when fewer), spread evenly, first and last included."""
    n = min(count, len(candidates))
    return [candidates[int(k)] for k in np.linspace(0, len(candidates) - 1, n).round().astype(int)] if n else []


def _timings_report(default_t: ConfigTimings, paper_t: ConfigTimings, frames: int, repeat: int,
                    image_size: tuple[int, int] | None) -> dict[str, Any]:
    """The report's per-stage and end-to-end figures for both configurations, and their ratios."""
    report: dict[str, Any] = {
        "frames": frames,
        "repeat": repeat,
        "image_size": list(image_size) if image_size else None,
        "stages_ms": {name: percentiles(v) for name, v in default_t.stages.items() if v},
        "rectify_ms_p50": percentiles(default_t.rectify)["p50"],
        "end_to_end_ms_p50": percentiles(default_t.end_to_end)["p50"],
        "end_to_end_ms_p95": percentiles(default_t.end_to_end)["p95"],
        "tiles_p50": float(np.median(default_t.tiles)) if default_t.tiles else 0.0,
        "peak_rss_mb": 0.0,
        "paper_faithful": {
            "rectify_ms_p50": percentiles(paper_t.rectify)["p50"],
            "end_to_end_ms_p50": percentiles(paper_t.end_to_end)["p50"],
            "end_to_end_ms_p95": percentiles(paper_t.end_to_end)["p95"],
            "stages_ms": {name: percentiles(v) for name, v in paper_t.stages.items() if v},
            "tiles_p50": float(np.median(paper_t.tiles)) if paper_t.tiles else 0.0,
        },
    }
    report["speedup_rectify"] = _ratio(report["paper_faithful"]["rectify_ms_p50"], report["rectify_ms_p50"])
    report["speedup_end_to_end"] = _ratio(report["paper_faithful"]["end_to_end_ms_p50"], report["end_to_end_ms_p50"])
    return report


def _add_extras(report: dict[str, Any], pipeline: Pipeline, params: Params, results: list[Any], loaded: list[Any],
                categories: dict[int, str], repeat: int) -> None:
    """Logging, the detector alone and the throughput, measured on the bench's frames, into ``report``."""
    log_ms, mb_per_frame = _time_logging(results, categories)
    report["stages_ms"]["logging"] = percentiles(log_ms)
    report["logging_ms_p50"] = report["stages_ms"]["logging"]["p50"]
    report["recording_mb_per_frame"] = round(mb_per_frame, 3)
    detector = pipeline.detector(params)
    if detector is not None:
        report["detector"] = _time_detector(detector, results[len(results) // 2], repeat)
    throughput = _time_throughput(pipeline, loaded, params, repeat)
    report["throughput"] = throughput
    report["throughput_fps"] = max(throughput["serial"], throughput["overlapped"])


def _ratio(slow: float, fast: float) -> float:
    return round(slow / fast, 2) if fast and np.isfinite(fast) and np.isfinite(slow) else float("nan")


def format_report(report: dict[str, Any]) -> str:
    pf = report["paper_faithful"]
    lines = [f"hazviz bench: {report['frames']} frames x {report['repeat']} repeats at "
             f"{'x'.join(map(str, report['image_size'] or []))}, cold cache, median (p95) ms",
             "", f"{'stage':<10} {'default':>18} {'paper-faithful':>18}"]
    for name in list(BENCH_STAGES) + ["logging"]:
        d = report["stages_ms"].get(name)
        p = pf["stages_ms"].get(name)
        fmt = lambda s: f"{s['p50']:8.2f} ({s['p95']:7.2f})" if s else f"{'-':>18}"
        lines.append(f"{name:<10} {fmt(d):>18} {fmt(p):>18}")
    lines += ["",
              f"rectify (cloud..warp)   {report['rectify_ms_p50']:8.2f} ms   paper-faithful {pf['rectify_ms_p50']:9.2f} ms"
              f"   speed-up {report['speedup_rectify']}x",
              f"end to end (+det+merge) {report['end_to_end_ms_p50']:8.2f} ms   paper-faithful {pf['end_to_end_ms_p50']:9.2f} ms"
              f"   speed-up {report['speedup_end_to_end']}x",
              f"end to end p95          {report['end_to_end_ms_p95']:8.2f} ms   paper-faithful {pf['end_to_end_ms_p95']:9.2f} ms",
              f"tiles per frame (p50)   {report['tiles_p50']:g} (paper-faithful {pf['tiles_p50']:g})",
              f"peak RSS                {report['peak_rss_mb']} MB"]
    if "recording_mb_per_frame" in report:
        lines.append(f"recording size          {report['recording_mb_per_frame']} MB per frame")
    det = report.get("detector")
    if det:
        lines.append(f"detector alone          {det['per_tile_single_ms']['p50']:.2f} ms/tile single, "
                     f"{det['per_tile_batched_ms']['p50']:.2f} ms/tile in a batch of {det['batch_tiles']}, "
                     f"{det['raw_image_ms']['p50']:.2f} ms per raw image at {det['raw_image_size']} px")
        if "dense_frame_ms" in det:
            lines.append(f"dense detector          {det['dense_frame_ms']['p50']:.2f} ms for {det['dense_regions']} regions, "
                         f"{det['dense_pixels'] / 1e3:.0f}k px (the tiles: {det['tile_pixels'] / 1e3:.0f}k px)")
    tp = report.get("throughput")
    if tp:
        lines.append(f"throughput              {tp['serial']:.1f} frames/s one after another, {tp['overlapped']:.1f} "
                     f"with the next frame's geometry beside the detector ({tp['frames']} frames)")
    lines += run_lines(report)
    lat = report.get("app_latency_ms")
    if lat:
        for kind, v in lat.items():
            if isinstance(v, dict) and "p50" in v:
                lines.append(f"app latency {kind:<26} p50 {v['p50']:6.1f} ms, p95 {v['p95']:6.1f} ms "
                             f"(frame {report['app_latency_frame']}; re-runs {v.get('stages', '?')})")
    return "\n".join(lines)


# The README's targets, beside which markdown_tables prints the measured figures.
TARGETS = {"end_to_end_p50": 33.0, "end_to_end_p95": 50.0, "logging_p50": 10.0, "recording_mb": 1.0, "run_fps": 30.0,
           "latency_tiles_p95": 100.0, "latency_planes_p95": 150.0}


def markdown_tables(report: dict[str, Any]) -> str:
    """The README's performance tables (stages, targets), generated from one bench report."""
    pf = report["paper_faithful"]
    cell = lambda s: f"{s['p50']:.1f} ({s['p95']:.1f})" if s else "–"
    lines = ["| stage (ms) | defaults p50 (p95) | paper-faithful p50 (p95) |", "|---|---:|---:|"]
    for name in list(BENCH_STAGES) + ["logging"]:
        title = "Rerun logging" if name == "logging" else stage(name).title
        lines.append(f"| {title} | {cell(report['stages_ms'].get(name))} | "
                     f"{cell(pf['stages_ms'].get(name))} |")
    lat = report.get("app_latency_ms", {})
    lat_cell = lambda k: f"{lat[k]['p50']:.1f} / **{lat[k]['p95']:.1f}**" if k in lat else "–"
    t = TARGETS
    ok = lambda value, goal: "met" if value <= goal else "missed"
    e2e, e2e95 = report["end_to_end_ms_p50"], report["end_to_end_ms_p95"]
    lines += ["", "| target | goal | measured | |", "|---|---|---:|---|",
              f"| end to end (cloud → merged boxes), p50 | ≤ {t['end_to_end_p50']:g} ms | **{e2e:.1f} ms** | {ok(e2e, t['end_to_end_p50'])} |",
              f"| end to end, p95 | ≤ {t['end_to_end_p95']:g} ms | **{e2e95:.1f} ms** | {ok(e2e95, t['end_to_end_p95'])} |",
              f"| rerun logging of one frame (`log_frame`, the logging thread's work), p50 | | "
              f"**{report.get('logging_ms_p50', float('nan')):.1f} ms** | |",
              f"| recording size per frame | ≤ {t['recording_mb']:g} MB | **{report.get('recording_mb_per_frame', float('nan')):.2f} MB** | "
              f"{ok(report.get('recording_mb_per_frame', float('inf')), t['recording_mb'])} |"]
    for key, goal in (("tiles.overlap", "latency_tiles_p95"), ("planes.distance_threshold", "latency_planes_p95")):
        if key in lat:
            lines.append(f"| app latency, `{key}`, p50 / p95 | p95 ≤ {t[goal]:g} ms | {lat_cell(key)} ms | {ok(lat[key]['p95'], t[goal])} |")
    if "detector.confidence" in lat:
        lines.append(f"| app latency, `detector.confidence`, p50 / p95 | | {lat_cell('detector.confidence')} ms | |")
    lines += [f"| rectify speed-up over the paper-faithful configuration, same run | | **{report['speedup_rectify']:.1f}×** "
              f"({report['rectify_ms_p50']:.1f} vs {pf['rectify_ms_p50']:.0f} ms) | |",
              f"| end-to-end speed-up over the paper-faithful configuration, same run | | **{report['speedup_end_to_end']:.1f}×** "
              f"({e2e:.1f} vs {pf['end_to_end_ms_p50']:.0f} ms) | |"]
    tp = report.get("throughput")
    if tp:
        lines.append(f"| throughput, one frame after another / overlapped | | **{tp['serial']:.1f}** / {tp['overlapped']:.1f} frames/s | |")
    lines += run_rows(report, t["run_fps"], t["logging_p50"])
    return "\n".join(lines) + "\n"


def measure_latency(dataset: FrameSource | None = None, params: Params | None = None, *,
                    changes: dict[str, list[Any]] | None = None, repeats: int = 24, frame: int = 0,
                    sinks: tuple[Any, ...] | None = None, detector_loader: Any = None) -> dict[str, dict[str, Any]]:
    """Latency from a parameter change to its result having been logged, per parameter.

    For each key in ``changes`` it steps through the listed values ``repeats`` times in all and
    times :meth:`AppWorker.update` -> the worker finished the pipeline and every sink (by default an
    in-memory rerun recording with the app's own logging). Upstream stages are cached, exactly as
    while a user drags that slider; give more values than the pipeline caches per stage, or the
    changed stages hit the cache too.

    Args:
        dataset: default the bundled sample.
        params: the starting parameters (default: the defaults).
        changes: ``{key: values}``; default :data:`LATENCY_CHANGES` (tile, detector and plane knobs).
        detector_loader: a Detector or ``model path -> Detector`` for the pipeline; default the app's
            :class:`DetectorLoader` (geometry only when the model is missing).

    Returns ``{key: {"p50": ms, "p95": ms, "n": n, "stages": "stages that re-ran", "pipeline_p50": ms}}``.
    """
    dataset = as_source(dataset)
    changes = changes or LATENCY_CHANGES
    if sinks is None:
        sinks = (RerunSink.in_memory(dataset),)
    pipeline = Pipeline(params, detector=detector_loader) if detector_loader is not None else None
    worker = AppWorker(dataset, params, pipeline=pipeline, sinks=sinks, frame=frame)
    worker.process_pending()  # the cold first run is not what a slider costs
    out: dict[str, dict[str, Any]] = {}
    for key, values in changes.items():
        times: list[float] = []
        compute: list[float] = []
        reran: set[str] = set()
        for i in range(repeats):
            t0 = time.perf_counter()
            worker.update({key: values[i % len(values)]})
            worker.process_pending()
            times.append((time.perf_counter() - t0) * 1e3)
            res = worker.status.result
            if res is not None:
                reran |= set(res.timings_ms) - set(res.cached)
                compute.append(sum(res.timings_ms.values()))
        a = np.asarray(times)
        out[key] = {"p50": round(float(np.percentile(a, 50)), 1), "p95": round(float(np.percentile(a, 95)), 1),
                    "n": int(a.size), "stages": ",".join(s.name for s in STAGES if s.name in reran),
                    # the pipeline's share; the rest is logging (rerun) and the worker's overhead
                    "pipeline_p50": round(float(np.median(compute)), 1) if compute else float("nan")}
    for sink in sinks:
        close = getattr(sink, "close", None)
        if close:
            close()
    return out


# Slider moves that the latency targets name: tile/detector parameters (p50 <= 150 ms) and
# plane parameters (p50 <= 300 ms).
# Each list is longer than the pipeline's per-stage cache, so cycling through it never hits the cache.
LATENCY_CHANGES: dict[str, list[Any]] = {
    "tiles.overlap": [0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65],
    "detector.confidence": [0.22, 0.24, 0.26, 0.28, 0.3, 0.32, 0.34, 0.36],
    "planes.distance_threshold": [0.032, 0.034, 0.036, 0.038, 0.04, 0.042, 0.044, 0.046],
}


def configure(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--count", type=positive_int, default=6,
                        help="how many frames to measure, spread evenly over --frames")
    parser.add_argument("--frames", metavar="A:B",
                        help="the frames to choose from: A:B, A:B:STEP or N (Python slice rules; default all)")
    parser.add_argument("--repeat", type=positive_int, default=3, help="cold runs per frame and configuration")
    parser.add_argument("--json", metavar="OUT", help="write the report as JSON")
    add_model_arguments(parser)
    parser.add_argument("--markdown", metavar="OUT", help="write the README's performance tables (markdown)")
    parser.add_argument("--no-detector", action="store_true", help="geometry only")
    parser.add_argument("--no-app-latency", action="store_true", help="skip the app latency measurement")
    add_cli_arguments(parser)


def main(args: argparse.Namespace) -> int:
    params = from_cli(args)
    dataset = source_from_args(args)
    outputs = [out for out in (args.json, args.markdown) if out]
    if outputs:  # before minutes of timing, not after
        refuse_input_overwrite(outputs, dataset.root)
        for out in outputs:
            check_writable(out)
    detector = None
    if not args.no_detector:
        from hazviz.detect.loading import load_detector_for

        # loaded once, here: a bad model fails naming the file before minutes of timing
        detector = load_detector_for(params.detector, dataset.categories)
    report = run_bench(dataset, params, args.count, args.repeat, detector_loader=detector,
                       app_latency=not args.no_app_latency, progress=not args.quiet,
                       candidates=select_frames(args.frames, len(dataset)))
    print(format_report(report))
    if args.json:
        doc = {**provenance(params, None if args.no_detector else model_path(params)), **report}
        write_text(args.json, json.dumps(doc, indent=2) + "\n")
        log.info("wrote %s", args.json)
    if args.markdown:
        write_text(args.markdown, markdown_tables(report))
        log.info("wrote %s", args.markdown)
    return 0
