"""``hazviz export``: what a slide needs, without a viewer.

- PNG stills of chosen frames, 16:9, each composed side by side (before: the detector on the raw
  image | the plane rectified with its tiles | after: ours, back-projected), each raw panel with
  its count badge ("ours 12 / 13 · 1 FP"), over the caption "60° · 1.5 m · baseline 2/13 · ours 12/13";
- an H.264 MP4 (yuv420p, what slide software and browsers play) of the same frames at ``--fps``,
  encoded by the FFmpeg that imageio-ffmpeg ships (the ``video`` extra);
- the AP50-vs-angle plot of an eval report as PNG at ``--dpi``, or as SVG/PDF, with the error
  breakdown's plots when the report has one (``eval --diagnose``).

The frames are drawn by :mod:`hazviz.viz.slides.compose` from the pipeline's results, not captured
from a GUI.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from hazviz.data.frames import select_frames
from hazviz.data.sources import FrameSource
from hazviz.data.sources.cli import add_source_arguments, source_from_args
from hazviz.errors import DatasetError, ParamError
from hazviz.params_cli import add_cli_arguments, add_model_arguments, from_cli
from hazviz.pipeline import Pipeline
from hazviz.flags import plot_dpi
from hazviz.safe_io import refuse_input_overwrite, refuse_special, write_bytes
from hazviz.viz import style
from hazviz.viz.outcomes import judge
from hazviz.viz.plane_identity import PlaneTracker, board_plane
from hazviz.viz.slides.compose import compose_frame

VIDEO_CODEC = "libx264"  # H.264, in the yuv420p pixels every player decodes
VIDEO_EXTRA_HINT = "pip install 'hazviz[video]' (imageio-ffmpeg: an FFmpeg with H.264)"


def configure(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--frames", metavar="A:B", help="frame indices, Python slice style (default: all)")
    parser.add_argument("--out", metavar="DIR", default="out/export", help="folder for the stills (default out/export)")
    parser.add_argument("--no-stills", action="store_true", help="write no PNG stills")
    parser.add_argument("--video", metavar="FILE.mp4", help="also write the frames as an MP4")
    parser.add_argument("--fps", type=float, default=2.0, help="video frames per second (default 2)")
    parser.add_argument("--height", type=int, default=720, help="height of each 16:9 frame in pixels (default 720: 1280x720)")
    parser.add_argument("--labels", choices=style.LABEL_MODES, default=style.LABELS_ERRORS,
                        help="errors: label misses and false positives (default); all: every box; none")
    parser.add_argument("--no-zoom", action="store_true", help="show the whole raw image, not the part with the signs")
    parser.add_argument("--report", metavar="REPORT.json", help="an eval report (hazviz eval --json): write its AP50-vs-angle plot, and with --diagnose its "
                             "error breakdown and confusion matrix")
    parser.add_argument("--plot-format", choices=("png", "svg", "pdf"), default="png", help="format of the plot (default png)")
    parser.add_argument("--dpi", type=plot_dpi, default=200, help="resolution of a PNG plot (default 200; 10-1200)")
    add_model_arguments(parser)
    add_cli_arguments(parser)


def write_video(frames: list[np.ndarray], path: str | Path, fps: float = 2.0) -> Path:
    """Write RGB ``frames`` (all of one size, even sides) as an H.264 MP4 at ``fps``.

    The video is encoded beside ``path`` and moved into place when complete, so a failed export
    never leaves a truncated file under the name asked for.

    Raises:
        OSError: imageio-ffmpeg is not installed, or FFmpeg failed.
        ValueError: a frame's size differs from the first's.
    """
    try:
        import imageio_ffmpeg
    except ImportError:
        raise OSError(f"{path}: writing H.264 needs imageio-ffmpeg: {VIDEO_EXTRA_HINT}") from None
    path = Path(path)
    refuse_special(path, "video")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    h, w = frames[0].shape[:2]
    writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=float(fps), codec=VIDEO_CODEC, pix_fmt_in="rgb24",
                                         pix_fmt_out="yuv420p", quality=None, bitrate=None,
                                         output_params=["-crf", "20", "-movflags", "+faststart"],
                                         macro_block_size=2, ffmpeg_log_level="error")
    try:
        writer.send(None)
        for f in frames:
            if f.shape[:2] != (h, w):
                raise ValueError(f"{path}: frame of size {f.shape[1]}x{f.shape[0]}, expected {w}x{h}")
            writer.send(np.ascontiguousarray(f, np.uint8))
        writer.close()
        tmp.replace(path)
    except (RuntimeError, BrokenPipeError) as exc:
        raise OSError(f"{path}: FFmpeg could not encode H.264 ({exc})") from None
    finally:
        writer.close()
        tmp.unlink(missing_ok=True)
    return path


def export_frames(dataset: FrameSource, indices, pipeline: Pipeline, height: int = 720,
                  labels: str = style.LABELS_ERRORS, zoom: bool = True):
    """Yield ``(index, stem, composed RGB frame)`` for each frame index; a plane keeps its colour
    from frame to frame (:class:`~hazviz.viz.plane_identity.PlaneTracker`)."""
    names = style.class_names(dataset.categories)
    planes = PlaneTracker()
    for i in indices:
        frame = dataset[i]
        result = pipeline.run(frame, outputs=("merge", "baseline"))
        outcomes = judge(result)
        outcomes = replace(outcomes, plane_ids=planes.identify(result.planes.planes, board_plane(result, outcomes)))
        yield i, frame.stem, compose_frame(result, names, height, labels, outcomes=outcomes, zoom=zoom)


def main(args: argparse.Namespace) -> int:
    if not 144 <= args.height <= 4320:
        raise ParamError(f"--height {args.height}: from 144 to 4320 pixels")
    if args.fps <= 0:
        raise ParamError(f"--fps {args.fps}: must be positive")
    written: list[Path] = []
    if args.report:
        written += _plot(Path(args.report), Path(args.out), args.plot_format, args.dpi)
    if not args.report or args.video or args.frames:
        from hazviz.viz.recording.run import run_detector

        params = from_cli(args)
        dataset = source_from_args(args)
        try:
            refuse_input_overwrite([args.out, args.video], dataset.root)
            if args.video:
                refuse_special(args.video, "video")  # before the frames are computed
            pipeline = Pipeline(params, detector=run_detector(params, dataset.categories))
            out = Path(args.out)
            frames = []
            for i, stem, img in export_frames(dataset, select_frames(args.frames, len(dataset)), pipeline,
                                              args.height, args.labels, zoom=not args.no_zoom):
                if not args.no_stills:
                    ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6])
                    written.append(write_bytes(out / f"{i:04d}_{stem}.png", png.tobytes()))
                if args.video:
                    frames.append(img)
            if args.video and frames:
                try:
                    written.append(write_video(frames, args.video, args.fps))
                except OSError as exc:
                    raise ParamError(f"--video: {exc}") from None
        finally:
            dataset.close()
    for p in written:
        print(f"wrote {p}", file=sys.stderr)
    return 0


def _plot(report_path: Path, out: Path, fmt: str, dpi: float) -> list[Path]:
    from hazviz.eval.report import report_plots

    try:
        report = json.loads(report_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{report_path}: not a readable eval report ({exc})") from None
    if not isinstance(report, dict) or "modes" not in report:
        raise DatasetError(f"{report_path}: not an eval report (no 'modes'; write one with hazviz eval --json)")
    return report_plots(report, out, report_path.stem, fmt, dpi)
