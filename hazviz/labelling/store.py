"""The labels of every frame of a source and the COCO file they live in.

:class:`LabelStore` holds, per frame, whether it was labelled (seen and settled: a frame that was
labelled and holds no sign is ground truth too) and its labels. Every change is written at once
through :func:`hazviz.safe_io.write_bytes` (a temp file renamed over the target), so a crash or a
kill leaves the previous complete file. The file is the dataset format's COCO ground truth:

- ``images``: one record per labelled frame (``id``, ``file_name``, ``width``, ``height``,
  ``"labelled": true``); a frame not labelled yet has no record, so ``hazviz eval`` scores only
  the labelled frames and never counts an unseen frame's signs as false positives;
- ``annotations``: per sign ``bbox`` (the box of its outline, clipped to the image; what the
  evaluator scores) and ``segmentation`` (the outline: a placard's four tips, clockwise from the
  top), ``area``, ``iscrowd`` 0; ids are ``image_id * 1000 + k``, so a change rewrites one frame's
  part of the text only;
- ``categories``: the 13 classes of :data:`~hazviz.data.frame.CATEGORIES`.

A file that exists is loaded, keys hazviz does not know (image metadata such as ``angle_deg``,
an exporter's ``attributes``) are kept as they were, and it is never overwritten behind the
user's back: when it changed on disk since it was loaded or last written, :meth:`LabelStore.save`
raises :class:`FileChanged` and writes nothing until the user chooses.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hazviz.data.frame import CATEGORIES
from hazviz.errors import DatasetError, OutputError
from hazviz.geometry.homography import polygon_area
from hazviz.labelling.outline import box_outline, coco_bbox
from hazviz.safe_io import write_bytes

ANNOTATION_STRIDE = 1000
"""Annotation ids are ``image_id * ANNOTATION_STRIDE + k``: at most 999 signs per frame."""

# How a label was made: from a proposal, drawn in a rectified view, drawn in the camera image,
# read from the file with its outline, or read from the file as a bare box (written back without
# a segmentation, as it came).
ORIGINS = ("proposal", "view", "camera", "file", "file-bbox")

_KNOWN_ANNOTATION_KEYS = frozenset({"id", "image_id", "category_id", "bbox", "area", "segmentation", "iscrowd"})
_KNOWN_IMAGE_KEYS = frozenset({"id", "file_name", "width", "height", "labelled"})


@dataclass(frozen=True, eq=False)
class Label:
    """One sign.

    Attributes:
        category: the class id (1..13).
        outline: (P, 2) float64 camera pixels; a placard's four tips (top, right, bottom, left).
        origin: how it was made, one of :data:`ORIGINS`.
        extra: the other keys of the COCO record it was read from, written back unchanged.
    """

    category: int
    outline: np.ndarray
    origin: str = "view"
    extra: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class FrameLabels:
    """A frame's ground truth as the user left it.

    Attributes:
        labelled: the user settled this frame (its labels, possibly none, are its ground truth).
        labels: its signs.
        record: the other keys of its COCO image record (metadata), written back unchanged.
    """

    labelled: bool = False
    labels: tuple[Label, ...] = ()
    record: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class FrameSlot:
    """Where a frame goes in the COCO file: its stem, ``file_name`` and image id."""

    stem: str
    file_name: str
    image_id: int


class FileChanged(OutputError):
    """The annotation file changed on disk since the store read or wrote it."""


def _disk_state(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_mtime_ns, st.st_size


def _rounded(values: np.ndarray | Sequence[float]) -> list[float]:
    return [round(float(v), 2) for v in np.asarray(values, np.float64).reshape(-1)]


class LabelStore:
    """The labels of every frame, and the COCO file at ``path`` they are written to.

    Args:
        path: the annotation file (read when it exists; written on every change).
        slots: one per frame, in the source's frame order.
        size: (width, height) of every frame, for ``width``/``height`` and the clipped ``bbox``.
        frames: the frames' labels (default: none labelled).
        info: the file's ``info`` block, written back unchanged.
    """

    def __init__(self, path: str | Path, slots: Sequence[FrameSlot], size: tuple[int, int], *,
                 frames: Sequence[FrameLabels] | None = None, info: Mapping[str, Any] | None = None):
        self.path = Path(path)
        self.slots = list(slots)
        self.size = (int(size[0]), int(size[1]))
        self.frames: list[FrameLabels] = list(frames) if frames is not None else [FrameLabels() for _ in self.slots]
        if len(self.frames) != len(self.slots):
            raise ValueError(f"{len(self.frames)} frame labels for {len(self.slots)} frames")
        self.info = dict(info) if info else {"description": "hazmat signs labelled with hazviz annotate"}
        self._parts: list[tuple[bytes, bytes] | None] = [None] * len(self.slots)
        self._head = json.dumps({"info": self.info, "categories": [
            {"id": cid, "name": name, "supercategory": "hazmat"} for cid, (name, _) in CATEGORIES.items()]})[:-1].encode()
        self._on_disk = _disk_state(self.path)
        self.saves = 0

    # ---- reading -------------------------------------------------------------------------------
    @classmethod
    def for_source(cls, source: Any, path: str | Path) -> LabelStore:
        """The store of ``source``'s frames at ``path``: loaded from it when it exists (through the
        same reader and checks as every command's ground truth), else empty.

        Raises DatasetError naming the file when it cannot be read, names frames the source does
        not have, or uses another class table than the dataset format's.
        """
        path = Path(path)
        size = (source.intrinsics.width, source.intrinsics.height)
        file_names = [source.image_file_name(i) for i in range(len(source))]
        if not path.exists():
            return cls(path, [FrameSlot(s, f, i + 1) for i, (s, f) in enumerate(zip(source.stems, file_names))], size)
        gt = source.read_ground_truth(path)  # read again: the source's own copy may be older
        wanted = {cid: name for cid, (name, _) in CATEGORIES.items()}
        if gt.categories != wanted:
            odd = sorted(set(gt.categories.items()) ^ set(wanted.items()))[:3]
            raise DatasetError(f"{path}: its categories differ from the dataset format's 13 hazmat classes (e.g. "
                               f"{odd}); convert it with hazviz annotate SOURCE --import {path}")
        coco = gt.coco or {}
        taken = {gt.image_id(s) for s in source.stems} - {None}
        next_id = max(taken | {len(source)}) + 1
        slots, frames = [], []
        for i, stem in enumerate(source.stems):
            entry = gt.record(stem)
            if entry is None:
                image_id = i + 1 if i + 1 not in taken else next_id
                next_id += image_id == next_id
                taken.add(image_id)
                slots.append(FrameSlot(stem, file_names[i], image_id))
                frames.append(FrameLabels())
                continue
            image_id, img, anns = entry
            slots.append(FrameSlot(stem, str(img["file_name"]), image_id))
            labels = tuple(label_of_record(a) for a in anns)
            labelled = bool(img.get("labelled", True)) or bool(labels)
            frames.append(FrameLabels(labelled, labels, {k: v for k, v in img.items() if k not in _KNOWN_IMAGE_KEYS}))
        return cls(path, slots, size, frames=frames, info=coco.get("info"))

    # ---- changing ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> FrameLabels:
        return self.frames[index]

    @property
    def labelled(self) -> int:
        """How many frames are labelled."""
        return sum(f.labelled for f in self.frames)

    def set(self, index: int, labels: FrameLabels, *, save: bool = True) -> None:
        """Replace frame ``index``'s labels (a frame holding labels is labelled) and write the file."""
        if labels.labels and not labels.labelled:
            labels = replace(labels, labelled=True)
        if len(labels.labels) >= ANNOTATION_STRIDE:
            raise OutputError(f"frame {self.slots[index].stem}: at most {ANNOTATION_STRIDE - 1} signs per frame")
        self.frames[index] = labels
        self._parts[index] = None
        if save:
            self.save()

    # ---- writing -------------------------------------------------------------------------------
    def _part(self, index: int) -> tuple[bytes, bytes] | None:
        """Frame ``index``'s image record and its annotation records as encoded JSON (cached, so a
        change encodes one frame); None when it is not labelled."""
        frame = self.frames[index]
        if not frame.labelled:
            return None
        cached = self._parts[index]
        if cached is not None:
            return cached
        slot = self.slots[index]
        image = {**frame.record, "id": slot.image_id, "file_name": slot.file_name, "width": self.size[0],
                 "height": self.size[1], "labelled": True}
        anns = []
        for k, label in enumerate(frame.labels):
            bbox = coco_bbox(label.outline, self.size)
            if bbox is None:  # wholly outside the image: the session never makes one, a file may
                continue
            # the sign's own area (the outline's), as the dataset format has it; a bare box's area
            area = bbox[2] * bbox[3] if label.origin == "file-bbox" else polygon_area(label.outline)
            rec = {**label.extra, "id": slot.image_id * ANNOTATION_STRIDE + k + 1, "image_id": slot.image_id,
                   "category_id": int(label.category), "bbox": _rounded(bbox), "area": round(float(area), 2),
                   "iscrowd": 0}
            if label.origin != "file-bbox":
                rec["segmentation"] = [_rounded(label.outline)]
            anns.append(json.dumps(rec))
        part = (json.dumps(image).encode("utf-8"), ",\n".join(anns).encode("utf-8"))
        self._parts[index] = part
        return part

    def encoded(self) -> bytes:
        """The whole COCO file, UTF-8."""
        parts = [p for p in (self._part(i) for i in range(len(self.frames))) if p is not None]
        return b"".join([self._head, b', "images": [\n', b",\n".join(p[0] for p in parts), b'\n], "annotations": [\n',
                         b",\n".join(p[1] for p in parts if p[1]), b"\n]}\n"])

    def text(self) -> str:
        """The whole COCO file."""
        return self.encoded().decode("utf-8")

    def to_coco(self) -> dict[str, Any]:
        return json.loads(self.text())

    def changed_on_disk(self) -> bool:
        """True when the file is not what this store read or last wrote."""
        return _disk_state(self.path) != self._on_disk

    def save(self, *, overwrite: bool = False) -> Path:
        """Write the file atomically; :class:`FileChanged` when it changed on disk since it was read
        or written, unless ``overwrite`` (the user chose to replace it)."""
        if not overwrite and self.changed_on_disk():
            raise FileChanged(f"{self.path}: changed on disk since hazviz read it; nothing written "
                              f"(overwrite it with these labels, or reload it)")
        write_bytes(self.path, self.encoded())
        self._on_disk = _disk_state(self.path)
        self.saves += 1
        return self.path


def label_of_record(ann: Mapping[str, Any]) -> Label:
    """A :class:`Label` from a checked COCO annotation record."""
    seg = ann.get("segmentation")
    extra = {k: v for k, v in ann.items() if k not in _KNOWN_ANNOTATION_KEYS}
    if isinstance(seg, list) and seg and len(seg[0]) >= 6:
        return Label(int(ann["category_id"]), np.asarray(seg[0], np.float64).reshape(-1, 2), "file", extra)
    x, y, w, h = (float(v) for v in ann["bbox"])
    return Label(int(ann["category_id"]), box_outline(np.array([x, y, x + w, y + h])), "file-bbox", extra)
