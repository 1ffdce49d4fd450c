"""The command-line face of frame sources: one set of flags every command shares.

``SOURCE`` is positional (or ``--source SOURCE``; ``--source realsense`` for the live camera);
the per-format flags apply where they make sense and are ignored elsewhere.
"""

from __future__ import annotations

import argparse
from typing import Any

from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.errors import ParamError
from hazviz.data.sources import FrameSource, SourceRef, open_source
from hazviz.data.sources.association import DEFAULT_TOLERANCE_S

SOURCE_HELP = ("a dataset folder, a TUM RGB-D sequence, a ROS 1 .bag, a RealSense .bag, a ROS 2 bag "
               f"(folder, .db3 or .mcap), or 'realsense' for a live camera (default: the bundled sample, {SAMPLE_DIR.name})")


def add_source_arguments(parser: argparse.ArgumentParser, positional: bool = True, required: bool = False) -> None:
    """SOURCE (positional unless ``positional`` is False), ``--source`` and the per-format flags."""
    if positional:
        parser.add_argument("source", nargs=None if required else "?", default=None, metavar="SOURCE", help=SOURCE_HELP)
    parser.add_argument("--source", dest="source_flag", metavar="SOURCE", default=None,
                        help="the source, as a flag (e.g. --source realsense)")
    g = parser.add_argument_group("recorded sources (bags, TUM)")
    g.add_argument("--color-topic", metavar="TOPIC", help="colour image topic of a bag (default: found by name)")
    g.add_argument("--depth-topic", metavar="TOPIC", help="depth image topic of a bag, aligned to colour (default: found by name)")
    g.add_argument("--info-topic", metavar="TOPIC", help="CameraInfo topic of the colour camera (default: found by name)")
    g.add_argument("--intrinsics", metavar="FILE", help="camera_intrinsic.json (Open3D layout) instead of the recorded "
                   "intrinsics; for TUM also a preset: fr1, fr2 or fr3")
    g.add_argument("--annotations", metavar="FILE", help="COCO ground truth whose image file names are the colour "
                   "stems (default: annotations.json in a folder source, NAME.annotations.json beside a bag file)")
    g.add_argument("--tolerance-ms", type=float, default=None, metavar="MS",
                   help=f"pair colour with the nearest depth within this many ms (default {DEFAULT_TOLERANCE_S * 1e3:g})")
    g.add_argument("--keep", type=int, default=None, metavar="N",
                   help="live camera: frames kept for stepping back (default 64)")


def source_spec(args: argparse.Namespace) -> str | None:
    positional, flag = getattr(args, "source", None), getattr(args, "source_flag", None)
    if positional is not None and flag is not None and positional != flag:
        raise ParamError(f"two sources given: {positional} and --source {flag}; pass one")
    return flag if flag is not None else positional


def source_options(args: argparse.Namespace) -> dict[str, Any]:
    """The :func:`open_source` options the flags name (a worker process reopens the source with them)."""
    if args.tolerance_ms is not None and args.tolerance_ms < 0:
        raise ParamError(f"--tolerance-ms {args.tolerance_ms:g}: must be 0 or more")
    return {"color_topic": args.color_topic, "depth_topic": args.depth_topic, "info_topic": args.info_topic,
            "intrinsics": args.intrinsics, "annotations": args.annotations,
            "tolerance_s": None if args.tolerance_ms is None else args.tolerance_ms / 1e3, "keep": args.keep,
            "replay_fps": getattr(args, "replay_fps", None)}


def source_ref(args: argparse.Namespace) -> SourceRef:
    """The source the flags name, as a :class:`SourceRef` a worker process can open again."""
    spec = source_spec(args)
    return SourceRef(None if spec is None else str(spec), {k: v for k, v in source_options(args).items() if v is not None})


def source_from_args(args: argparse.Namespace) -> FrameSource:
    return open_source(source_spec(args), **source_options(args))


def live_frames(source: FrameSource, spec: str | None) -> list[int] | None:
    """For a live camera (or a replay): the frame numbers ``--frames 0:N`` asks for (a live source has no end,
    so it needs one); None for any other source."""
    from hazviz.data.frames import select_frames
    from hazviz.data.sources.live import LiveSource

    if not isinstance(source, LiveSource):
        return None
    if not spec or ":" not in spec or not spec.split(":")[1].strip():
        raise ParamError("a live camera has no last frame: pass --frames 0:N to capture N frames")
    return select_frames(spec, int(spec.split(":")[1]))
