"""Why a ground-truth sign was missed by the rectified pipeline: plane, tiles, scale or detector.

For each GT sign of a :class:`~hazviz.pipeline.FrameResult`, follow it through the stages:

1. **plane**: did RANSAC put most of the sign's cloud points on one accepted plane, and how far
   is that plane's yaw from the board's (``angle_deg``)?
2. **scale**: how wide is the sign (tip to tip) in that virtual view, against the detector's
   training range of 60-200 px?
3. **tiles**: does one tile hold the whole sign?
4. **detector**: in such a tile, does the detector find it (IoU ≥ 0.5 in tile pixels, right class)?
5. **merge**: after back-projection and the cross-tile merge, does a detection of its class
   overlap the GT box by IoU ≥ 0.5 (≥ 0.3)?

The first stage that fails is the sign's ``cause``; a sign with no whole tile because the tile
budget skipped the one that held it is lost to a ``skipped tile`` (``skipped_as`` says why). The
eval summarises these records per angle; the viewers label each missed sign with its cause. The
functions read a :class:`~hazviz.pipeline.FrameResult` by its fields only (this module sits below
the pipeline).

Every detection gets a kind too (:func:`classify_detections`), in the spirit of TIDE (Bolya et al.,
ECCV 2020): a hit, or a false positive of one of the kinds of :class:`DetectionKind`. The eval
counts them and prices them in AP; the viewers label each false positive with its kind.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Collection, Sequence

import numpy as np

from hazviz.compat import StrEnum
from hazviz.detect.merge import inside_polygon
from hazviz.detect.boxes import MATCH_IOU, Match, best_iou, box_corners, box_iou, match_to_ground_truth
from hazviz.geometry.homography import apply_homography

TRAINED_WIDTH_PX = (60.0, 200.0)  # sign widths the canonical detector saw in 320² crops
CAUSES = ("no plane", "scale", "no whole tile", "skipped tile", "detector", "merge", "found")
BACKGROUND_IOU = 0.1  # TIDE's background threshold: a box overlapping no sign by this much is on nothing


class DetectionKind(StrEnum):
    """What a detection is against the ground truth. Every kind but ``HIT`` is a false positive;
    the first rule that holds, in this order (TIDE's), names it (IoU with ground-truth boxes):

    - ``LOCALISATION``: 0.1 ≤ IoU < 0.5 with a sign of its class;
    - ``CLASS``: IoU ≥ 0.5 with a sign of another class (a second, wrong-class box on a found sign
      included: fixing its class would make it a duplicate);
    - ``DUPLICATE``: IoU ≥ 0.5 with a sign of its class that a better-scoring box already found;
    - ``BOTH``: 0.1 ≤ IoU < 0.5 with a sign of another class only;
    - ``BACKGROUND``: IoU < 0.1 with every sign.
    """

    HIT = "hit"
    CLASS = "class confusion"
    LOCALISATION = "localisation"
    BOTH = "both"
    DUPLICATE = "duplicate"
    BACKGROUND = "background"


FALSE_POSITIVE_KINDS = (DetectionKind.CLASS, DetectionKind.LOCALISATION, DetectionKind.BOTH,
                        DetectionKind.DUPLICATE, DetectionKind.BACKGROUND)


@dataclass(frozen=True, eq=False)
class ClassifiedDetections:
    """The outcome of :func:`classify_detections` for one image's D detections and M signs.

    Attributes:
        match: the greedy one-to-one match (hits and found signs).
        kinds: (D,) the :class:`DetectionKind` of each detection.
        gt_of: (D,) int64 the sign each detection is about: the one it found, or the one its error
            is on (-1 for background).
    """

    match: Match
    kinds: tuple[DetectionKind, ...]
    gt_of: np.ndarray

    @property
    def gt_found(self) -> np.ndarray:
        """(M,) bool: the signs a detection found."""
        return self.match.gt_matched


def classify_detections(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, gt_boxes: np.ndarray,
                        gt_classes: np.ndarray, iou: float = MATCH_IOU) -> ClassifiedDetections:
    """Match one image's detections to its signs, then name what each false positive is
    (:class:`DetectionKind`).

    Args:
        boxes: (D, 4) ``x0, y0, x1, y1``; scores: (D,); classes: (D,) category ids.
        gt_boxes: (M, 4) ``x0, y0, x1, y1``; gt_classes: (M,) category ids.
        iou: the IoU a hit needs (TIDE's foreground threshold).
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    gt_boxes = np.asarray(gt_boxes, np.float64).reshape(-1, 4)
    classes, gt_classes = np.asarray(classes).reshape(-1), np.asarray(gt_classes).reshape(-1)
    match = match_to_ground_truth(boxes, scores, classes, gt_boxes, gt_classes, iou)
    kinds = [DetectionKind.HIT if tp else DetectionKind.BACKGROUND for tp in match.tp]
    gt_of = match.gt_of.copy()
    if len(gt_boxes) and not match.tp.all():
        overlap = box_iou(boxes, gt_boxes)
        same = classes[:, None] == gt_classes[None, :]
        iou_same, iou_other = np.where(same, overlap, -1.0), np.where(same, -1.0, overlap)
        for i in np.flatnonzero(~match.tp):
            j_same, j_other = int(iou_same[i].argmax()), int(iou_other[i].argmax())
            best_same, best_other = iou_same[i, j_same], iou_other[i, j_other]
            if BACKGROUND_IOU <= best_same < iou:
                kinds[i], gt_of[i] = DetectionKind.LOCALISATION, j_same
            elif best_other >= iou:
                kinds[i], gt_of[i] = DetectionKind.CLASS, j_other
            elif best_same >= iou:  # unmatched at that overlap: the sign was taken
                kinds[i], gt_of[i] = DetectionKind.DUPLICATE, j_same
            elif best_other >= BACKGROUND_IOU:
                kinds[i], gt_of[i] = DetectionKind.BOTH, j_other
    return ClassifiedDetections(match, tuple(kinds), gt_of)


def _box_of(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points.min(0), points.max(0)])


def diagnose_result(result: Any, signs: Collection[int] | None = None) -> list[dict[str, Any]]:
    """One record per GT sign of the frame of ``result`` (a FrameResult with detections), or per
    sign index in ``signs`` only."""
    frame = result.frame
    angle = frame.meta.get("angle_deg")
    records = []
    for k in range(len(frame.gt_boxes)):
        if signs is not None and k not in signs:
            continue
        gt_box = np.asarray(frame.gt_boxes[k], np.float64)
        cls = int(frame.gt_classes[k])
        poly = frame.gt_polygons[k] if k < len(frame.gt_polygons) and len(frame.gt_polygons[k]) else None
        outline = poly if poly is not None else box_corners(gt_box[None], np.float64)[0]
        rec: dict[str, Any] = {"image_id": frame.image_id, "sign": k, "angle_deg": angle,
                               "condition": frame.meta.get("condition"), "category_id": cls, "skipped_as": None,
                               "gt_width_px": float(gt_box[2] - gt_box[0]), "plane": None, "yaw_error_deg": None,
                               "virtual_width_px": None, "whole_tiles": 0, "tile_iou": 0.0}
        label = sign_plane(result, outline)
        rec["plane_rejected"] = result.planes.planes[label].rejected if label is not None else None
        for j, view in enumerate(result.views):
            if view.plane == label:
                rec["plane"] = int(view.plane)
                n = result.planes.planes[view.plane].normal
                yaw = float(np.degrees(np.arctan2(n[0], n[2])))
                if angle is not None:
                    rec["yaw_error_deg"] = round(abs(abs(yaw) - abs(float(angle))), 2)
                v_poly = apply_homography(view.H, outline)
                rec["virtual_width_px"] = round(float(np.ptp(v_poly[:, 0])), 1)
                # tiles of this view that hold the whole sign, and the detector's best match there
                for t, tile in enumerate(result.tiles.tiles):
                    if tile.view != j:
                        continue
                    t_poly = apply_homography(tile.H, outline)
                    w, h = tile.size
                    if np.isfinite(t_poly).all() and t_poly.min() >= 0 and (t_poly[:, 0] <= w).all() and (t_poly[:, 1] <= h).all():
                        rec["whole_tiles"] += 1
                        dets = result.tile_detections[t] if result.tile_detections is not None else None
                        if dets is not None and len(dets):
                            rec["tile_iou"] = max(rec["tile_iou"], best_iou(_box_of(t_poly), dets.boxes, dets.classes, cls))
                if rec["whole_tiles"] == 0:
                    rec["skipped_as"] = _skipped_whole_tile(result.tiles.skipped, j, v_poly, result.tiles.size)
                break
        dets = result.detections
        rec["iou"] = best_iou(gt_box, dets.boxes, dets.classes, cls) if dets is not None and len(dets) else 0.0
        rec["iou_any_class"] = (float(box_iou(gt_box[None], np.asarray(dets.boxes, np.float64)).max())
                                if dets is not None and len(dets) else 0.0)
        rec["cause"] = cause_of(rec)
        rec["tile_iou"] = round(rec["tile_iou"], 3)
        rec["iou"] = round(rec["iou"], 3)
        rec["iou_any_class"] = round(rec["iou_any_class"], 3)
        records.append(rec)
    return records


def _skipped_whole_tile(skipped: Sequence[Any], view_index: int, v_poly: np.ndarray,
                        size: tuple[int, int]) -> str | None:
    """The reason the budget skipped a tile of view ``view_index`` that holds the whole sign, if it
    did; ``v_poly`` is the sign's outline in that view's pixels."""
    if not np.isfinite(v_poly).all():
        return None
    for t in skipped:
        if t.view == view_index:
            p = v_poly - t.origin
            if p.min() >= 0 and (p[:, 0] <= size[0]).all() and (p[:, 1] <= size[1]).all():
                return t.reason
    return None


def sign_plane(result: Any, outline: np.ndarray) -> int | None:
    """The plane RANSAC gave most of the sign's cloud points (accepted or not), or None.

    ``outline`` is the sign's (P, 2) polygon in image pixels.
    """
    cloud, labels = result.cloud, result.planes.labels
    px = np.asarray(cloud.pixels, np.float64)
    x0, y0 = outline.min(0)
    x1, y1 = outline.max(0)
    near = np.flatnonzero((px[:, 0] >= x0) & (px[:, 0] <= x1) & (px[:, 1] >= y0) & (px[:, 1] <= y1))
    if len(near) == 0:
        return None
    near = near[inside_polygon(px[near], outline)]
    assigned = labels[near][labels[near] >= 0]
    # a sign is flat on its board: a plane that holds under half its points is another surface
    if len(assigned) == 0 or len(assigned) < 0.5 * len(near):
        return None
    values, counts = np.unique(assigned, return_counts=True)
    return int(values[np.argmax(counts)])


def cause_of(rec: dict[str, Any]) -> str:
    """The first stage that lost the sign (see the module docstring), or ``found``."""
    if rec["iou"] >= 0.5:
        return "found"
    if rec["plane"] is None:
        return "no plane"  # ``plane_rejected`` says when RANSAC found it but dropped it
    width = rec["virtual_width_px"] or 0.0
    if not TRAINED_WIDTH_PX[0] <= width <= TRAINED_WIDTH_PX[1] * 1.25:
        return "scale"
    if rec["whole_tiles"] == 0:
        return "skipped tile" if rec.get("skipped_as") else "no whole tile"
    if rec["tile_iou"] < 0.5:
        return "detector"
    return "merge"
