"""The panel's tile preview: the first tiles of the most meaningful views, as the detector saw
them, with its boxes, in one small RGB mosaic. A box is green where, warped back to the image, it
lies on a sign of its class (IoU >= 0.5), red where it does not, white without ground truth."""

from __future__ import annotations

import cv2
import numpy as np

from hazviz.detect.boxes import MATCH_IOU, best_iou
from hazviz.detect.merge import back_project
from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.outcomes import Outcomes, judge, meaningful_tiles
from hazviz.viz.canvas_draw import Labels, label_px

TILE_THUMB = 150  # px per tile in the panel's tile preview (two columns fill the panel)
MAX_PREVIEW_TILES = 6  # the most meaningful view's tiles first


def tile_preview(result: FrameResult, outcomes: Outcomes | None = None, cols: int = 2) -> np.ndarray:
    """The first tiles of the most meaningful views, each bordered in its plane's colour with the
    detector's boxes and short labels drawn on it, in a ``cols``-wide RGB mosaic."""
    outcomes = outcomes or judge(result, diagnose=False)
    tiles = meaningful_tiles(result, outcomes, MAX_PREVIEW_TILES)
    if not tiles or result.tile_images is None or not len(result.tile_images):
        return np.full((TILE_THUMB // 2, TILE_THUMB * cols, 3), style.PREVIEW_BACKGROUND, np.uint8)
    names = style.class_names()
    rows = -(-len(tiles) // cols)
    mosaic = np.full((rows * TILE_THUMB, cols * TILE_THUMB, 3), style.PREVIEW_BACKGROUND, np.uint8)
    for i, tile in enumerate(tiles):
        img = np.ascontiguousarray(result.tile_images[tile.id])
        s = TILE_THUMB / max(img.shape[:2])
        thumb = cv2.resize(img, (TILE_THUMB, TILE_THUMB), interpolation=cv2.INTER_AREA)
        dets = result.tile_detections[tile.id] if result.tile_detections is not None else None
        placer = Labels(thumb, label_px(TILE_THUMB, 0.075))
        for box, cid, score in zip(*(dets.boxes, dets.classes, dets.scores) if dets is not None else ((), (), ())):
            b = np.asarray(box, np.float64) * s
            color = _tile_box_color(result, outcomes, tile, box, int(cid))
            cv2.rectangle(thumb, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), color, 2)
            placer.add(style.detection_label(names, int(cid), float(score)), b, color)
        cv2.rectangle(thumb, (0, 0), (TILE_THUMB - 1, TILE_THUMB - 1), style.view_color(result, tile.view), 4)
        r, c = divmod(i, cols)
        mosaic[r * TILE_THUMB:(r + 1) * TILE_THUMB, c * TILE_THUMB:(c + 1) * TILE_THUMB] = thumb
    return mosaic


def _tile_box_color(result: FrameResult, outcomes: Outcomes, tile, box: np.ndarray, cid: int) -> style.RGB:
    """A tile box's outcome colour: on a sign of its class once warped back (hit), or not (false positive)."""
    if not outcomes.has_gt:
        return style.DETECTION
    quad = back_project(np.asarray(box, np.float32)[None], tile.H)[0]
    image_box = np.concatenate([quad.min(0), quad.max(0)])
    on_sign = best_iou(image_box, np.asarray(result.frame.gt_boxes, np.float64).reshape(-1, 4),
                       np.asarray(result.frame.gt_classes), cid) >= MATCH_IOU
    return style.HIT if on_sign else style.FALSE_POSITIVE
