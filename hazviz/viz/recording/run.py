"""``hazviz run`` and ``hazviz demo``: run the pipeline over frames and record every stage to rerun.

Sinks: ``--save FILE.rrd``, ``--serve`` (rerun's web viewer on 127.0.0.1 via :mod:`hazviz.viz.recording.viewer`),
``--connect URL`` (a running viewer). Without one, the native viewer is spawned where a display
exists, else the recording goes to ``recordings/<dataset>.rrd``. No FrameResult outlives its
frame, so long runs stay flat in memory.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Iterable, Mapping

import cv2
import numpy as np
import rerun as rr

from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.data.frames import select_frames
from hazviz.data.sources import FrameSource
from hazviz.data.sources.cli import add_source_arguments, live_frames, source_from_args
from hazviz.data.sources.live import LiveSource
from hazviz.detect import Detector
from hazviz.detect.loading import load_detector_for
from hazviz.detect.onnx import DEFAULT_MODEL
from hazviz.errors import (INTERRUPTED_EXIT, USER_ERROR_EXIT, USER_ERRORS, DatasetError, ModelError, ParamError,
                           RecordingError, user_message)
from hazviz.flags import memory_size, port_number
from hazviz.params import Params
from hazviz.params_cli import add_cli_arguments, add_model_arguments, from_cli
from hazviz.frame_runs import run_frames
from hazviz.pipeline import FrameResult, FrameTally, Pipeline
from hazviz.safe_io import refuse_input_overwrite
from hazviz.viz.recording import viewer as rerun_server
from hazviz.viz import style
from hazviz.viz.outcomes import judge
from hazviz.viz.recording.blueprint import LAYOUTS, TALK_STEPS, RunBounds, blueprint
from hazviz.viz.recording.stream import CONNECT_TIMEOUT_S, FLUSH_TIMEOUT_S, has_display, open_recording
from hazviz.viz.recording.frame_logger import FrameLogger, log_angle_plot, log_frame, logged_view_slots
from hazviz.viz.recording.log_queue import DEFAULT_CAPACITY, DropLog, LoggingThread
from hazviz.viz.recording.paths import FRAME_TIMELINE, RUN_LOG
from hazviz.viz.recording.static import log_static


log = logging.getLogger(__name__)

RECORDINGS_DIR = Path("recordings")
DEMO_RECORDING = RECORDINGS_DIR / "demo.rrd"


@dataclass
class RunStats:
    frames: int               # frames recorded
    log_ms: list[float]       # per frame, the ms the pipeline's thread spent handing it to the logging thread
    pipeline_ms: list[float]  # per frame, the ms between two results on the pipeline's thread
    requested: int = 0
    failed: list[tuple[int, str]] = field(default_factory=list)  # (frame index, why)
    tally: FrameTally = field(default_factory=FrameTally)       # frames without plane or depth
    thread_log_ms: list[float] = field(default_factory=list)    # per frame, log_frame's own ms in the logging thread
    dropped: int = 0          # frames the logging queue dropped (a live viewer only)
    camera_dropped: int = 0   # frames a live source delivered that the run never read
    seconds: float = 0.0      # wall time of the run, from the first read to the last frame logged

    @property
    def mean_log_ms(self) -> float:
        return sum(self.log_ms) / len(self.log_ms) if self.log_ms else 0.0

    @property
    def fps(self) -> float:
        """Frames recorded per second of :attr:`seconds`."""
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def logging_line(self) -> str:
        """E.g. ``"logging 0.1 ms/frame on the pipeline's thread (31.2 in the logging thread)"``."""
        line = f"logging {self.mean_log_ms:.1f} ms/frame on the pipeline's thread"
        if self.thread_log_ms:
            line += f" ({sum(self.thread_log_ms) / len(self.thread_log_ms):.1f} in the logging thread)"
        if self.dropped:
            line += f"; {self.dropped} frame{'s' if self.dropped != 1 else ''} not shown (the viewer fell behind)"
        return line

    def live_line(self) -> str:
        """E.g. ``"live: 40 frames kept, 81 dropped by the camera (67 %), 0 by the viewer"``."""
        seen = self.frames + len(self.failed) + self.camera_dropped
        share = 100.0 * self.camera_dropped / seen if seen else 0.0
        return (f"live: {self.frames} frames kept, {self.camera_dropped} dropped by the camera ({share:.0f} %), "
                f"{self.dropped} by the viewer")

    def failures(self) -> str | None:
        """E.g. ``"17 of 18 frames recorded; frame 2 failed: ..."``, or None when none failed."""
        if not self.failed:
            return None
        (index, why), more = self.failed[0], self.failed[1:]
        line = f"{self.frames} of {self.requested} frames recorded; frame {index} failed: {why}"
        if more:
            line += f" (and {len(more)} more: frame{'s' if len(more) > 1 else ''} {', '.join(str(i) for i, _ in more[:10])}" \
                    f"{' ...' if len(more) > 10 else ''})"
        return line


def run_detector(params: Params, categories: Mapping[int, str] | None) -> Detector | None:
    """:func:`~hazviz.detect.loading.load_detector_for` ``params.detector``, before any frame, so a
    bad model fails early; None (geometry only) when the shipped model is absent and none was asked for."""
    if not params.detector.model and not DEFAULT_MODEL.is_file():
        log.warning("no detector (the shipped model %s is missing); recording the geometry only", DEFAULT_MODEL)
        return None
    return load_detector_for(params.detector, categories)


def record(rec: rr.RecordingStream, dataset: FrameSource, frames: Iterable[int], pipeline: Pipeline, *,
           progress: bool = True, fail_fast: bool = False, layout: str | None = "default",
           labels: str = style.LABELS_ERRORS, eval_plot: np.ndarray | None = None, step: int = 1,
           overlap: bool = True, queue: int = DEFAULT_CAPACITY, drop: bool = False) -> RunStats:
    """Run ``pipeline`` on each frame index and log it to ``rec``; keeps no result beyond the queue.

    A frame that cannot be read or run (a corrupt file, inconsistent sizes) is logged as an error at
    its frame and skipped, and the run goes on; with ``fail_fast`` its error is raised instead.

    Frames are logged by a :class:`~hazviz.viz.recording.log_queue.LoggingThread` holding at most
    ``queue`` of them; with ``drop`` (a live viewer) it drops the oldest waiting frame when full,
    else the pipeline waits for it. With ``overlap``, frame t+1's reading, geometry and baseline run
    beside frame t's detector (:func:`~hazviz.frame_runs.run_frames`); the results are the serial ones.

    With a ``layout``, the layout is sent again at the end fitted to what the run showed: as many
    view slots as any frame used (no empty view), the 3D eye on every plane and both cameras, the
    before/after pair on the signs, the time axis on the frames.
    """
    from tqdm import tqdm

    log_static(rec, dataset.categories, eval_plot=eval_plot)
    frames = list(frames)
    FrameLogger.of(rec).repeats.in_order = all(a < b for a, b in zip(frames, frames[1:]))  # see Repeats
    bounds = RunBounds()
    stats = RunStats(0, [], [], requested=len(frames))
    bar = tqdm(total=len(frames), desc="hazviz run", unit="frame", disable=not progress)
    logger = LoggingThread(queue, drop=drop)
    drops = DropLog(rec) if isinstance(dataset, LiveSource) else None
    t_start = t_prev = time.perf_counter()
    try:
        for run in run_frames(pipeline, dataset.__getitem__, frames, overlap=overlap, errors=USER_ERRORS):
            bar.update()
            if run.error is not None:
                if fail_fast:
                    raise run.error
                stats.failed.append((run.index, user_message(run.error)))
                logger.submit(partial(_log_failure, rec, *stats.failed[-1]), droppable=False)
                continue
            result = run.result
            t_got = time.perf_counter()
            stats.pipeline_ms.append((t_got - t_prev) * 1e3)
            if drops is not None:
                stats.camera_dropped = dataset.dropped  # read at its frame: the camera goes on meanwhile
            logger.submit(partial(_log_frame, rec, result, dataset.categories, labels, drops,
                                  stats.camera_dropped + logger.counts.dropped, bounds))
            t_prev = time.perf_counter()
            stats.log_ms.append((t_prev - t_got) * 1e3)
            stats.tally.add(run.index, result.planes.reason)
            stats.frames += 1
            del result, run
    finally:
        bar.close()
        counts = logger.close()  # every queued frame is logged before the layout that fits them
    stats.seconds = time.perf_counter() - t_start
    stats.thread_log_ms, stats.dropped = counts.job_ms, counts.dropped
    if eval_plot is None:
        log_angle_plot(rec)
    if layout is not None and stats.frames:
        rec.send_blueprint(run_blueprint(rec, bounds, layout, pipeline.params, step))
    return stats


def _log_frame(rec: rr.RecordingStream, result: FrameResult, categories: Mapping[int, str], labels: str,
               drops: DropLog | None, dropped: int, bounds: RunBounds) -> float:
    """Log one frame, widen the layout's ``bounds`` by it and, from a live source, log the frames
    dropped so far (``dropped``). The frame is judged once, here, for both (a frame the queue drops
    is not in the bounds: the layout frames what the recording shows). Returns the ms it took."""
    t0 = time.perf_counter()
    outcomes = judge(result)
    log_frame(rec, result, class_names=categories, labels=labels, outcomes=outcomes)
    bounds.add(result, outcomes)
    if drops is not None:
        drops.log(result.frame.index, dropped)
    return (time.perf_counter() - t0) * 1e3


def _log_failure(rec: rr.RecordingStream, index: int, why: str) -> None:
    rec.set_time(FRAME_TIMELINE, sequence=index)
    rec.log(RUN_LOG, rr.TextLog(f"frame {index} not recorded: {why}", level=rr.TextLogLevel.ERROR))


def run_blueprint(rec: rr.RecordingStream, bounds: RunBounds, layout: str, params: Params, step: int = 1):
    """The layout for what ``rec`` holds: its view slots, its scene, the cloud's depth range."""
    return blueprint(max(1, logged_view_slots(rec)), layout, bounds=bounds,
                     depth_range=(params.cloud.depth_min, params.cloud.depth_max), step=step)


