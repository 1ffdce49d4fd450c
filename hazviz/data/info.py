"""``hazviz info [DATASET]``: validate a dataset and print what it holds.

Opening the dataset checks its structure (intrinsics, colour/depth pairing, annotations). Then
every PNG header is read (size, bit depth: cheap, so a wrong frame deep in a long sequence is
still found), and a sample of frames is decoded in full for the depth statistics.
"""

from __future__ import annotations

import argparse
import struct
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from hazviz.data.dataset import SAMPLE_DIR, Dataset, DatasetError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", nargs="?", default=None,
                        help=f"dataset folder (default: the bundled sample, {SAMPLE_DIR})")
    parser.add_argument("--sample", type=int, default=24, metavar="N",
                        help="frames decoded for the depth statistics, evenly spread (default 24; 0 = all)")


def main(args: argparse.Namespace) -> int:
    root = Path(args.dataset) if args.dataset else SAMPLE_DIR
    if args.dataset is None and not root.is_dir():
        raise DatasetError(f"{root}: the bundled sample dataset is not there yet; pass a dataset folder: hazviz info DATASET")
    if args.sample < 0:
        raise DatasetError(f"--sample {args.sample}: must be 0 (all frames) or more")
    print(describe(Dataset(root), args.sample))
    return 0


def png_header(path: Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk; DatasetError when it is no PNG."""
    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if len(head) < 33 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise DatasetError(f"{path}: not a PNG file (corrupt or another format)")
    width, height, bit_depth, color_type = struct.unpack(">IIBB", head[16:26])
    return width, height, bit_depth, color_type


def check_headers(dataset: Dataset) -> None:
    """Check every depth PNG (and colour PNG) header against the intrinsics, without decoding pixels."""
    w, h = dataset.intrinsics.width, dataset.intrinsics.height
    for i in range(len(dataset)):
        dw, dh, bits, ctype = png_header(dataset.depth_path(i))
        if bits != 16 or ctype != 0:
            raise DatasetError(f"{dataset.depth_path(i)}: depth must be a single-channel uint16 PNG, "
                               f"got {bits}-bit colour type {ctype}")
        color = dataset.color_path(i)
        if color.suffix.lower() == ".png":
            cw, ch, cbits, _ = png_header(color)
            if cbits != 8:
                raise DatasetError(f"{color}: colour must be 8-bit, got {cbits}-bit")
            if (cw, ch) != (w, h):
                raise DatasetError(f"{color}: colour is {cw}x{ch}, but camera_intrinsic.json says {w}x{h}")
        if (dw, dh) != (w, h):
            raise DatasetError(f"{dataset.depth_path(i)}: depth is {dw}x{dh}, but its colour frame is {w}x{h}")


def sample_indices(n: int, sample: int) -> list[int]:
    """``sample`` frame indices spread evenly over ``n`` frames (all when sample is 0 or >= n)."""
    if sample == 0 or sample >= n:
        return list(range(n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, sample)})


def depth_statistics(dataset: Dataset, indices: list[int]) -> dict[str, float]:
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


def describe(dataset: Dataset, sample: int = 24) -> str:
    """The validated summary ``hazviz info`` prints."""
    check_headers(dataset)
    intr = dataset.intrinsics
    K = intr.K
    lines = [f"dataset     {dataset.root}",
             f"frames      {len(dataset)} ({dataset.stems[0]} .. {dataset.stems[-1]})",
             f"image       {intr.width} x {intr.height}",
             f"intrinsics  fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}"
             f"  depth_scale={intr.depth_scale:g} units/m"]
    stats = depth_statistics(dataset, sample_indices(len(dataset), sample))
    scope = "all frames" if stats["frames"] == len(dataset) else f"{stats['frames']} sampled frames"
    if "median" in stats:
        lines.append(f"depth       over {scope}: {stats['valid']:.1%} of pixels valid, "
                     f"min {stats['min']:.3f} m, median {stats['median']:.3f} m, max {stats['max']:.3f} m")
    else:
        lines.append(f"depth       over {scope}: no valid depth at all")
    if dataset.coco is None:
        lines.append("annotations none (no annotations.json)")
        return "\n".join(lines)
    annotations = dataset.coco.get("annotations", [])
    per_class = Counter(int(a["category_id"]) for a in annotations)
    annotated = len({int(a["image_id"]) for a in annotations})
    lines.append(f"annotations {len(annotations)} boxes on {annotated} of {len(dataset.coco['images'])} images")
    width = max((len(name) for name in dataset.categories.values()), default=4)
    for cid in sorted(set(dataset.categories) | set(per_class)):
        lines.append(f"  {cid:>3}  {dataset.categories.get(cid, '?'):<{width}}  {per_class.get(cid, 0)}")
    meta = metadata_values(dataset)
    if meta:
        lines.append("metadata")
        for key, counts in meta.items():
            lines.append(f"  {key}: " + ", ".join(f"{_fmt(v)} ({c})" for v, c in counts))
    return "\n".join(lines)


def metadata_values(dataset: Dataset) -> dict[str, list[tuple[Any, int]]]:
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
