"""The types every frame source produces and every stage reads.

:class:`Frame` (pixels, intrinsics and ground truth of one RGB-D frame), :class:`Intrinsics`,
the hazmat class table (:data:`CATEGORIES`) and :class:`GroundTruth`, the COCO ground truth
keyed by frame stem that a source attaches to its frames. Every problem in a COCO file raises
:class:`~hazviz.errors.DatasetError` naming the file and the record.
"""

from __future__ import annotations

import contextlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from hazviz.errors import DatasetError
from hazviz.safe_io import read_text_limited

log = logging.getLogger(__name__)

MAX_ANNOTATIONS_BYTES = 1 << 29  # 512 MB of COCO JSON: millions of boxes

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
    def gravity(self) -> np.ndarray | None:
        """(3,) gravity in the camera frame when the frame's source measured it (an IMU; a synthetic
        frame's ``gravity`` record), else None."""
        g = self.meta.get("gravity") if self.meta else None
        if g is None:
            return None
        g = np.asarray(g, np.float64).reshape(-1)
        return g if g.shape == (3,) and np.all(np.isfinite(g)) and np.linalg.norm(g) > 0 else None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), as OpenCV and PIL give image sizes; the arrays are (H, W): ``rgb.shape[:2]``
        is (height, width)."""
        return self.rgb.shape[1], self.rgb.shape[0]

    @property
    def width(self) -> int:
        """Image width in pixels: ``rgb.shape[1]``."""
        return self.rgb.shape[1]

    @property
    def height(self) -> int:
        """Image height in pixels: ``rgb.shape[0]``."""
        return self.rgb.shape[0]

    def __repr__(self) -> str:
        """``Frame(3, '000003', 1280×720, 13 signs)``."""
        where = f", from {Path(self.source).name!r}" if self.source else ""
        signs = len(self.gt_classes)
        return f"Frame({self.index}, {self.stem!r}, {self.width}×{self.height}, {signs} sign{'' if signs == 1 else 's'}{where})"

    @property
    def key(self) -> str:
        """Identity of the frame's content for caches: dataset, index and stem."""
        return f"{self.source}:{self.index}:{self.stem}"


Records = dict[str, tuple[int, dict[str, Any], list[dict[str, Any]]]]
"""Frame stem -> (COCO image id, its image record, its annotation records)."""


@contextlib.contextmanager
def _naming(path: Path, record: str) -> Iterator[None]:
    """A key missing from or a malformed value in ``record`` of the COCO file ``path``, as a
    DatasetError naming both; a DatasetError raised inside passes as it is."""
    try:
        yield
    except DatasetError:
        raise
    except KeyError as exc:
        raise DatasetError(f"{path}: {record} lacks the key {exc.args[0]!r}") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise DatasetError(f"{path}: {record} is malformed ({exc})") from None


def _load_coco(path: Path) -> tuple[dict[str, Any], list[Any], list[Any]]:
    """The COCO dict of ``path`` with its ``images`` and ``annotations`` lists (unchecked records)."""
    try:
        coco = json.loads(read_text_limited(path, MAX_ANNOTATIONS_BYTES, "annotations file"))
        images, annotations = coco["images"], coco.get("annotations", [])
        if not isinstance(images, list) or not isinstance(annotations, list):
            raise TypeError
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not UTF-8 text, so not a COCO JSON file") from None
    except (KeyError, TypeError, AttributeError):
        raise DatasetError(f"{path}: not a COCO detection file (needs an images list)") from None
    return coco, images, annotations


def _image_records(path: Path, images: list[Any], frame_of_file_name: Callable[[str], str | None],
                   source: Path | None = None, named: bool = False) -> tuple[dict[int, str], Records]:
    """(image id -> frame stem, the records of each stem with no annotations yet), every image
    record checked: it names a frame of ``source`` (default: the file's folder), its id is unique,
    its own intrinsics are plausible. ``named``: the user named the file (it may be another dataset's)."""
    source = path.parent if source is None else source
    by_id: dict[int, str] = {}
    records: Records = {}
    for img in images:
        with _naming(path, f"image {img.get('id')!r}" if isinstance(img, dict) else f"image record {img!r}"):
            rel = str(img["file_name"])
            stem = frame_of_file_name(rel)
            if stem is None:
                hint = "; are these the annotations of another dataset?" if named else ""
                raise DatasetError(f"{path}: image id {img.get('id')} points at {rel!r}, which is not a colour frame "
                                   f"of {source}{hint}")
            if int(img["id"]) in by_id:
                raise DatasetError(f"{path}: image id {img['id']} appears twice")
            by_id[int(img["id"])] = stem
            records[stem] = (int(img["id"]), img, [])
            if "intrinsic_matrix" in img:  # a frame taken by another camera than the source's
                _check_image_intrinsics(path, img)
    return by_id, records


