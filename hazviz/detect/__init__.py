"""CNN detection: the Detector protocol, the onnxruntime implementation, back-projection and merge."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np


@dataclass(frozen=True, eq=False)
class Detections:
    """Boxes in one image's pixel frame.

    Attributes:
        boxes: (D, 4) float32 ``x0, y0, x1, y1``.
        scores: (D,) float32.
        classes: (D,) int64 dataset category ids (1..13 for hazmat).
        quads: (D, 4, 2) float32 outline of each box (back-projected tile boxes are quadrilaterals;
            for plain boxes it is the box's corners).
        tiles: (D,) int64 tile id each detection came from, -1 when not from a tile.
    """

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    quads: np.ndarray
    tiles: np.ndarray

    @staticmethod
    def empty() -> "Detections":
        return Detections(np.zeros((0, 4), np.float32), np.zeros((0,), np.float32), np.zeros((0,), np.int64),
                          np.zeros((0, 4, 2), np.float32), np.zeros((0,), np.int64))

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, keep: np.ndarray) -> "Detections":
        """The detections at ``keep`` (a (D,) bool mask or an index array)."""
        return Detections(self.boxes[keep], self.scores[keep], self.classes[keep], self.quads[keep], self.tiles[keep])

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
