"""``hazviz synth OUT --protocol paper|canonical|wild``: generate a synthetic RGB-D hazmat dataset;
``--protocol composite --onto SOURCE`` pastes placards onto the planes of a recording instead.

The same seed gives byte-identical output, whatever ``--workers``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from hazviz.errors import ParamError
from hazviz.synth.protocols import DEFAULT_FRAMES, PROTOCOLS, frame_specs
from hazviz.synth.textures import BACKGROUNDS
from hazviz.data.frames import default_workers
from hazviz.synth.writer import write_dataset
from hazviz.safe_io import staged_folder


class RenamedToCount(argparse.Action):
    """``--frames N`` of old: every other command reads --frames as a slice, so a count is --count."""

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"--frames {values}: the number of frames to write is --count {values} "
                     f"(--frames is a frame slice in the other commands)")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="output dataset folder (created; must be empty unless --force)")
    parser.add_argument("--protocol", choices=PROTOCOLS, default="paper",
                        help="paper: 9 yaw angles x 3 distances (test set); canonical: fronto-parallel 0.8-1.5 m (training); "
                             "wild: walls, corners, far planes, a pitched or rolled camera, occluders, bad light, a wide-angle camera; "
                             "composite: placards pasted onto the walls, floors and tables of --onto SOURCE (docs/composite.md)")
    parser.add_argument("--onto", metavar="SOURCE", default=None,
                        help="composite only: the recording to paste onto (a dataset folder, TUM sequence or bag)")
    parser.add_argument("--count", type=int, default=None,
                        help=f"number of RGB-D frames (default {DEFAULT_FRAMES['paper']} for paper, {DEFAULT_FRAMES['canonical']} for canonical, "
                             f"{DEFAULT_FRAMES['wild']} for wild, 5 per source frame for composite)")
    parser.add_argument("--frames", action=RenamedToCount, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same bytes)")
    parser.add_argument("--backgrounds", nargs="+", choices=BACKGROUNDS, default=None, metavar="BG",
                        help=f"board backgrounds, cycled over the frames; from {', '.join(BACKGROUNDS)} "
                             "(default: plain plywood for paper, all for canonical)")
    parser.add_argument("--floor-wall-share", type=float, default=None,
                        help="probability of a floor, and independently of a back wall, per frame (default 0.6 paper, 0.3 canonical)")
    parser.add_argument("--yolo-train", type=int, default=3000,
                        help="canonical only: 320x320 YOLO training crops written to OUT/yolo (0 = none)")
    parser.add_argument("--yolo-val", type=int, default=300, help="canonical only: YOLO validation crops")
    parser.add_argument("--photo-share", type=float, default=0.0, metavar="FRACTION",
                        help="canonical only: share of the YOLO crops with a real photograph behind the signs "
                             "(scikit-image's bundled photographs, needs the train extra; default 0)")
    parser.add_argument("--workers", type=int, default=default_workers(limit=8), help="processes (default: all cores)")
    parser.add_argument("--force", action="store_true",
                        help="replace a non-empty OUT (only once the new dataset is complete)")


def main(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise ParamError(f"--workers must be at least 1, got {args.workers}")
    if args.protocol == "composite" or args.onto is not None:
        return main_composite(args)
    frames = DEFAULT_FRAMES[args.protocol] if args.count is None else args.count
    if args.floor_wall_share is not None and not 0 <= args.floor_wall_share <= 1:
        raise ParamError(f"--floor-wall-share must be in [0, 1], got {args.floor_wall_share}")
    if not 0 <= args.photo_share <= 1:
        raise ParamError(f"--photo-share must be in [0, 1], got {args.photo_share}")
    if args.photo_share and args.protocol != "canonical":
        raise ParamError(f"--photo-share applies to --protocol canonical only, not {args.protocol}")
    try:
        specs = frame_specs(args.protocol, frames, args.seed, tuple(args.backgrounds) if args.backgrounds else None)
    except ValueError as exc:
        raise ParamError(str(exc)) from None
    out: Path = args.out
    # Written into a hidden sibling and renamed into place when complete: an interrupted run leaves
    # nothing at OUT, and an existing dataset there survives until the new one is whole.
    with staged_folder(out, force=args.force) as stage:
        # the detector's training crops first: they are what a canonical run is usually for
        if args.protocol == "canonical" and (args.yolo_train or args.yolo_val):
            from hazviz.synth.yolo import write_yolo

            t0 = time.perf_counter()
            stats = write_yolo(stage / "yolo", args.yolo_train, args.yolo_val, args.seed, args.workers,
                               final_root=out / "yolo", photo_share=args.photo_share)
            dt = time.perf_counter() - t0
            n = args.yolo_train + args.yolo_val
            print(f"{out / 'yolo'}: {args.yolo_train} train + {args.yolo_val} val crops in {dt:.1f} s ({n / dt:.1f} crops/s)")
            print(json.dumps(stats["train"], indent=None))
        t0 = time.perf_counter()
        coco = write_dataset(stage, specs, args.workers, args.floor_wall_share, name=out.name)
        dt = time.perf_counter() - t0
    print(f"{out}: {len(coco['images'])} frames, {len(coco['annotations'])} signs "
          f"in {dt:.1f} s ({len(specs) / dt:.2f} frames/s with {args.workers} workers)")
    return 0


def main_composite(args: argparse.Namespace) -> int:
    from hazviz.data.sources import SourceRef
    from hazviz.synth.composite import write_composite
    from hazviz.safe_io import refuse_input_overwrite

    if args.protocol != "composite":
        raise ParamError(f"--onto applies to --protocol composite only, not {args.protocol}")
    if args.onto is None:
        raise ParamError("--protocol composite needs --onto SOURCE: the recording to paste placards onto")
    if args.onto == "realsense":
        raise ParamError("--onto realsense: composite needs a recorded source (record the camera, or hazviz import it)")
    given = [flag for flag, value in (("--backgrounds", args.backgrounds), ("--floor-wall-share", args.floor_wall_share))
             if value is not None]
    if args.photo_share:
        given.append("--photo-share")
    if given:
        raise ParamError(f"{given[0]} does not apply to --protocol composite (its backgrounds are the recording's)")
    refuse_input_overwrite([args.out], args.onto)
    t0 = time.perf_counter()
    with staged_folder(args.out, force=args.force) as stage:
        _, summary = write_composite(stage, SourceRef(str(args.onto)), args.count, args.seed, args.workers,
                                     name=args.out.name)
    dt = time.perf_counter() - t0
    lines = summary.lines()
    print(f"{args.out}: {lines[0]} from {args.onto} in {dt:.1f} s")
    for line in lines[1:]:
        print(line)
    return 0
