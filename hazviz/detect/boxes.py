"""Box maths: IoU, class-aware NMS, letterboxing, box corners and ground-truth matching.

Every box here is ``x0, y0, x1, y1`` in pixels. The detector adapter, the merge, the
evaluation and the viewers all use these; none of them needs onnxruntime.

:func:`match_to_ground_truth` is the simple greedy per-frame rule a viewer needs to colour boxes
and plot a per-frame precision/recall; COCO AP comes from :mod:`hazviz.eval.coco`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import cv2
import numpy as np

from hazviz.detect import Detections

PAD_VALUE = 114  # Ultralytics' letterbox grey
ONE_MATRIX_NMS = 512  # most boxes NMS compares in one matrix; more are taken class by class


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of (N, 4) and (M, 4) ``x0, y0, x1, y1`` boxes -> (N, M)."""
    inter = _intersection(a, b)
    area_a = _area(a)
    area_b = _area(b)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def _area(b: np.ndarray) -> np.ndarray:
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def _intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    np.clip(iw, 0, None, out=iw)
    np.clip(ih, 0, None, out=ih)
    return np.multiply(iw, ih, out=iw)


def nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou_threshold: float,
        order: np.ndarray | None = None, containment: np.ndarray | None = None) -> np.ndarray:
    """Greedy class-aware NMS; returns the kept indices in processing order.

    Args:
        boxes: (D, 4) ``x0, y0, x1, y1``.
        scores: (D,) used for the order when ``order`` is None (best first).
        classes: (D,) a box only suppresses boxes of its own class.
        iou_threshold: a box is suppressed by an earlier kept box whose overlap exceeds this.
        order: (D,) processing order (a priority other than the score, e.g. inner boxes first).
        containment: (D,) bool; for these boxes the overlap is ``max(IoU, intersection / own area)``,
            so a box that is mostly inside an earlier kept box is suppressed even when the IoU is
            small (a sign cut by a tile edge inside the whole sign from the neighbouring tile).
    """
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    n = len(boxes)
    if n == 0:
        return np.zeros((0,), np.int64)
    if order is None:
        order = np.argsort(-np.asarray(scores), kind="stable")
    order = np.asarray(order, np.int64)
    cls = np.asarray(classes)[order]
    contained = None if containment is None else np.asarray(containment, bool)[order]
    if n <= ONE_MATRIX_NMS:  # a detector's image: one (D, D) matrix costs less than a pass per class
        return order[_greedy(boxes[order], cls, contained, iou_threshold)]
    keep = np.zeros(n, bool)
    for c in np.unique(cls):  # classes never interact: each is its own, smaller problem
        members = np.flatnonzero(cls == c)  # positions in processing order
        keep[members] = _greedy(boxes[order[members]], cls[members],
                                None if contained is None else contained[members], iou_threshold)
    return order[keep]


def _greedy(b: np.ndarray, cls: np.ndarray, contained: np.ndarray | None, iou_threshold: float) -> np.ndarray:
    """(D,) bool kept of (D, 4) boxes ``b`` in processing order (see :func:`nms`)."""
    inter = _intersection(b, b)
    area = _area(b)
    overlap = inter / np.maximum(area[:, None] + area[None, :] - inter, 1e-9)
    if contained is not None:
        own = inter / np.maximum(area[:, None], 1e-9)  # row = the box that may be suppressed
        overlap = np.where(contained[:, None], np.maximum(overlap, own), overlap)
    # [i, j]: j, earlier, would suppress i
    suppressed = np.tril((overlap > iou_threshold) & (cls[:, None] == cls[None, :]), -1)
    alive = np.ones(len(b), bool)
    for j in np.flatnonzero(suppressed.any(axis=0)):  # one vector operation per box that overlaps a later one
        if alive[j]:
            alive[j + 1:] &= ~suppressed[j + 1:, j]
    return alive


