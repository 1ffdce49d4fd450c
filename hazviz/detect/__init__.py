"""CNN detection: the Detector protocol, the onnxruntime implementation, back-projection and merge."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol, Sequence

import numpy as np


@dataclass(frozen=True, eq=False)
class Detections:
    """Boxes in one image's pixel frame.

    Attributes:
        boxes: (D, 4) float32 ``x0, y0, x1, y1`` (also ``xyxy``, as Ultralytics names it).
        scores: (D,) float32 (also ``conf``).
        classes: (D,) int64 dataset category ids, 1..13 for hazmat (also ``cls``).
        quads: (D, 4, 2) float32 outline of each box (back-projected tile boxes are quadrilaterals;
            for plain boxes it is the box's corners).
        tiles: (D,) int64 tile id each detection came from, -1 when not from a tile.
        names: category id -> class name, the detector's (``names[int(cls[i])]``, as in
            Ultralytics); empty for detections built without a detector.
    """

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    quads: np.ndarray
    tiles: np.ndarray
    names: Mapping[int, str] = field(default_factory=dict)

    @property
    def xyxy(self) -> np.ndarray:
        """(D, 4) float32 ``x1, y1, x2, y2`` in pixels: :attr:`boxes`."""
        return self.boxes

    @property
    def conf(self) -> np.ndarray:
        """(D,) float32 scores: :attr:`scores`."""
        return self.scores

    @property
    def cls(self) -> np.ndarray:
        """(D,) int64 category ids: :attr:`classes`, the keys of :attr:`names`."""
        return self.classes

    def named(self, names: Mapping[int, str]) -> "Detections":
        """The same detections with ``names`` (category id -> class name)."""
        return dataclasses.replace(self, names=names)

    def class_name(self, category_id: int) -> str:
        """The name of ``category_id``, or the id as text where :attr:`names` lacks it."""
        return self.names.get(int(category_id), str(int(category_id)))

    def to_records(self) -> list[dict[str, Any]]:
        """One dict per detection, best first as stored, in the form of Ultralytics'
        ``Results.summary()``: ``{"name", "class", "confidence", "box": {"x1", "y1", "x2", "y2"}, "tile"}``
        (``class`` is the category id, ``tile`` -1 when not from a tile)."""
        return [{"name": self.class_name(c), "class": int(c), "confidence": round(float(s), 5),
                 "box": {k: round(float(v), 2) for k, v in zip(("x1", "y1", "x2", "y2"), b)}, "tile": int(t)}
                for b, s, c, t in zip(np.asarray(self.boxes, np.float64).reshape(-1, 4), self.scores, self.classes,
                                      self.tiles)]

    def to_coco(self, image_id: int) -> list[dict[str, Any]]:
        """The detections as COCO result records of image ``image_id``:
        ``{"image_id", "category_id", "bbox": [x, y, w, h], "score"}``, what COCO evaluators read."""
        boxes = np.asarray(self.boxes, np.float64).reshape(-1, 4)
        return [
            {"image_id": int(image_id), "category_id": int(c),
             "bbox": [round(float(b[0]), 2), round(float(b[1]), 2),
                      round(float(b[2] - b[0]), 2), round(float(b[3] - b[1]), 2)],
             "score": round(float(s), 5)}
            for b, s, c in zip(boxes, self.scores, self.classes)
        ]

    def __repr__(self) -> str:
        shown = ", ".join(f"{self.class_name(c)} {float(s):.2f}" for c, s in zip(self.classes[:3], self.scores[:3]))
        more = f", ... {len(self) - 3} more" if len(self) > 3 else ""
        return f"Detections({len(self)}{': ' + shown if shown else ''}{more})"

    @staticmethod
    def empty() -> "Detections":
        return Detections(np.zeros((0, 4), np.float32), np.zeros((0,), np.float32), np.zeros((0,), np.int64),
                          np.zeros((0, 4, 2), np.float32), np.zeros((0,), np.int64))

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, keep: np.ndarray) -> "Detections":
        """The detections at ``keep`` (a (D,) bool mask or an index array)."""
        return Detections(self.boxes[keep], self.scores[keep], self.classes[keep], self.quads[keep], self.tiles[keep],
                          self.names)

    def above(self, confidence: float) -> "Detections":
        """The detections scoring at least ``confidence``.

        Greedy NMS never lets a box be suppressed by a lower-scoring one, so NMS at a low score
        floor followed by this filter keeps exactly the boxes NMS at ``confidence`` keeps.
        """
        return self if not len(self) or self.scores.min() >= confidence else self.select(self.scores >= confidence)


class Detector(Protocol):
    """Anything that turns RGB images into boxes with dataset category ids."""

    input_size: tuple[int, int]      # (width, height) the model was trained at
    class_names: dict[int, str]      # category id -> name

    def detect(self, images: Sequence[np.ndarray], confidence: float, nms_iou: float) -> list[Detections]:
        """Detect in each (H, W, 3) uint8 RGB image; boxes come back in that image's pixels."""
        ...
