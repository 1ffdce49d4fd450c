"""``hazviz import SOURCE OUT``: convert any frame source into the dataset folder layout.

For users who want a fixed dataset to annotate or share. Frames are written as they come out
of the source (registered, undistorted), colour as PNG, depth as 16-bit PNG at the source's
depth scale, with ``camera_intrinsic.json``; ground truth the source carries becomes
``annotations.json`` with its file names rewritten; ``source_frames.csv`` maps each written
stem to the frame it came from (a bag's colour stamp, a TUM file name).

OUT is built in a hidden sibling folder and renamed into place at the end, so an interrupted
import leaves OUT as it was. A non-empty OUT is refused unless ``--force`` replaces it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from hazviz.data.sources.folder import write_intrinsics
from hazviz.errors import OutputError
from hazviz.data.sources import FrameSource
from hazviz.data.frames import select_frames
from hazviz.data.sources.cli import add_source_arguments, live_frames, source_from_args
from hazviz.safe_io import refuse_overlap, staged_folder

UINT16_MAX = 65535


def configure(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser, required=True)
    parser.add_argument("out", metavar="OUT", help="dataset folder to write (must be empty or absent)")
    parser.add_argument("--frames", metavar="A:B", help="only these frames: A:B, A:B:STEP or N (Python slice rules; "
                        "a live camera needs 0:N)")
    parser.add_argument("--force", action="store_true", help="replace a non-empty OUT")


def main(args: argparse.Namespace) -> int:
    out = Path(args.out)
    source = source_from_args(args)
    try:
        refuse_overlap(out, source.root)  # before "not empty": --force would not help
        check_out(out, args.force)
        frames = live_frames(source, args.frames) or select_frames(args.frames, len(source))
        written, clipped = import_source(source, out, frames=frames, force=args.force, progress=not args.quiet)
    finally:
        source.close()
    note = f"; {clipped} depth pixels beyond {UINT16_MAX / source.intrinsics.depth_scale:.2f} m written as 0" if clipped else ""
    print(f"hazviz import: {written} frames of {source.root} -> {out}{note}")
    return 0


def check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise OutputError(f"{out}: not empty; pass --force to replace it")


def import_source(source: FrameSource, out: Path, *, frames: Sequence[int] | None = None, force: bool = False,
                  progress: bool = True) -> tuple[int, int]:
    """Write ``frames`` (default: all) of ``source`` to ``out`` in the folder layout.

    Returns (frames written, depth pixels set to 0 because the 16-bit PNG cannot hold them).
    A non-empty ``out`` is refused unless ``force``; an ``out`` that is, holds or lies inside the
    source is refused always.
    """
    refuse_overlap(out, source.root)
    frames = frames if frames is not None else range(len(source))
    scale = float(source.intrinsics.depth_scale)
    clipped = 0
    from tqdm import tqdm

    with staged_folder(out, force=force) as tmp:
        (tmp / "color").mkdir()
        (tmp / "depth").mkdir()
        rows = ["stem,source_stem"]
        stems: dict[str, str] = {}
        for n, i in enumerate(tqdm(frames, desc="hazviz import", unit="frame", disable=not progress, file=sys.stderr)):
            frame = source[i]
            stem = f"{n:06d}"
            units, over = depth_units(frame.depth, scale)
            clipped += over
            _write(tmp / "color" / f"{stem}.png", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
            _write(tmp / "depth" / f"{stem}.png", units)
            stems[frame.stem] = stem
            rows.append(f"{stem},{frame.stem}")
        intr = source.intrinsics
        write_intrinsics(tmp / "camera_intrinsic.json", intr.width, intr.height, intr.K, scale)
        (tmp / "source_frames.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
        if source.coco is not None:
            coco = _renamed_ground_truth(source.coco, stems)
            (tmp / "annotations.json").write_text(json.dumps(coco, indent=1) + "\n", encoding="utf-8")
    return len(frames), clipped


def depth_units(depth: np.ndarray, scale: float) -> tuple[np.ndarray, int]:
    """(H, W) float32 metres -> ((H, W) uint16 at ``scale`` units per metre, the count of pixels
    beyond the 16-bit range written as 0). NaN and inf are no measurement (0) too."""
    units = np.rint(np.nan_to_num(depth.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0) * scale)
    over = units > UINT16_MAX
    units[over | (units < 0)] = 0
    return units.astype(np.uint16), int(over.sum())


def _write(path: Path, image: np.ndarray) -> None:
    # Encoded in memory and written here: a full disk is then an OSError naming the file, where
    # cv2.imwrite would print libpng's own "Write Error" line and return only False.
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise OutputError(f"{path}: OpenCV cannot encode this image as PNG")
    try:
        path.write_bytes(png.tobytes())
    except OSError as exc:
        raise OutputError(f"{path}: cannot write it ({exc.strerror or exc})") from None


def _renamed_ground_truth(coco: dict[str, Any], stems: dict[str, str]) -> dict[str, Any]:
    """The COCO dict restricted to the written frames, each image's file_name its new colour file."""
    images = []
    for img in coco["images"]:
        stem = stems.get(Path(str(img["file_name"])).stem)
        if stem is not None:
            images.append({**img, "file_name": f"color/{stem}.png"})
    ids = {int(img["id"]) for img in images}
    annotations = [a for a in coco.get("annotations", []) if int(a["image_id"]) in ids]
    return {**coco, "images": images, "annotations": annotations}