@dataclass(frozen=True)
class Letterbox:
    """How an image was placed on the model input: ``input = image * scale + pad``."""

    scale: float
    pad: tuple[float, float]  # (x, y)
    size: tuple[int, int]     # input (width, height)

    def to_image(self, boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
        """(D, 4) input-pixel boxes -> image pixels, clipped to the (width, height) image."""
        out = (boxes - np.array(self.pad * 2, np.float32)) / self.scale
        w, h = image_size
        return np.clip(out, 0, [w, h, w, h]).astype(np.float32)


def letterbox(image: np.ndarray, size: tuple[int, int], scale: float | None = None) -> tuple[np.ndarray, Letterbox]:
    """Place ``image`` (H, W, 3) centred on a ``size`` = (width, height) grey canvas.

    ``scale`` defaults to the largest that fits; the image is resized only when it differs from 1.
    """
    h, w = image.shape[:2]
    tw, th = size
    if scale is None:
        scale = min(tw / w, th / h)
    nw, nh = min(tw, round(w * scale)), min(th, round(h * scale))
    if (nw, nh) != (w, h):
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        image = cv2.resize(image, (nw, nh), interpolation=interp)
    px, py = (tw - nw) // 2, (th - nh) // 2
    if (nw, nh) == (tw, th):
        return image, Letterbox(scale, (0.0, 0.0), size)
    canvas = np.full((th, tw, 3), PAD_VALUE, np.uint8)
    canvas[py:py + nh, px:px + nw] = image
    return canvas, Letterbox(scale, (float(px), float(py)), size)


def plain_detections(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, tiles: np.ndarray | None = None,
                     names: Mapping[int, str] | None = None) -> Detections:
    """:class:`Detections` of axis-aligned (D, 4) boxes, whose quads are the boxes' corners (TL, TR, BR, BL)."""
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    return Detections(boxes=boxes, scores=np.asarray(scores, np.float32).reshape(-1),
                      classes=np.asarray(classes, np.int64).reshape(-1), quads=box_corners(boxes),
                      tiles=np.full(len(boxes), -1, np.int64) if tiles is None else np.asarray(tiles, np.int64),
                      names={} if names is None else names)


def box_corners(boxes: np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """(D, 4) ``x0, y0, x1, y1`` -> (D, 4, 2) corners TL, TR, BR, BL, of ``dtype``."""
    x0, y0, x1, y1 = (boxes[:, i] for i in range(4))
    return np.stack([np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x1, y1], 1), np.stack([x0, y1], 1)],
                    1).astype(dtype)


MATCH_IOU = 0.5


@dataclass(frozen=True, eq=False)
class Match:
    """The outcome of :func:`match_to_ground_truth`.

    Attributes:
        tp: (D,) bool, detection ``i`` matched a ground-truth box (else it is a false positive).
        gt_matched: (M,) bool, ground-truth box ``j`` was found (else it is a false negative).
        gt_of: (D,) int64, the matched ground-truth index per detection, -1 for false positives.
    """

    tp: np.ndarray
    gt_matched: np.ndarray
    gt_of: np.ndarray

    @property
    def precision(self) -> float | None:
        """TP / detections; None without detections."""
        return float(self.tp.mean()) if len(self.tp) else None

    @property
    def recall(self) -> float | None:
        """Found / ground truth; None without ground truth."""
        return float(self.gt_matched.mean()) if len(self.gt_matched) else None


def match_to_ground_truth(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray,
                          gt_boxes: np.ndarray, gt_classes: np.ndarray, iou: float = MATCH_IOU) -> Match:
    """Greedy one-to-one matching, best score first: a detection is a true positive when it
    overlaps a still unmatched ground-truth box of the same class by IoU >= ``iou``.

    Args:
        boxes: (D, 4) ``x0, y0, x1, y1``; scores: (D,); classes: (D,) category ids.
        gt_boxes: (M, 4) ``x0, y0, x1, y1``; gt_classes: (M,) category ids.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    gt_boxes = np.asarray(gt_boxes, np.float64).reshape(-1, 4)
    classes, gt_classes = np.asarray(classes).reshape(-1), np.asarray(gt_classes).reshape(-1)
    gt_of = np.full(len(boxes), -1, np.int64)
    gt_matched = np.zeros(len(gt_boxes), bool)
    if len(boxes) and len(gt_boxes):
        overlap = box_iou(boxes, gt_boxes)
        overlap[classes[:, None] != gt_classes[None, :]] = 0.0
        for i in np.argsort(-np.asarray(scores, np.float64), kind="stable"):
            candidates = np.where(gt_matched, 0.0, overlap[i])
            j = int(np.argmax(candidates))
            if candidates[j] >= iou:
                gt_of[i], gt_matched[j] = j, True
    return Match(tp=gt_of >= 0, gt_matched=gt_matched, gt_of=gt_of)


def best_iou(box: np.ndarray, boxes: np.ndarray, classes: np.ndarray, cls: int) -> float:
    """The highest IoU of one (4,) box with the (D, 4) ``boxes`` of class ``cls``; 0 when there are none."""
    same = np.asarray(classes) == cls
    if not same.any():
        return 0.0
    return float(box_iou(np.asarray(box, np.float64)[None], np.asarray(boxes, np.float64)[same]).max())
