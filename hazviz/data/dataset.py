"""Lazy loading and validation of a dataset in the layout of ``docs/dataset-format.md``.

Opening a :class:`Dataset` validates the structure (intrinsics, colour/depth pairing,
annotations) at once; pixels are read only when frame ``i`` is asked for, because users step
through hundreds of frames. Every problem raises :class:`DatasetError` naming the file.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import cv2
import numpy as np

from hazviz.data.depth_values import raw_depth_metres
from hazviz.safe_io import INCOMPLETE_MARKER, write_text

COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
OTHER_IMAGE_SUFFIXES = (".bmp", ".tif", ".tiff", ".webp", ".gif")  # refused by name, never skipped silently
log = logging.getLogger(__name__)
SAMPLE_DIR = Path(__file__).resolve().parent.parent / "samples" / "hazmat_sample"

# The class table of docs/dataset-format.md: id -> (name, artwork file).
CATEGORIES: dict[int, tuple[str, str]] = {
    1: ("explosive", "division11.svg"),
    2: ("flammable", "class3.svg"),
    3: ("non-flammable-gas", "division22.svg"),
    4: ("inhalation-hazard", "division23.svg"),
    5: ("flammable-solid", "division41.svg"),
    6: ("spontaneously-combustible", "division42.svg"),
    7: ("dangerous-when-wet", "division43.svg"),
    8: ("oxidizer", "division51.svg"),
    9: ("organic-peroxide", "division52.svg"),
    10: ("poison", "division61.svg"),
    11: ("infectious-substance", "class62.svg"),
    12: ("radioactive", "class7a.svg"),
    13: ("corrosive", "class8.svg"),
}
CLASS_NAMES: dict[int, str] = {cid: name for cid, (name, _) in CATEGORIES.items()}


class DatasetError(ValueError):
    """The dataset on disk is invalid. The message names the file and the problem."""


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    K: np.ndarray  # (3, 3) float64
    depth_scale: float  # depth units per metre


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D frame with its ground truth.

    Attributes:
        index: position in the dataset (sorted by stem).
        stem: file stem shared by ``color/`` and ``depth/``.
        rgb: (H, W, 3) uint8, RGB order.
        depth: (H, W) float32 metres; 0 means no measurement.
        K: (3, 3) float64 intrinsics.
        gt_boxes: (M, 4) float64 boxes, ``x0, y0, x1, y1`` in pixels.
        gt_classes: (M,) int64 category ids (1..13 for the hazmat set).
        gt_polygons: M arrays of (P, 2) float64 projected outlines (tips); may be empty per box.
        meta: per-image metadata from the annotations (``angle_deg``, ``distance_m``, ...).
        image_id: the COCO image id, or None without annotations.
        source: the dataset folder it was read from ("" for frames built in memory).
    """

    index: int
    stem: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    gt_boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    gt_classes: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    gt_polygons: tuple[np.ndarray, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)
    image_id: int | None = None
    source: str = ""  # the dataset folder, so caches never mix two datasets with the same stems

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)"""
        return self.rgb.shape[1], self.rgb.shape[0]

    @property
    def key(self) -> str:
        """Identity of the frame's content for caches: dataset, index and stem."""
        return f"{self.source}:{self.index}:{self.stem}"


