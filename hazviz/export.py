"""``hazviz export``: what a slide needs, without a viewer.

- PNG stills of chosen frames, each composed side by side (raw + baseline | rectified view +
  tiles | ours, back-projected) over the caption "60° · 1.5 m · baseline 3/13 · ours 13/13";
- an MP4 of the same frames (OpenCV's bundled FFmpeg, codec ``mp4v``);
- the AP50-vs-angle plot of an eval report as PNG at ``--dpi``, or as SVG/PDF, with the error
  breakdown's plots when the report has one (``eval --diagnose``).

The frames are drawn by :mod:`hazviz.viz.slides.compose` from the pipeline's results, not captured
from a GUI.
"""

from __future__ import annotations

import argparse
import json
import sys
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
from hazviz.viz.slides.compose import compose_frame

VIDEO_CODEC = "mp4v"  # encodes with the FFmpeg inside opencv-python; H.264 needs an external encoder


def configure(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--frames", metavar="A:B", help="frame indices, Python slice style (default: all)")
    parser.add_argument("--out", metavar="DIR", default="out/export", help="folder for the stills (default out/export)")
    parser.add_argument("--no-stills", action="store_true", help="write no PNG stills")
    parser.add_argument("--video", metavar="FILE.mp4", help="also write the frames as an MP4")
    parser.add_argument("--fps", type=float, default=1.0, help="video frames per second (default 1: one frame per slide beat)")
    parser.add_argument("--panel-height", type=int, default=360, help="height of each panel in pixels (default 360)")
    parser.add_argument("--labels", choices=style.LABEL_MODES, default=style.LABELS_ERRORS,
                        help="errors: label misses and false positives (default); all: every box; none")
    parser.add_argument("--no-zoom", action="store_true", help="show the whole raw image, not the part with the signs")
    parser.add_argument("--report", metavar="REPORT.json", help="an eval report (hazviz eval --json): write its AP50-vs-angle plot, and with --diagnose its "
                             "error breakdown and confusion matrix")
    parser.add_argument("--plot-format", choices=("png", "svg", "pdf"), default="png", help="format of the plot (default png)")
    parser.add_argument("--dpi", type=plot_dpi, default=200, help="resolution of a PNG plot (default 200; 10-1200)")
    add_model_arguments(parser)
    add_cli_arguments(parser)


def write_video(frames: list[np.ndarray], path: str | Path, fps: float = 1.0) -> Path:
    """Write RGB ``frames`` (all of one size, even sides) as an MP4; raises when the codec is missing.

    The video is encoded beside ``path`` and moved into place when complete, so a failed export
    never leaves a truncated file under the name asked for."""
    path = Path(path)
    refuse_special(path, "video")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*VIDEO_CODEC), float(fps), (w, h))
    if not writer.isOpened():
        raise OSError(f"{path}: OpenCV cannot write {VIDEO_CODEC} video here")
    try:
        for f in frames:
            if f.shape[:2] != (h, w):
                raise ValueError(f"{path}: frame of size {f.shape[1]}x{f.shape[0]}, expected {w}x{h}")
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        writer.release()
        tmp.replace(path)
    finally:
        writer.release()
        tmp.unlink(missing_ok=True)
    return path


def export_frames(dataset: FrameSource, indices, pipeline: Pipeline, panel_height: int = 360,
                  labels: str = style.LABELS_ERRORS, zoom: bool = True):
    """Yield ``(index, stem, composed RGB frame)`` for each frame index."""
    names = style.class_names(dataset.categories)
    for i in indices:
        frame = dataset[i]
        result = pipeline.run(frame, outputs=("merge", "baseline"))
        yield i, frame.stem, compose_frame(result, names, panel_height, labels, zoom=zoom)


def main(args: argparse.Namespace) -> int:
    if args.panel_height < 64:
        raise ParamError(f"--panel-height {args.panel_height}: at least 64 pixels")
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
                                              args.panel_height, args.labels, zoom=not args.no_zoom):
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
