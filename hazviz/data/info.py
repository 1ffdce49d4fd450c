"""``hazviz info [SOURCE]``: validate a frame source and print what it holds.

Opening the source checks its structure (intrinsics, colour/depth pairing, annotations). For a
dataset folder every PNG header is read too (size, bit depth: cheap, so a wrong frame deep in a
long sequence is still found). Then a sample of frames is decoded in full for the depth
statistics, and a few for whether their depth edges meet their colour edges (registration).
Recorded sources also say how colour and depth were paired (and how many colour frames the
tolerance dropped), whether the images are undistorted, and how depth was registered.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from hazviz.data.image_header import ImageHeader, check_size, jpeg_header, png_header
from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.errors import DatasetError, ParamError
from hazviz.data.registration import registration_check
from hazviz.data.sources import FrameSource, open_source
from hazviz.data.sources.cli import add_source_arguments, source_options, source_spec
from hazviz.safe_io import stale_partials

REGISTRATION_FRAMES = 5  # frames whose depth edges are matched against their colour edges


def configure(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--sample", type=int, default=24, metavar="N",
                        help="frames decoded for the depth statistics, evenly spread (default 24; 0 = all)")
    parser.add_argument("--json", action="store_true",
                        help="print the same as one JSON object (for scripts) in place of the text")


def main(args: argparse.Namespace) -> int:
    spec = source_spec(args)
    if spec is None and not SAMPLE_DIR.is_dir():
        raise DatasetError(f"{SAMPLE_DIR}: the bundled sample dataset is not there yet; pass a source: hazviz info SOURCE")
    if args.sample < 0:
        raise ParamError(f"--sample {args.sample}: must be 0 (all frames) or more")
    source = open_source(SAMPLE_DIR if spec is None else spec, **source_options(args))
    try:
        print(json.dumps(summary(source, args.sample), indent=2) if args.json else describe(source, args.sample))
    finally:
        source.close()
    return 0


HEADER_BYTES = 1 << 16  # enough for a JPEG's EXIF segment before its frame header


def image_header(path: Path) -> ImageHeader:
    """The size (and a PNG's bit depth and colour type) from an image file's header, without
    decoding it; DatasetError when it is neither PNG nor JPEG, or larger than hazviz reads."""
    try:
        with open(path, "rb") as f:
            head = f.read(HEADER_BYTES)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    header = jpeg_header(head, str(path)) if head[:2] == b"\xff\xd8" else png_header(head[:33], str(path))
    check_size(header.width, header.height, str(path))
    return header


def check_headers(dataset: Dataset) -> None:
    """Check every colour and depth header against the intrinsics, without decoding pixels."""
    w, h = dataset.intrinsics.width, dataset.intrinsics.height
    for i in range(len(dataset)):
        color = image_header(dataset.color_path(i))
        if color.bit_depth != 8:
            raise DatasetError(f"{dataset.color_path(i)}: colour must be 8-bit, got {color.bit_depth}-bit")
        if (color.width, color.height) != (w, h):
            raise DatasetError(f"{dataset.color_path(i)}: colour is {color.width}x{color.height}, "
                               f"but camera_intrinsic.json says {w}x{h}")
        depth = image_header(dataset.depth_path(i))
        if depth.format != "png" or depth.bit_depth != 16 or depth.color_type != 0:
            got = f"{depth.bit_depth}-bit colour type {depth.color_type}" if depth.format == "png" else "a JPEG"
            raise DatasetError(f"{dataset.depth_path(i)}: depth must be a single-channel uint16 PNG, got {got}")
        if (depth.width, depth.height) != (color.width, color.height):
            raise DatasetError(f"{dataset.depth_path(i)}: depth is {depth.width}x{depth.height}, "
                               f"but its colour frame is {color.width}x{color.height}")


def sample_indices(n: int, sample: int) -> list[int]:
    """``sample`` frame indices spread evenly over ``n`` frames (all when sample is 0 or >= n)."""
    if sample == 0 or sample >= n:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, sample)})


def depth_statistics(dataset: FrameSource, indices: list[int]) -> dict[str, float]:
    """Valid share and min/median/max metres of the valid depth over the frames ``indices``."""
    valid_share, values = [], []
    for i in indices:
        frame = dataset[i]  # decodes and validates colour and depth
        d = frame.depth
        ok = d > 0
        valid_share.append(float(ok.mean()))
        # A strided subsample keeps the median cheap on long sequences.
        values.append(d[ok][:: max(1, int(ok.sum()) // 20000)])
    allv = np.concatenate(values) if values else np.zeros(0)
    stats = {"frames": len(indices), "valid": float(np.mean(valid_share)) if valid_share else 0.0}
    if len(allv):
        stats.update(min=float(allv.min()), median=float(np.median(allv)), max=float(allv.max()))
    return stats


def describe(dataset: FrameSource, sample: int = 24) -> str:
    """The validated summary ``hazviz info`` prints."""
    if isinstance(dataset, Dataset):
        check_headers(dataset)
    lines = list(dataset.describe())
    for stale in stale_partials(dataset.root):
        lines.append(f"stale       {stale}: left beside it by an interrupted hazviz write, not a dataset; "
                     f"remove it with: rm -r '{stale}'")
    stats = depth_statistics(dataset, sample_indices(len(dataset), sample))
    scope = "all frames" if stats["frames"] == len(dataset) else f"{stats['frames']} sampled frames"
    if "median" in stats:
        lines.append(f"depth       over {scope}: {stats['valid']:.1%} of pixels valid, "
                     f"min {stats['min']:.3f} m, median {stats['median']:.3f} m, max {stats['max']:.3f} m")
    else:
        lines.append(f"depth       over {scope}: no valid depth at all")
    judged = sample_indices(len(dataset), REGISTRATION_FRAMES)
    lines.append("registration " + registration_check([(dataset[i].rgb, dataset[i].depth) for i in judged]).describe())
    if dataset.coco is None:
        lines.append("annotations none (no ground truth)")
        return "\n".join(lines)
    ann_path = getattr(dataset, "annotations_path", None)
    if ann_path is not None:
        lines.append(f"ground truth {ann_path}")
    annotations, per_class, annotated = annotation_counts(dataset.coco)
    lines.append(f"annotations {annotations} boxes on {annotated} of {len(dataset.coco['images'])} images")
    width = max((len(name) for name in dataset.categories.values()), default=4)
    for cid in sorted(set(dataset.categories) | set(per_class)):
        lines.append(f"  {cid:>3}  {dataset.categories.get(cid, '?'):<{width}}  {per_class.get(cid, 0)}")
    meta = metadata_values(dataset)
    if meta:
        lines.append("metadata")
        for key, counts in meta.items():
            lines.append(f"  {key}: " + ", ".join(f"{_fmt(v)} ({c})" for v, c in counts))
    return "\n".join(lines)


def annotation_counts(coco: dict[str, Any]) -> tuple[int, Counter, int]:
    """(boxes, boxes per category id, images with at least one box) of a COCO ground truth."""
    annotations = coco.get("annotations", [])
    return (len(annotations), Counter(int(a["category_id"]) for a in annotations),
            len({int(a["image_id"]) for a in annotations}))


def summary(dataset: FrameSource, sample: int = 24) -> dict[str, Any]:
    """What :func:`describe` says, as one JSON-ready dict (``hazviz info --json``).

    Keys: ``source``, ``kind``, ``name``, ``frames``, ``stems`` (first, last), ``image`` (width,
    height), ``intrinsics`` (fx, fy, cx, cy, depth_scale), ``distortion``, ``pairing``, ``depth``
    (frames, valid share, min/median/max m), ``registration`` (shift, frames, looked, registered),
    ``ground_truth``, ``annotations`` (boxes, images, annotated_images, per_class) and ``metadata``
    (key -> [[value, images], ...]); absent parts are null.
    """
    from hazviz import __version__

    if isinstance(dataset, Dataset):
        check_headers(dataset)
    intr = dataset.intrinsics
    K = np.asarray(intr.K, np.float64)
    camera = getattr(dataset, "camera", None)
    association = getattr(dataset, "association", None)
    judged = sample_indices(len(dataset), REGISTRATION_FRAMES)
    reg = registration_check([(dataset[i].rgb, dataset[i].depth) for i in judged])
    stems = list(dataset.stems)
    doc: dict[str, Any] = {
        "hazviz_version": __version__, "source": str(dataset.root), "kind": getattr(dataset, "kind", None),
        "name": dataset.name, "frames": len(dataset), "stems": [stems[0], stems[-1]] if stems else [],
        "image": {"width": int(intr.width), "height": int(intr.height)},
        "intrinsics": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                       "depth_scale": float(intr.depth_scale)},
        "distortion": camera.describe() if camera is not None and camera.distorted else None,
        "pairing": association.describe() if association is not None else None,
        "depth": depth_statistics(dataset, sample_indices(len(dataset), sample)),
        "registration": {"shift": list(reg.shift) if reg.shift is not None else None, "frames": reg.frames,
                         "looked": reg.looked, "registered": reg.registered},
        "ground_truth": None, "annotations": None, "metadata": None,
    }
    if dataset.coco is not None:
        ann_path = getattr(dataset, "annotations_path", None)
        boxes, per_class, annotated = annotation_counts(dataset.coco)
        doc["ground_truth"] = str(ann_path) if ann_path is not None else None
        doc["annotations"] = {
            "boxes": boxes, "images": len(dataset.coco["images"]), "annotated_images": annotated,
            "per_class": {dataset.categories.get(cid, str(cid)): per_class.get(cid, 0)
                          for cid in sorted(set(dataset.categories) | set(per_class))}}
        doc["metadata"] = {key: [[v, c] for v, c in counts] for key, counts in metadata_values(dataset).items()}
    return doc


def metadata_values(dataset: FrameSource) -> dict[str, list[tuple[Any, int]]]:
    """Each per-image metadata key -> its values with how many images have each, sorted by value."""
    counts: dict[str, Counter] = {}
    for i in range(len(dataset)):
        for key, value in dataset.image_meta(i).items():
            if isinstance(value, (list, dict)):
                value = str(value)
            counts.setdefault(key, Counter())[value] += 1
    return {k: sorted(c.items(), key=_value_order) for k, c in sorted(counts.items())}


def _value_order(item: tuple[Any, int]) -> tuple[int, float, str]:
    """Numbers first in numeric order, then everything else by its text."""
    value = item[0]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return 0, float(value), ""
    return 1, 0.0, str(value)


def _fmt(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)