def read_intrinsics(path: Path, default_depth_scale: float = 1000.0) -> Intrinsics:
    """Read an Open3D ``PinholeCameraIntrinsic`` JSON (column-major matrix) plus ``depth_scale``
    (``default_depth_scale`` when the file has none)."""
    if not path.is_file():
        raise DatasetError(f"{path}: missing intrinsics file (expected Open3D camera_intrinsic.json)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        width, height = int(data["width"]), int(data["height"])
        m = np.asarray(data["intrinsic_matrix"], dtype=np.float64)
        depth_scale = float(data.get("depth_scale", default_depth_scale))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    except KeyError as exc:
        raise DatasetError(f"{path}: missing key {exc.args[0]!r} (needs width, height, intrinsic_matrix)") from None
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: malformed value ({exc})") from None
    if m.shape != (9,):
        raise DatasetError(f"{path}: intrinsic_matrix must hold 9 numbers, got shape {m.shape}")
    K = m.reshape(3, 3).T  # Open3D writes column-major
    # NaN compares False with everything, so "not > 0" rather than "<= 0"
    if (not np.all(np.isfinite(K)) or not math.isfinite(depth_scale) or not (width > 0 and height > 0)
            or not (K[0, 0] > 0 and K[1, 1] > 0 and depth_scale > 0) or K[2, 2] != 1):
        raise DatasetError(f"{path}: implausible intrinsics (width={width}, height={height}, K={K.tolist()}, depth_scale={depth_scale})")
    return Intrinsics(width, height, K, depth_scale)


def jpeg_is_truncated(data: bytes) -> bool:
    """True for JPEG bytes (FF D8 ...) that lack the end-of-image marker FF D9 (some cameras pad after it)."""
    return data[:2] == b"\xff\xd8" and not data[-4096:].rstrip(b"\x00").endswith(b"\xff\xd9")


def read_color_file(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit colour image file (grey and alpha converted)."""
    data = path.read_bytes()
    if jpeg_is_truncated(data):
        # libjpeg decodes a cut file anyway, grey below the cut, with only a warning on stderr
        raise DatasetError(f"{path}: truncated JPEG (no end-of-image marker); the file is incomplete")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        raise DatasetError(f"{path}: cannot decode the colour image (corrupt or not an image)")
    if img.dtype != np.uint8:
        raise DatasetError(f"{path}: colour must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_file(path: Path, depth_scale: float) -> np.ndarray:
    """(H, W) float32 metres of a single-channel 16-bit depth PNG holding ``depth_scale`` units per
    metre; 0 where it holds no measurement (0, or the 65535 marker: :mod:`hazviz.data.depth_values`)."""
    data = path.read_bytes()
    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if raw is None:
        raise DatasetError(f"{path}: cannot decode the depth PNG (corrupt or not an image)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(f"{path}: depth must be a single-channel uint16 PNG, got {raw.dtype} with shape {raw.shape}")
    return raw_depth_metres(raw, depth_scale)


def write_intrinsics(path: Path, width: int, height: int, K: np.ndarray, depth_scale: float = 1000.0) -> None:
    """Write ``camera_intrinsic.json`` in the Open3D layout (column-major)."""
    data = {"width": int(width), "height": int(height),
            "intrinsic_matrix": [float(v) for v in np.asarray(K, np.float64).T.reshape(-1)],
            "depth_scale": float(depth_scale)}
    write_text(path, json.dumps(data, indent=2) + "\n")


def _clip_box(ann: dict[str, Any], bbox: np.ndarray, size: tuple[int, int], path: Path) -> bool:
    """Clip ``ann["bbox"]`` to the ``(width, height)`` image in memory (the file is never
    rewritten); a box wholly outside is refused. Returns True when the box was clipped."""
    w, h = size
    x0, y0, x1, y1 = bbox[0], bbox[1], bbox[0] + bbox[2], bbox[1] + bbox[3]
    cx0, cy0, cx1, cy1 = max(x0, 0.0), max(y0, 0.0), min(x1, float(w)), min(y1, float(h))
    if cx1 <= cx0 or cy1 <= cy0:
        raise DatasetError(f"{path}: annotation id {ann.get('id')} bbox {ann['bbox']!r} lies outside the {w}x{h} image")
    if (cx0, cy0, cx1, cy1) == (x0, y0, x1, y1):
        return False
    ann["bbox"] = [cx0, cy0, cx1 - cx0, cy1 - cy0]
    ann["area"] = (cx1 - cx0) * (cy1 - cy0)
    return True


class GroundTruth:
    """COCO ground truth keyed by frame stem: what a frame source needs to attach boxes to frames.

    ``frame_of_file_name`` maps an image record's ``file_name`` to the stem of the frame it
    names, or None when it names no frame of the source (an error naming the record).
    """

    def __init__(self, coco: dict[str, Any] | None = None, categories: dict[int, str] | None = None,
                 records: dict[str, tuple[int, dict[str, Any], list[dict[str, Any]]]] | None = None):
        self.coco = coco
        self.categories: dict[int, str] = dict(CLASS_NAMES if categories is None else categories)
        self._records = records or {}

    @classmethod
    def read(cls, path: Path, frame_of_file_name: Callable[[str], str | None],
             size: tuple[int, int] | None = None, required: bool = False) -> GroundTruth:
        """Parse and validate ``path``; an empty GroundTruth when the file does not exist, an error
        when it is ``required`` (the user named it).

        With the frames' ``(width, height)``, boxes reaching past the border are clipped to it
        (with one warning) and boxes wholly outside it are refused.
        """
        if required and not path.is_file():
            raise DatasetError(f"{path}: no such annotations file")
        if not path.exists():
            return cls()
        try:
            coco = json.loads(path.read_text(encoding="utf-8"))
            images, annotations = coco["images"], coco.get("annotations", [])
            if not isinstance(images, list) or not isinstance(annotations, list):
                raise TypeError
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{path}: not valid JSON ({exc})") from None
        except (KeyError, TypeError, AttributeError):
            raise DatasetError(f"{path}: not a COCO detection file (needs an images list)") from None
        record = "categories"
        categories = dict(CLASS_NAMES)
        records: dict[str, tuple[int, dict[str, Any], list[dict[str, Any]]]] = {}
        try:
            if coco.get("categories"):
                categories = {int(c["id"]): str(c["name"]) for c in coco["categories"]}
            by_id: dict[int, str] = {}
            for img in images:
                record = f"image {img.get('id')!r}" if isinstance(img, dict) else f"image record {img!r}"
                rel = str(img["file_name"])
                stem = frame_of_file_name(rel)
                if stem is None:
                    raise DatasetError(f"{path}: image id {img.get('id')} points at {rel!r}, which is not a colour frame of {path.parent}")
                if int(img["id"]) in by_id:
                    raise DatasetError(f"{path}: image id {img['id']} appears twice")
                by_id[int(img["id"])] = stem
                records[stem] = (int(img["id"]), img, [])
                if "intrinsic_matrix" in img:  # a frame taken by another camera than the source's
                    m = np.asarray(img["intrinsic_matrix"], np.float64)
                    K = m.reshape(3, 3).T if m.shape == (9,) else None
                    if K is None or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1:
                        raise DatasetError(f"{path}: image id {img.get('id')} has an implausible intrinsic_matrix "
                                           f"{img['intrinsic_matrix']!r} (9 numbers, column-major)")
            seen_ids: set[Any] = set()
            clipped: list[Any] = []
            for ann in annotations:
                record = f"annotation {ann.get('id')!r}" if isinstance(ann, dict) else f"annotation record {ann!r}"
                if ann.get("id") is not None:
                    if ann["id"] in seen_ids:
                        raise DatasetError(f"{path}: annotation id {ann['id']} appears twice")
                    seen_ids.add(ann["id"])
                image_id = int(ann.get("image_id", -1))
                if image_id not in by_id:
                    raise DatasetError(f"{path}: annotation id {ann.get('id')} points at image id {image_id}, which is not in images")
                cid = int(ann.get("category_id", -1))
                if cid not in categories:
                    raise DatasetError(f"{path}: annotation id {ann.get('id')} has unknown category_id {cid}")
                bbox = np.asarray(ann["bbox"], np.float64)
                if bbox.shape != (4,) or not np.all(np.isfinite(bbox)) or np.any(bbox[2:] < 0):
                    raise DatasetError(f"{path}: annotation id {ann.get('id')} has a malformed bbox {ann['bbox']!r} (needs [x, y, w, h])")
                if bbox[2] <= 0 or bbox[3] <= 0:
                    raise DatasetError(f"{path}: annotation id {ann.get('id')} has a zero-area bbox {ann['bbox']!r}")
                if size is not None and _clip_box(ann, bbox, size, path):
                    clipped.append(ann.get("id"))
                seg = ann.get("segmentation")
                if isinstance(seg, list) and seg and np.asarray(seg[0], np.float64).size % 2:
                    raise DatasetError(f"{path}: annotation id {ann.get('id')} has a segmentation with an odd number of coordinates")
                records[by_id[image_id]][2].append(ann)
            if clipped:
                many = len(clipped) > 1
                log.warning("%s: %d box%s outside the %dx%d image (annotation id %s%s); clipped to it", path,
                            len(clipped), "es reach" if many else " reaches", size[0], size[1],
                            clipped[0], " ..." if many else "")
        except KeyError as exc:
            raise DatasetError(f"{path}: {record} lacks the key {exc.args[0]!r}") from None
        except (TypeError, ValueError, AttributeError) as exc:
            raise DatasetError(f"{path}: {record} is malformed ({exc})") from None
        return cls(coco, categories, records)

    def image_meta(self, stem: str) -> dict[str, Any]:
        """The image record's extra keys (metadata) of the frame ``stem``; {} without a record."""
        entry = self._records.get(stem)
        if entry is None:
            return {}
        return {k: v for k, v in entry[1].items() if k not in ("id", "file_name", "width", "height", "intrinsic_matrix")}

    def intrinsics_of(self, stem: str, default: np.ndarray) -> np.ndarray:
        """(3, 3) intrinsics of the frame ``stem``: its image record's ``intrinsic_matrix`` when it
        has one (a frame of another camera), else ``default`` (the source's)."""
        entry = self._records.get(stem)
        if entry is None or "intrinsic_matrix" not in entry[1]:
            return np.array(default, np.float64)
        return np.asarray(entry[1]["intrinsic_matrix"], np.float64).reshape(3, 3).T.copy()

    def image_id(self, stem: str) -> int | None:
        entry = self._records.get(stem)
        return entry[0] if entry else None

    def frame(self, index: int, stem: str, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, source: str) -> Frame:
        """The :class:`Frame` of these pixels with the ground truth of ``stem`` attached."""
        boxes, classes, polys = np.zeros((0, 4)), np.zeros((0,), np.int64), []
        entry = self._records.get(stem)
        if entry is not None:
            anns = entry[2]
            if anns:
                xywh = np.array([a["bbox"] for a in anns], np.float64).reshape(-1, 4)
                boxes = np.concatenate([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], axis=1)
                classes = np.array([a["category_id"] for a in anns], np.int64)
            for a in anns:
                seg = a.get("segmentation")
                polys.append(np.asarray(seg[0], np.float64).reshape(-1, 2) if isinstance(seg, list) and seg else np.zeros((0, 2)))
        return Frame(index=index, stem=stem, rgb=rgb, depth=depth, K=self.intrinsics_of(stem, K), gt_boxes=boxes,
                     gt_classes=classes, gt_polygons=tuple(polys), meta=self.image_meta(stem),
                     image_id=self.image_id(stem), source=source)


class Dataset:
    """A dataset folder, validated on open and loaded lazily per frame.

    ``dataset[i]`` returns a :class:`Frame`; ``len(dataset)`` is the frame count. Ground truth is
    ``annotations.json`` in the folder, or the COCO file ``annotations`` names.
    """

    def __init__(self, root: str | Path | None = None, annotations: str | Path | None = None):
        self.root = Path(root) if root is not None else SAMPLE_DIR
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: dataset folder does not exist")
        self._resolved_root = str(self.root.resolve())  # every frame's source
        if (self.root / INCOMPLETE_MARKER).exists():
            raise DatasetError(f"{self.root}: incomplete dataset (its writer was interrupted; "
                               f"{INCOMPLETE_MARKER} is still there): write it again")
        self.intrinsics = read_intrinsics(self.root / "camera_intrinsic.json")
        self.stems, self._color_paths = self._pair_frames()
        ann_path = Path(annotations) if annotations is not None else self.root / "annotations.json"
        self.ground_truth = GroundTruth.read(ann_path, self._frame_of_file_name,
                                             (self.intrinsics.width, self.intrinsics.height),
                                             required=annotations is not None)
        self.coco = self.ground_truth.coco
        self.categories = self.ground_truth.categories

    def _frame_of_file_name(self, rel: str) -> str | None:
        stem = Path(rel).stem
        return stem if stem in self._color_paths and (self.root / rel).is_file() else None

    def _pair_frames(self) -> tuple[list[str], dict[str, Path]]:
        color_dir, depth_dir = self.root / "color", self.root / "depth"
        for d in (color_dir, depth_dir):
            if not d.is_dir():
                raise DatasetError(f"{d}: missing folder (a dataset needs color/ and depth/)")
        colors: dict[str, Path] = {}
        for p in sorted(color_dir.iterdir()):
            if p.suffix.lower() in OTHER_IMAGE_SUFFIXES:
                raise DatasetError(f"{p}: colour frames must be .png or .jpg (convert this {p.suffix} file)")
            if p.suffix.lower() in COLOR_SUFFIXES:
                if p.stem in colors:
                    raise DatasetError(f"{p}: two colour files share the stem {p.stem!r} ({colors[p.stem].name})")
                colors[p.stem] = p
        if not colors:
            raise DatasetError(f"{color_dir}: no colour frames (.png/.jpg)")
        missing = [p for s, p in colors.items() if not (depth_dir / f"{s}.png").is_file()]
        if missing:
            more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
            raise DatasetError(f"{missing[0]}: colour frame has no depth {depth_dir / (missing[0].stem + '.png')}{more}")
        orphans = sorted(p for p in depth_dir.glob("*.png") if p.stem not in colors)
        if orphans:
            more = f" and {len(orphans) - 1} more" if len(orphans) > 1 else ""
            raise DatasetError(f"{orphans[0]}: depth frame has no colour frame in {color_dir}{more}")
        stems = sorted(colors)
        return stems, colors

    def __len__(self) -> int:
        return len(self.stems)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def color_path(self, i: int) -> Path:
        return self._color_paths[self.stems[i]]

    def depth_path(self, i: int) -> Path:
        return self.root / "depth" / f"{self.stems[i]}.png"

    def image_meta(self, i: int) -> dict[str, Any]:
        """The COCO image record's extra keys (metadata), without reading pixels."""
        return self.ground_truth.image_meta(self.stems[i])

    def image_id(self, i: int) -> int | None:
        return self.ground_truth.image_id(self.stems[i])

    def describe(self) -> list[str]:
        """What ``hazviz info`` says about this source before the depth statistics."""
        intr, K = self.intrinsics, self.intrinsics.K
        return [f"dataset     {self.root}",
                f"frames      {len(self)} ({self.stems[0]} .. {self.stems[-1]})",
                f"image       {intr.width} x {intr.height}",
                f"intrinsics  fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}"
                f"  depth_scale={intr.depth_scale:g} units/m"]

    @property
    def name(self) -> str:
        """A short name for recordings and messages."""
        return self.root.name

    def close(self) -> None:
        """Nothing to release: every frame opens and closes its own files."""

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range: {self.root} has {len(self)} frames")
        i %= len(self)
        stem = self.stems[i]
        rgb = self._read_color(self.color_path(i))
        depth = self._read_depth(self.depth_path(i), rgb.shape[:2])
        return self.ground_truth.frame(i, stem, rgb, depth, self.intrinsics.K, self._resolved_root)

    def _read_color(self, path: Path) -> np.ndarray:
        img = read_color_file(path)
        w, h = self.intrinsics.width, self.intrinsics.height
        if img.shape[:2] != (h, w):
            raise DatasetError(f"{path}: colour is {img.shape[1]}x{img.shape[0]}, but camera_intrinsic.json says {w}x{h}")
        return img

    def _read_depth(self, path: Path, shape: tuple[int, int]) -> np.ndarray:
        depth = read_depth_file(path, self.intrinsics.depth_scale)
        if depth.shape != shape:
            raise DatasetError(f"{path}: depth is {depth.shape[1]}x{depth.shape[0]}, but its colour frame is {shape[1]}x{shape[0]}")
        return depth
