"""Before/after of each speed lever, each measured in one process with A and B interleaved frame by frame.

    python examples/bench_levers.py [DATASET] [--frames 12] [--repeat 3]

Levers (each line prints p50 / p95 ms per frame, cold caches):
- detector: tiles vs dense regions, float vs int8, the four combinations (detector stage alone,
  and end to end cloud -> merge);
- onnxruntime session options on the dense regions of the same frames: the shipped settings
  (2 threads, no spinning, all graph optimisations, the memory arena) against spinning, one thread,
  basic optimisation only and no arena;
- logging: the full-size mosaic encoded inline, the half-size mosaic inline, and the half-size
  mosaic with the frame's JPEGs encoded in parallel (the default);
- stage overlap: frames per second one after another vs with run_overlapped, without and with
  logging each frame to an in-memory rerun recording (what ``hazviz run`` does);
- CPU time per frame over all threads, before (float, tiles) and at the defaults.

On a shared machine every figure is noisy; the interleaving keeps the comparisons fair.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hazviz.data.sources.folder import Dataset
from hazviz.detect.loading import load_detector_for
from hazviz.detect.onnx import DEFAULT_MODEL, FLOAT_MODEL
from hazviz.params import DetectorParams, Params
from hazviz.frame_runs import run_overlapped
from hazviz.pipeline import RECTIFIED_STAGES, Pipeline


def p50_p95(values: list[float]) -> str:
    a = np.asarray(values)
    return f"{np.percentile(a, 50):7.1f} / {np.percentile(a, 95):7.1f}"


def detector_levers(frames, repeat: int) -> list:
    models = {name: load_detector_for(DetectorParams(model=str(path)))
              for name, path in (("float", FLOAT_MODEL), ("int8", DEFAULT_MODEL))}
    configs = {f"{mode:5} {name:5}": (Params().update({"tiles.dense": mode == "dense", "detector.baseline": False}),
                                      det) for mode in ("tiles", "dense") for name, det in models.items()}
    pipes = {k: Pipeline(p, detector=d) for k, (p, d) in configs.items()}
    det_ms = {k: [] for k in configs}
    e2e_ms = {k: [] for k in configs}
    for k, pipe in pipes.items():
        pipe.run(frames[0])  # warm-up
    results = []
    for frame in frames:
        for _ in range(repeat):
            for k, pipe in pipes.items():
                pipe.clear()
                r = pipe.run(frame)
                det_ms[k].append(r.timings_ms["detector"])
                e2e_ms[k].append(sum(r.timings_ms.get(s, 0.0) for s in RECTIFIED_STAGES))
        results.append(r)
    print("detector stage and end to end (cloud -> merge), p50 / p95 ms")
    for k in configs:
        print(f"  {k}   detector {p50_p95(det_ms[k])}   end to end {p50_p95(e2e_ms[k])}")
    return results  # the dense int8 results, for the logging and session levers


def session_levers(results, repeat: int) -> None:
    import onnxruntime as ort

    from hazviz.detect.onnx import to_input

    inputs = [[to_input([im]) for im in r.region_images] for r in results if r.region_images]

    def session(spin=False, threads=2, level=ort.GraphOptimizationLevel.ORT_ENABLE_ALL, arena=True):
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
        so.graph_optimization_level = level
        so.enable_cpu_mem_arena = so.enable_mem_pattern = arena
        so.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
        so.log_severity_level = 3
        return ort.InferenceSession(str(DEFAULT_MODEL), sess_options=so, providers=["CPUExecutionProvider"])

    variants = {"shipped (2 threads, no spin)": session(), "spinning threads": session(spin=True),
                "1 thread": session(threads=1), "basic graph optimisation": session(level=ort.GraphOptimizationLevel.ORT_ENABLE_BASIC),
                "no arena, no memory pattern": session(arena=False)}
    ms = {k: [] for k in variants}
    for s in variants.values():
        for frame in inputs:
            for x in frame:
                s.run(None, {"images": x})
    for _ in range(repeat):
        for frame in inputs:
            for k, s in variants.items():
                t0 = time.perf_counter()
                for x in frame:
                    s.run(None, {"images": x})
                ms[k].append((time.perf_counter() - t0) * 1e3)
    print("int8 session options on each frame's dense regions, p50 / p95 ms")
    for k, v in ms.items():
        print(f"  {k:30} {p50_p95(v)}")


def logging_levers(results, categories, repeat: int) -> None:
    import rerun as rr

    from hazviz.viz.recording.frame_logger import FrameLogger
    from hazviz.viz.recording.static import log_static

    variants = {"full mosaic, inline": (1.0, 0), "half mosaic, inline": (0.5, 0), "half mosaic, 2 encoder threads": (0.5, 2)}
    recs, loggers = {}, {}
    for k, (scale, threads) in variants.items():
        rec = rr.RecordingStream("hazviz-levers", recording_id=k)
        recs[k] = (rec, rec.memory_recording())
        loggers[k] = FrameLogger(rec, jpeg_threads=threads, mosaic_scale=scale)
        log_static(rec, categories)
    ms = {k: [] for k in variants}
    try:
        for i in range(repeat):
            for j, r in enumerate(results):
                for k, logger in loggers.items():
                    ms[k].append(logger.log(r, frame_time=i * len(results) + j))
    finally:
        for logger in loggers.values():
            logger.close()
    print("rerun logging per frame, p50 / p95 ms, and MB per frame")
    for k, (rec, sink) in recs.items():
        rec.flush()
        print(f"  {k:32} {p50_p95(ms[k])}   {len(sink.drain_as_bytes()) / 1e6 / len(ms[k]):.2f} MB")


def overlap_lever(frames, categories, repeat: int) -> None:
    import rerun as rr

    from hazviz.viz.recording.frame_logger import log_frame
    from hazviz.viz.recording.static import log_static

    pipe = Pipeline(Params().update({"detector.baseline": False}),
                    detector=load_detector_for(DetectorParams(model=str(DEFAULT_MODEL))))
    pipe.run(frames[0])
    rec = rr.RecordingStream("hazviz-levers", recording_id="overlap")
    sink = rec.memory_recording()  # noqa: F841 (kept: a dropped sink discards what is logged)
    log_static(rec, categories)
    fps: dict[str, list[float]] = {}
    for _ in range(repeat):
        for logged in (False, True):
            for name, results in (("one after another", lambda: (pipe.run(f) for f in frames)),
                                  ("overlapped", lambda: run_overlapped(pipe, frames))):
                pipe.clear()
                t0 = time.perf_counter()
                for r in results():
                    if logged:
                        log_frame(rec, r)
                key = f"{name}{', logged to rerun' if logged else ''}"
                fps.setdefault(key, []).append(len(frames) / (time.perf_counter() - t0))
    print("throughput, frames/s (median of the repeats)")
    for k, v in fps.items():
        print(f"  {k:40} {np.median(v):6.1f}")


def cpu_lever(frames, repeat: int) -> None:
    """CPU time per frame over all threads (less sensitive to other jobs than wall time): the
    geometry alone, then detector and merge, before (float, tiles) and at the defaults."""
    configs = {"float model on tiles": (Params().update({"tiles.dense": False, "detector.baseline": False}), FLOAT_MODEL),
               "int8 model on dense regions": (Params().update({"detector.baseline": False}), DEFAULT_MODEL)}
    print("CPU time per frame, all threads, median ms")
    for name, (params, model) in configs.items():
        pipe = Pipeline(params, detector=load_detector_for(DetectorParams(model=str(model))))
        pipe.run(frames[0])
        geometry, total = [], []
        for _ in range(repeat):
            for f in frames:
                pipe.clear()
                c0 = time.process_time()
                pipe.run(f, outputs=())
                c1 = time.process_time()
                pipe.run(f)
                geometry.append((c1 - c0) * 1e3)
                total.append((time.process_time() - c0) * 1e3)
        g, t = np.median(geometry), np.median(total)
        print(f"  {name:28} geometry {g:6.1f}   detector + merge {t - g:6.1f}   total {t:6.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default=None)
    parser.add_argument("--count", type=int, default=12, help="frames to measure, spread over the sample")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", choices=("detector", "session", "logging", "overlap", "cpu"), nargs="+",
                        help="measure only these levers (session and logging run the detector lever first)")
    args = parser.parse_args()
    only = set(args.only or ("detector", "session", "logging", "overlap", "cpu"))
    ds = Dataset(args.dataset)
    idx = np.linspace(0, len(ds) - 1, min(args.count, len(ds))).round().astype(int)
    frames = [ds[int(i)] for i in idx]
    if only & {"detector", "session", "logging"}:
        results = detector_levers(frames, args.repeat)
        if "session" in only:
            session_levers(results, args.repeat)
        if "logging" in only:
            logging_levers(results, ds.categories, args.repeat)
    if "overlap" in only:
        overlap_lever(frames, ds.categories, args.repeat)
    if "cpu" in only:
        cpu_lever(frames, args.repeat)


if __name__ == "__main__":
    main()
