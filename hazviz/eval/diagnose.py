"""Why a ground-truth sign was missed by the rectified pipeline: plane, tiles, scale or detector.

For each GT sign of a :class:`~hazviz.pipeline.FrameResult`, follow it through the stages:

1. **plane**: did RANSAC put most of the sign's cloud points on one accepted plane, and how far
   is that plane's yaw from the board's (``angle_deg``)?
2. **scale**: how wide is the sign (tip to tip) in that virtual view, against the detector's
   training range of 60-200 px?
3. **tiles**: does one tile hold the whole sign? If none that ran does, ``skipped_as`` says why
   the tile budget skipped one that would have (``magnified``, ``blank`` or ``budget``).
4. **detector**: in such a tile, does the detector find it (IoU ≥ 0.5 in tile pixels, right class)?
5. **merge**: after back-projection and the cross-tile merge, does a detection of its class
   overlap the GT box by IoU ≥ 0.5 (≥ 0.3)?

The first stage that fails is the sign's ``cause``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from hazviz.detect.merge import inside_polygon
from hazviz.detect.boxes import best_iou, box_iou
from hazviz.geometry.homography import apply_homography

TRAINED_WIDTH_PX = (60.0, 200.0)  # sign widths the canonical detector saw in 320² crops
CAUSES = ("no plane", "scale", "no whole tile", "detector", "merge", "found")


def _box_of(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points.min(0), points.max(0)])


def diagnose_result(result: Any) -> list[dict[str, Any]]:
    """One record per GT sign of the frame of ``result`` (a FrameResult with detections)."""
    frame = result.frame
    angle = frame.meta.get("angle_deg")
    records = []
    for k in range(len(frame.gt_boxes)):
        gt_box = np.asarray(frame.gt_boxes[k], np.float64)
        cls = int(frame.gt_classes[k])
        poly = frame.gt_polygons[k] if k < len(frame.gt_polygons) and len(frame.gt_polygons[k]) else None
        outline = poly if poly is not None else np.array([gt_box[:2], [gt_box[2], gt_box[1]], gt_box[2:], [gt_box[0], gt_box[3]]])
        rec: dict[str, Any] = {"image_id": frame.image_id, "angle_deg": angle, "condition": frame.meta.get("condition"),
                               "category_id": cls, "skipped_as": None,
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
                    rec["skipped_as"] = _skipped_whole_tile(result.tiles.skipped, j, view.H, outline, result.tiles.size)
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


def _skipped_whole_tile(skipped: Sequence[Any], view_index: int, H: np.ndarray, outline: np.ndarray,
                        size: tuple[int, int]) -> str | None:
    """The reason the budget skipped a tile of view ``view_index`` that holds the whole sign, if it did."""
    v_poly = apply_homography(H, outline)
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
        return "no whole tile"
    if rec["tile_iou"] < 0.5:
        return "detector"
    return "merge"


def summarize(records: Sequence[dict[str, Any]], key: str | None = None) -> list[dict[str, Any]]:
    """Per value of ``key`` (default: ``condition`` when the records have one, else ``angle_deg``): sign count, share on a found plane, median |yaw error| and virtual
    width, share in a whole tile, detector hits in tiles, recall at IoU 0.5 / 0.3, and causes."""
    if key is None:
        key = "condition" if any(r.get("condition") is not None for r in records) else "angle_deg"
    groups: dict[Any, list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault(r.get(key), []).append(r)
    rows = []
    for value in sorted(groups, key=lambda v: (v is None, v if isinstance(v, (int, float)) else str(v))):
        rs = groups[value]
        n = len(rs)
        yaw = [r["yaw_error_deg"] for r in rs if r["yaw_error_deg"] is not None]
        width = [r["virtual_width_px"] for r in rs if r["virtual_width_px"] is not None]
        row: dict[str, Any] = {
            key: value, "signs": n,
            "on plane": round(sum(r["plane"] is not None for r in rs) / n, 3),
            "yaw err (°)": round(float(np.median(yaw)), 1) if yaw else None,
            "raw width (px)": round(float(np.median([r["gt_width_px"] for r in rs])), 1),
            "virtual width (px)": round(float(np.median(width)), 1) if width else None,
            "whole in a tile": round(sum(r["whole_tiles"] > 0 for r in rs) / n, 3),
            "tile hit": round(sum(r["tile_iou"] >= 0.5 for r in rs) / n, 3),
            "R50": round(sum(r["iou"] >= 0.5 for r in rs) / n, 3),
            "R30": round(sum(r["iou"] >= 0.3 for r in rs) / n, 3),
            "wrong class": round(sum(r["iou"] < 0.5 <= r["iou_any_class"] for r in rs) / n, 3),
        }
        skipped = [r.get("skipped_as") for r in rs if r["cause"] != "found" and r.get("skipped_as")]
        row["whole tile skipped"] = ", ".join(f"{n_} {k}" for k, n_ in sorted(
            {k: skipped.count(k) for k in set(skipped)}.items())) or "-"
        for c in CAUSES[:-1]:
            row[f"lost: {c}"] = sum(r["cause"] == c for r in rs)
        rows.append(row)
    return rows