def _check_image_intrinsics(path: Path, img: dict[str, Any]) -> None:
    m = np.asarray(img["intrinsic_matrix"], np.float64)
    K = m.reshape(3, 3).T if m.shape == (9,) else None
    if K is None or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1:
        raise DatasetError(f"{path}: image id {img.get('id')} has an implausible intrinsic_matrix "
                           f"{img['intrinsic_matrix']!r} (9 numbers, column-major)")


def _attach_annotations(path: Path, annotations: list[Any], by_id: dict[int, str], categories: dict[int, str],
                        records: Records, size: tuple[int, int] | None) -> list[Any]:
    """Check every annotation record and add it to its image's entry in ``records``; with the
    frames' ``size``, clip boxes to it. Returns the ids of the clipped ones."""
    seen_ids: set[Any] = set()
    clipped: list[Any] = []
    for ann in annotations:
        with _naming(path, f"annotation {ann.get('id')!r}" if isinstance(ann, dict) else f"annotation record {ann!r}"):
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
            bbox = _checked_bbox(path, ann)
            if size is not None and _clip_box(ann, bbox, size, path):
                clipped.append(ann.get("id"))
            seg = ann.get("segmentation")
            if isinstance(seg, list) and seg and np.asarray(seg[0], np.float64).size % 2:
                raise DatasetError(f"{path}: annotation id {ann.get('id')} has a segmentation with an odd number of coordinates")
            records[by_id[image_id]][2].append(ann)
    return clipped


def _checked_bbox(path: Path, ann: dict[str, Any]) -> np.ndarray:
    """(4,) float64 ``x, y, w, h`` of an annotation: finite, with a positive width and height."""
    bbox = np.asarray(ann["bbox"], np.float64)
    if bbox.shape != (4,) or not np.all(np.isfinite(bbox)) or np.any(bbox[2:] < 0):
        raise DatasetError(f"{path}: annotation id {ann.get('id')} has a malformed bbox {ann['bbox']!r} (needs [x, y, w, h])")
    if bbox[2] <= 0 or bbox[3] <= 0:
        raise DatasetError(f"{path}: annotation id {ann.get('id')} has a zero-area bbox {ann['bbox']!r}")
    return bbox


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
                 records: Records | None = None):
        self.coco = coco
        self.categories: dict[int, str] = dict(CLASS_NAMES if categories is None else categories)
        self._records = records or {}

    @classmethod
    def read(cls, path: Path, frame_of_file_name: Callable[[str], str | None],
             size: tuple[int, int] | None = None, required: bool = False, source: Path | None = None) -> GroundTruth:
        """Parse and validate ``path``, the ground truth of the frame source ``source`` (named in its
        errors; default the file's folder); an empty GroundTruth when the file does not exist, an
        error when it is ``required`` (the user named it).

        With the frames' ``(width, height)``, boxes reaching past the border are clipped to it
        (with one warning) and boxes wholly outside it are refused.
        """
        if required and not path.is_file():
            raise DatasetError(f"{path}: no such annotations file")
        if not path.exists():
            return cls()
        coco, images, annotations = _load_coco(path)
        with _naming(path, "categories"):
            categories = ({int(c["id"]): str(c["name"]) for c in coco["categories"]} if coco.get("categories")
                          else dict(CLASS_NAMES))
        by_id, records = _image_records(path, images, frame_of_file_name, source, named=required)
        clipped = _attach_annotations(path, annotations, by_id, categories, records, size)
        if clipped:
            many = len(clipped) > 1
            log.warning("%s: %d box%s outside the %dx%d image (annotation id %s%s); clipped to it", path,
                        len(clipped), "es reach" if many else " reaches", size[0], size[1],
                        clipped[0], " ..." if many else "")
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

    def record(self, stem: str) -> tuple[int, dict[str, Any], list[dict[str, Any]]] | None:
        """(image id, image record, annotation records) of the frame ``stem``; None without a record."""
        return self._records.get(stem)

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
