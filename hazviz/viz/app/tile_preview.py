"""The panel's tile preview: the first tiles of the most meaningful views, as the detector saw
them, with its boxes, in one small RGB mosaic."""

from __future__ import annotations

import cv2
import numpy as np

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
            cv2.rectangle(thumb, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), style.DETECTION, 2)
            placer.add(style.detection_label(names, int(cid), float(score)), b, style.DETECTION)
        cv2.rectangle(thumb, (0, 0), (TILE_THUMB - 1, TILE_THUMB - 1), style.view_color(result, tile.view), 4)
        r, c = divmod(i, cols)
        mosaic[r * TILE_THUMB:(r + 1) * TILE_THUMB, c * TILE_THUMB:(c + 1) * TILE_THUMB] = thumb
    return mosaic
