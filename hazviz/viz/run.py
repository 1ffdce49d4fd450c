"""``hazviz run`` and ``hazviz demo``: run the pipeline over frames and record every stage to rerun.

Sinks: ``--save FILE.rrd``, ``--serve`` (rerun's web viewer on 127.0.0.1 via :mod:`hazviz.viz.server`),
``--connect URL`` (a running viewer). Without one, the native viewer is spawned where a display
exists, else the recording goes to ``recordings/<dataset>.rrd``. No FrameResult outlives its
frame, so long runs stay flat in memory.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import rerun as rr

from hazviz.data.dataset import SAMPLE_DIR, Dataset
from hazviz.data.frames import select_frames
from hazviz.detect import Detector
from hazviz.errors import ModelError
from hazviz.params import Params, add_cli_arguments, from_cli
from hazviz.pipeline import Pipeline, run_overlapped
from hazviz.viz import server as rerun_server
from hazviz.viz.recording import has_display, open_recording
from hazviz.viz.rerun_log import log_frame, log_static

RECORDINGS_DIR = Path("recordings")
DEMO_RECORDING = RECORDINGS_DIR / "demo.rrd"


@dataclass
class RunStats:
    frames: int
    log_ms: list[float]      # log_frame time per frame
    pipeline_ms: list[float]  # Pipeline.run time per frame

    @property
    def mean_log_ms(self) -> float:
        return sum(self.log_ms) / len(self.log_ms) if self.log_ms else 0.0


def load_run_detector(params: Params, required: bool) -> Detector | None:
    """The detector for ``params.detector.model``, loaded once, before any frame, so a bad model
    fails early; None (geometry only) when the shipped model is absent and none was asked for."""
    from hazviz.detect.onnx import load_detector

    try:
        return load_detector(params.detector.model, provider=params.detector.provider)
    except ModelError as exc:
        if required or params.detector.model:
            raise
        print(f"hazviz: no detector ({exc}); recording the geometry only", file=sys.stderr)
        return None


def record(rec: rr.RecordingStream, dataset: Dataset, frames: Iterable[int], pipeline: Pipeline, *,
           progress: bool = True) -> RunStats:
    """Run ``pipeline`` on each frame index and log it to ``rec``; keeps no result.

    The next frame's geometry runs in a second thread while this one's detector runs and it is
    logged (:func:`~hazviz.pipeline.run_overlapped`); ``pipeline_ms`` is each frame's stage time.
    """
    log_static(rec, dataset.categories)
    frames = list(frames)
    stats = RunStats(0, [], [])
    iterator: Iterable[int] = frames
    if progress:
        from tqdm import tqdm

        iterator = tqdm(frames, desc="hazviz run", unit="frame")
    for result in run_overlapped(pipeline, (dataset[i] for i in iterator)):
        stats.pipeline_ms.append(sum(result.timings_ms.values()))
        stats.log_ms.append(log_frame(rec, result, class_names=dataset.categories))
        stats.frames += 1
        del result
    rec.flush()
    return stats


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
    if args.model and not Path(args.model).is_file():
        raise ModelError(f"{args.model}: no such model file")
    dataset = Dataset(args.dataset) if args.dataset else Dataset()
    frames = select_frames(args.frames, len(dataset))
    pipeline = Pipeline(params, detector=load_run_detector(params, required=False))
    if args.bind not in ("127.0.0.1", "localhost", "::1"):
        print(f"hazviz run: warning: --bind {args.bind} exposes the rerun viewer to other machines", file=sys.stderr)
    name = dataset.root.name
    save: Path | None = Path(args.save) if args.save else None
    viewer = "web" if args.serve else "none"
    if not (save or args.serve or args.connect):
        if has_display():
            viewer = "native"
        else:
            save = RECORDINGS_DIR / f"{name}.rrd"
            print(f"hazviz run: no display; saving to {save}", file=sys.stderr)
    recording = open_recording(name, viewer=viewer, save=save, connect=args.connect, host=args.bind,
                               grpc_port=args.port, web_port=args.web_port, memory_limit=args.memory_limit,
                               frames=len(frames), detach=True)
    server = recording.viewer if args.serve else None
    if server is not None:
        print(f"rerun web viewer: {server.web_url}", flush=True)
    try:
        stats = record(recording.rec, dataset, frames, pipeline, progress=not args.no_progress)
        print(f"hazviz run: {stats.frames} frames, logging {stats.mean_log_ms:.1f} ms/frame"
              + (f", {save} ({save.stat().st_size / 1e6:.1f} MB)" if save is not None and save.exists() else ""))
        if server is not None:
            print(f"serving {server.web_url} until Ctrl-C", flush=True)
            while server.running:
                time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        recording.close()
    if save is not None:
        print(f"hazviz run: wrote {save}")
    return 0


# --------------------------------------------------------------------------- hazviz demo
def configure_demo(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=str(DEMO_RECORDING), help=f"recording to write (default {DEMO_RECORDING})")
    parser.add_argument("--frames", metavar="A:B", help="frame indices of the sample (default: all)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def main_demo(args: argparse.Namespace) -> int:
    dataset = Dataset(SAMPLE_DIR)
    params = Params()
    pipeline = Pipeline(params, detector=load_run_detector(params, required=True))
    out = Path(args.out)
    frames = select_frames(args.frames, len(dataset))
    recording = open_recording("demo", save=out, frames=len(frames))
    try:
        stats = record(recording.rec, dataset, frames, pipeline, progress=not args.no_progress)
    finally:
        recording.close()
    print(f"hazviz demo: {stats.frames} frames of {SAMPLE_DIR.name} -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
    print(f"open it with:  rerun {out}   (needs rerun {rr.__version__}: .rrd files open only in matching rerun versions)")
    return 0

