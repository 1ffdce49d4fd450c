"""``hazviz run`` and ``hazviz demo``: run the pipeline over frames and record every stage to rerun.

Sinks: ``--save FILE.rrd``, ``--serve`` (rerun's web viewer on 127.0.0.1 via :mod:`hazviz.viz.server`),
``--connect URL`` (a running viewer). Without one, the native viewer is spawned where a display
exists, else the recording goes to ``recordings/<dataset>.rrd``. No FrameResult outlives its
frame, so long runs stay flat in memory.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import rerun as rr

from hazviz.data.dataset import SAMPLE_DIR, Dataset
from hazviz.errors import ModelError
from hazviz.params import ParamError, Params, add_cli_arguments, from_cli
from hazviz.pipeline import Pipeline
from hazviz.viz import server as rerun_server
from hazviz.viz.blueprint import blueprint
from hazviz.viz.rerun_log import log_frame, log_static

APPLICATION_ID = "hazviz"
RECORDINGS_DIR = Path("recordings")
DEMO_RECORDING = RECORDINGS_DIR / "demo.rrd"
FOOTER_MAX_FRAMES = 300  # longer runs are saved without the footer index (see save_recording)


@dataclass
class RunStats:
    frames: int
    log_ms: list[float]      # log_frame time per frame
    pipeline_ms: list[float]  # Pipeline.run time per frame

    @property
    def mean_log_ms(self) -> float:
        return sum(self.log_ms) / len(self.log_ms) if self.log_ms else 0.0


def parse_frames(spec: str | None, count: int) -> range:
    """``A:B[:STEP]`` (Python slice semantics: parts optional, negatives from the end) or ``N`` -> indices."""
    if not spec:
        return range(count)
    try:
        if ":" in spec:
            parts = [int(p) if p.strip() else None for p in spec.split(":")]
            if len(parts) > 3 or parts[2:] == [0]:
                raise ValueError(spec)
            return range(count)[slice(*parts)]
        i = int(spec)
    except ValueError:
        raise ParamError(f"--frames {spec!r}: expected A:B, A:B:STEP or N (frame indices)") from None
    if not -count <= i < count:
        raise ParamError(f"--frames {spec!r}: the dataset has {count} frames")
    return range(i % count, i % count + 1)


def detector_source(params: Params, required: bool) -> Callable[[str], object] | None:
    """The loader Pipeline calls with ``params.detector.model``; None (geometry only) when the
    shipped model is absent and none was asked for. Loads once here so a bad model fails early."""
    from hazviz.detect.onnx import load_detector

    try:
        load_detector(params.detector.model, names=params.detector.names)
    except ModelError as exc:
        if required or params.detector.model:
            raise
        print(f"hazviz: no detector ({exc}); recording the geometry only", file=sys.stderr)
        return None
    return load_detector


def record(rec: rr.RecordingStream, dataset: Dataset, frames: Iterable[int], pipeline: Pipeline, *,
           progress: bool = True, log_static_data: bool = True) -> RunStats:
    """Run ``pipeline`` on each frame index and log it to ``rec``; keeps no result."""
    if log_static_data:
        log_static(rec, dataset.categories)
    frames = list(frames)
    stats = RunStats(0, [], [])
    iterator: Iterable[int] = frames
    if progress:
        from tqdm import tqdm

        iterator = tqdm(frames, desc="hazviz run", unit="frame")
    for i in iterator:
        t0 = time.perf_counter()
        result = pipeline.run(dataset[i])
        stats.pipeline_ms.append((time.perf_counter() - t0) * 1e3)
        stats.log_ms.append(log_frame(rec, result, class_names=dataset.categories))
        stats.frames += 1
        del result
    rec.flush()
    return stats


def _new_stream(name: str) -> rr.RecordingStream:
    return rr.RecordingStream(APPLICATION_ID, recording_id=f"{name}-{uuid.uuid4().hex[:8]}")


def save_recording(rec: rr.RecordingStream, path: Path, bp, frames: int) -> None:
    """Record to ``path``. The file sink keeps its footer (the chunk index that makes random access
    fast) in memory until the end, about 0.3 MB per 720p frame: long runs go without it, so that
    memory stays flat (rerun's viewer and ``RrdReader.stream()`` read such files all the same)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    footer = frames <= FOOTER_MAX_FRAMES
    if not footer:
        print(f"hazviz: {frames} frames: writing {path} without its index footer to keep memory flat", file=sys.stderr)
    rec.save(path, default_blueprint=bp, write_footer=footer)


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


# --------------------------------------------------------------------------- hazviz run
def configure_run(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", nargs="?", default=None, help=f"dataset folder (default: the bundled sample {SAMPLE_DIR.name})")
    parser.add_argument("--frames", metavar="A:B", help="frame indices, Python slice style (e.g. 0:6, -10:, 0:18:3, 3)")
    add_cli_arguments(parser)
    parser.add_argument("--model", metavar="FILE", help="ONNX detector (sets detector.model; default the shipped model)")
    sink = parser.add_mutually_exclusive_group()
    sink.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file")
    sink.add_argument("--serve", action="store_true",
                      help="serve rerun's web viewer on --bind (127.0.0.1) and keep serving until Ctrl-C")
    sink.add_argument("--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    parser.add_argument("--bind", default=rerun_server.DEFAULT_HOST,
                        help="--serve / native viewer: bind address (default 127.0.0.1; anything else exposes it)")
    parser.add_argument("--port", type=int, default=rerun_server.DEFAULT_GRPC_PORT,
                        help="--serve / native viewer: gRPC port (the next free one if busy)")
    parser.add_argument("--web-port", type=int, default=rerun_server.DEFAULT_WEB_PORT, help="--serve: web viewer port (next free one if busy)")
    parser.add_argument("--memory-limit", metavar="SIZE", default=None,
                        help="viewer/server memory limit, e.g. 2GB or 25%% (oldest data is dropped when reached)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main_run(args: argparse.Namespace) -> int:
    params = from_cli(args)
    if args.model:
        if not Path(args.model).is_file():
            raise ModelError(f"{args.model}: no such model file")
        params = params.update({"detector.model": str(args.model)})
    dataset = Dataset(args.dataset) if args.dataset else Dataset()
    frames = parse_frames(args.frames, len(dataset))
    pipeline = Pipeline(params, detector=detector_source(params, required=False))
    if args.bind not in ("127.0.0.1", "localhost", "::1"):
        print(f"hazviz run: warning: --bind {args.bind} exposes the rerun viewer to other machines", file=sys.stderr)
    name = dataset.root.name
    rec = _new_stream(name)
    bp = blueprint()
    server = None
    saved: Path | None = None
    if args.save:
        saved = Path(args.save)
    elif args.serve:
        server = rerun_server.start(args.bind, args.port, args.web_port, memory_limit=args.memory_limit)
        rec.connect_grpc(server.grpc_url, default_blueprint=bp)
        print(f"rerun web viewer: {server.web_url}", flush=True)
    elif args.connect:
        rec.connect_grpc(args.connect, default_blueprint=bp)
    elif has_display():
        viewer = rerun_server.start_native_viewer(args.bind, args.port, memory_limit=args.memory_limit)
        rec.connect_grpc(viewer.grpc_url, default_blueprint=bp)
    else:
        saved = RECORDINGS_DIR / f"{name}.rrd"
        print(f"hazviz run: no display; saving to {saved}", file=sys.stderr)
    if saved is not None:
        save_recording(rec, saved, bp, len(frames))
    try:
        stats = record(rec, dataset, frames, pipeline, progress=not args.no_progress)
        print(f"hazviz run: {stats.frames} frames, logging {stats.mean_log_ms:.1f} ms/frame"
              + (f", {saved} ({saved.stat().st_size / 1e6:.1f} MB)" if saved is not None and saved.exists() else ""))
        if server is not None:
            print(f"serving {server.web_url} until Ctrl-C", flush=True)
            while server.running:
                time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        rec.disconnect()
        if server is not None:
            server.stop()
    if saved is not None:
        print(f"hazviz run: wrote {saved}")
    return 0


# --------------------------------------------------------------------------- hazviz demo
def configure_demo(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=str(DEMO_RECORDING), help=f"recording to write (default {DEMO_RECORDING})")
    parser.add_argument("--frames", metavar="A:B", help="frame indices of the sample (default: all)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main_demo(args: argparse.Namespace) -> int:
    dataset = Dataset(SAMPLE_DIR)
    params = Params()
    pipeline = Pipeline(params, detector=detector_source(params, required=True))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = _new_stream("demo")
    frames = parse_frames(args.frames, len(dataset))
    save_recording(rec, out, blueprint(), len(frames))
    try:
        stats = record(rec, dataset, frames, pipeline, progress=not args.no_progress)
    finally:
        rec.disconnect()
    print(f"hazviz demo: {stats.frames} frames of {SAMPLE_DIR.name} -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
    print(f"open it with:  rerun {out}   (needs rerun {rr.__version__}: .rrd files open only in matching rerun versions)")
    return 0

