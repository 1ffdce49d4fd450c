"""Per-frame TP/FP/FN matching of detections against ground truth (for display, not for AP).

COCO AP comes from faster-coco-eval in :mod:`hazviz.eval.coco`; this is the simple greedy rule a
viewer needs to colour boxes and to plot a per-frame precision/recall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hazviz.detect.onnx import box_iou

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