def read_plot(path: str | None) -> np.ndarray | None:
    """The eval plot PNG for the talk layout's last step, as RGB; None without a path."""
    if path is None:
        return None
    img = cv2.imread(str(path))
    if img is None:
        raise DatasetError(f"--plot {path}: not a readable image (write one with hazviz eval --plot)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------------------- hazviz run
def configure_run(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--frames", metavar="A:B", help="frame indices, Python slice style (e.g. 0:6, -10:, 0:18:3, 3)")
    add_cli_arguments(parser)
    add_model_arguments(parser)
    sink = parser.add_mutually_exclusive_group()
    sink.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file")
    sink.add_argument("--serve", action="store_true",
                      help="serve rerun's web viewer on --bind (127.0.0.1) and keep serving until Ctrl-C")
    sink.add_argument("--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    parser.add_argument("--bind", default=rerun_server.DEFAULT_HOST,
                        help="--serve / native viewer: bind address (default 127.0.0.1; anything else exposes it)")
    parser.add_argument("--port", type=port_number, default=rerun_server.DEFAULT_GRPC_PORT,
                        help="--serve / native viewer: gRPC port (the next free one if busy)")
    parser.add_argument("--web-port", type=port_number, default=rerun_server.DEFAULT_WEB_PORT, help="--serve: web viewer port (next free one if busy)")
    parser.add_argument("--memory-limit", metavar="SIZE", type=memory_size, default=None,
                        help="viewer/server memory limit, e.g. 2GB or 25%% (oldest data is dropped when reached)")
    parser.add_argument("--layout", choices=LAYOUTS, default="default",
                        help="default: the method at a glance; talk: the method step by step, one tab per step")
    parser.add_argument("--step", type=int, default=1, metavar="N",
                        help=f"talk layout: the step (tab) it opens at, 1-{len(TALK_STEPS)} (default 1)")
    parser.add_argument("--labels", choices=style.LABEL_MODES, default=style.LABELS_ERRORS,
                        help="errors: label misses and false positives (default); all: every box and tile; none")
    parser.add_argument("--plot", metavar="PLOT.png",
                        help="the AP50-vs-angle plot (hazviz eval --plot) shown in the talk layout's last step")
    parser.add_argument("--fail-fast", action="store_true",
                        help="stop at the first frame that cannot be recorded (default: skip it, report it, exit 1)")


def report_run(command: str, stats: RunStats) -> int:
    """Print the frames without plane or depth and the failed frames; the exit code they give."""
    line = stats.tally.summary()
    if line:
        print(f"hazviz {command}: {line}", file=sys.stderr)
    failures = stats.failures()
    if failures:
        print(f"hazviz {command}: {failures}", file=sys.stderr)
        return USER_ERROR_EXIT
    return 0


def _sink_choice(args: argparse.Namespace, name: str, save: Path | None) -> tuple[str, Path | None]:
    """(viewer, save file): the sinks asked for; with none, the native viewer where there is a
    display, else ``recordings/<name>.rrd``."""
    if save or args.serve or args.connect:
        return ("web" if args.serve else "none"), save
    if has_display():
        return "native", save
    log.info("no display; saving to %s", RECORDINGS_DIR / f"{name}.rrd")
    return "none", RECORDINGS_DIR / f"{name}.rrd"


def main_run(args: argparse.Namespace) -> int:
    params = from_cli(args)
    if args.model and not Path(args.model).is_file():
        raise ModelError(f"{args.model}: no such model file")
    dataset = source_from_args(args)
    frames = live_frames(dataset, args.frames) or select_frames(args.frames, len(dataset))
    if not 1 <= args.step <= len(TALK_STEPS):
        raise ParamError(f"--step {args.step}: the talk has steps 1 to {len(TALK_STEPS)}")
    eval_plot = read_plot(args.plot)
    pipeline = Pipeline(params, detector=run_detector(params, dataset.categories))
    if args.bind not in ("127.0.0.1", "localhost", "::1"):
        log.warning("--bind %s exposes the rerun viewer to other machines", args.bind)
    name = dataset.name
    save: Path | None = Path(args.save) if args.save else None
    refuse_input_overwrite([save], dataset.root)
    viewer, save = _sink_choice(args, name, save)
    recording = open_recording(name, viewer=viewer, save=save, connect=args.connect, host=args.bind,
                               grpc_port=args.port, web_port=args.web_port, memory_limit=args.memory_limit,
                               frames=len(frames), detach=True, layout=args.layout, step=args.step)
    server = recording.viewer if args.serve else None
    if server is not None:
        print(f"rerun web viewer: {server.web_url}", flush=True)
    stats: RunStats | None = None
    interrupted = False
    try:
        stats = record(recording.rec, dataset, frames, pipeline, progress=not args.quiet,
                       fail_fast=args.fail_fast, layout=args.layout, labels=args.labels, eval_plot=eval_plot,
                       step=args.step, drop=isinstance(dataset, LiveSource) and save is None)
        recording.flush()  # within a timeout: a viewer that went away fails here, naming it
        print(f"hazviz run: {stats.frames} frames in {stats.seconds:.1f} s ({stats.fps:.1f} frames/s), "
              f"{stats.logging_line()}")
        if isinstance(dataset, LiveSource):
            print(f"hazviz run: {stats.live_line()}")
        if server is not None:
            print(f"serving {server.web_url} until Ctrl-C", flush=True)
            while server.running:
                time.sleep(0.5)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        try:  # after Ctrl-C, a viewer that went down with it (the same process group) gets a short wait;
            # an interrupted or failed run keeps NAME.partial.rrd, and the interrupted line below names it
            recording.close(CONNECT_TIMEOUT_S if interrupted and recording.networked else FLUSH_TIMEOUT_S,
                            complete=stats is not None, warn=not interrupted)
        except RecordingError as exc:
            if not interrupted:
                raise
            print(f"hazviz run: {exc}", file=sys.stderr)  # the exit code stays the interrupt's
        finally:
            dataset.close()
    if interrupted:
        kept = recording.kept if save is not None else None
        print("hazviz run: interrupted" + (f"; {kept} holds the frames recorded so far" if kept else ""),
              file=sys.stderr)
    if save is not None and recording.kept == save:
        print(f"hazviz run: wrote {save} ({save.stat().st_size / 1e6:.1f} MB)")
    code = report_run("run", stats) if stats is not None else INTERRUPTED_EXIT
    return INTERRUPTED_EXIT if interrupted else code


# --------------------------------------------------------------------------- hazviz demo
def configure_demo(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=str(DEMO_RECORDING), help=f"recording to write (default {DEMO_RECORDING})")
    parser.add_argument("--frames", metavar="A:B", help="frame indices of the sample (default: all)")
    parser.add_argument("--fail-fast", action="store_true", help="stop at the first frame that cannot be recorded")


def main_demo(args: argparse.Namespace) -> int:
    dataset = Dataset(SAMPLE_DIR)
    params = Params()
    pipeline = Pipeline(params, detector=load_detector_for(params.detector, dataset.categories))
    out = Path(args.out)
    frames = select_frames(args.frames, len(dataset))
    recording = open_recording("demo", save=out, frames=len(frames))
    try:
        stats = record(recording.rec, dataset, frames, pipeline, progress=not args.quiet,
                       fail_fast=args.fail_fast)
    finally:
        recording.close()
    print(f"hazviz demo: {stats.frames} frames of {SAMPLE_DIR.name} -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
    print(f"open it with:  rerun {out}   (written by rerun {rr.__version__}; a newer rerun updates it with: rerun rrd migrate {out})")
    return report_run("demo", stats)

