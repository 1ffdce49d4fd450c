"""Frames for slides, drawn with OpenCV from a FrameResult: no viewer, no screenshot.

One composed frame is three panels side by side over a caption bar::

    raw + baseline | rectified view + tiles | ours, back-projected
    60° · 1.5 m · baseline 3/13 · ours 13/13 · 1 FP

in the visual language of :mod:`hazviz.viz.style`, with the crops of :mod:`hazviz.viz.canvas`, the
same as the rerun recording's.
"""

from __future__ import annotations

from typing import Mapping

import cv2
import numpy as np

from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.canvas import focus_region, rectify, result_boxes, view_image_transform
from hazviz.viz.outcomes import Judged, Outcomes, caption, judge
from hazviz.viz.slides.draw import FONT, Labels, box_outline, draw_text, polyline, rgb

PANEL_TITLES = ("baseline: detector on the raw image", "rectified view + tiles", "ours: back-projected")


def draw_judged(img: np.ndarray, judged: Judged, outcomes: Outcomes, result: FrameResult,
                names: Mapping[int, str], to_img: np.ndarray, labels: str = style.LABELS_ERRORS,
                quads: bool = False, causes: Mapping[int, str] | None = None) -> None:
    """Draw one method's hits (green), false positives (red) and misses (yellow) on ``img``.

    ``to_img`` is the (3, 3) affine original px -> ``img`` px. A miss is labelled only where its
    cause is known (``causes``: the rectified pipeline's diagnosis): a yellow box says "missed"
    by itself, and a column of "missed" labels would bury the signs.
    """
    frame = result.frame
    s = float(to_img[0, 0])
    t = max(2, int(round(2.5 * s)))
    placer = Labels(img, float(np.clip(0.55 * s, 0.45, 0.8)))

    def mapped(pts: np.ndarray) -> np.ndarray:
        return np.asarray(pts, np.float64) * s + to_img[:2, 2]

    todo = []
    for k in np.flatnonzero(judged.missed):
        corners = mapped(box_outline(frame.gt_boxes[k]))
        polyline(img, corners, style.MISSED, t)
        if causes is not None and style.show_label(True, labels):
            todo.append((style.missed_label(names, int(frame.gt_classes[k]), causes.get(int(k))), corners, style.MISSED))
    d = judged.detections
    for i in range(len(d)):
        hit = bool(judged.match.tp[i]) if outcomes.has_gt else None
        color = style.DETECTION if hit is None else style.HIT if hit else style.FALSE_POSITIVE
        shape = mapped(d.quads[i] if quads else box_outline(d.boxes[i]))
        polyline(img, shape, color, t)
        if style.show_label(hit is False, labels):
            todo.append((judged.label(i, names), shape, color))
    for text, pts, color in todo:  # labels last: no box is drawn over a label
        placer.add(text, np.concatenate([pts.min(0), pts.max(0)]), color)


def _fit(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``img`` scaled to fit (w, h), centred on black."""
    w, h = size
    s = min(w / img.shape[1], h / img.shape[0])
    nw, nh = max(1, int(round(img.shape[1] * s))), max(1, int(round(img.shape[0] * s)))
    out = np.zeros((h, w, 3), np.uint8)
    x, y = (w - nw) // 2, (h - nh) // 2
    out[y:y + nh, x:x + nw] = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    return out


def raw_panel(result: FrameResult, outcomes: Outcomes, judged: Judged, names: Mapping[int, str],
              size: tuple[int, int], labels: str, quads: bool, causes: Mapping[int, str] | None,
              region: np.ndarray | None = None) -> np.ndarray:
    """(h, w, 3) the original image (or its ``region``) scaled to ``size`` with one method's outcomes."""
    region = np.array([0, 0, *result.frame.size], np.float64) if region is None else region
    A, (w, h) = view_image_transform(region, size, upscale=True)
    img = cv2.warpAffine(result.frame.rgb, A[:2], (w, h), flags=cv2.INTER_AREA if A[0, 0] < 1 else cv2.INTER_LINEAR)
    draw_judged(img, judged, outcomes, result, names, A, labels, quads=quads, causes=causes)
    return _fit(img, size)


def rectified_panel(result: FrameResult, outcomes: Outcomes, names: Mapping[int, str], size: tuple[int, int],
                    labels: str = style.LABELS_ERRORS) -> np.ndarray:
    """(h, w, 3) the most meaningful view rectified, its tiles in its plane's colour and the tile
    detections in white (labelled on demand); black with the reason when no plane was found."""
    out = np.zeros((size[1], size[0], 3), np.uint8)
    if not outcomes.view_order:
        draw_text(out, f"no plane: {result.planes.reason or 'none found'}", (10, size[1] // 2), style.TEXT, 0.7)
        return out
    j = outcomes.view_order[0]
    view = result.views[j]
    A, (w, h) = view_image_transform(view.box, size, upscale=True)
    img = rectify(result.frame.rgb, view.H, A, (w, h))
    color = style.view_color(result, j)
    s = float(A[0, 0])
    t = max(1, int(round(2 * max(s, 0.5))))
    placer = Labels(img, 0.45)
    todo = []
    for tile in result.tiles.tiles:
        if tile.view != j:
            continue
        o = np.asarray(tile.origin, np.float64)
        polyline(img, (box_outline([0, 0, *tile.size]) + o) * s + A[:2, 2], color, t)
        dets = result.tile_detections[tile.id] if result.tile_detections is not None else None
        for b, c, sc in zip(*(dets.boxes, dets.classes, dets.scores) if dets is not None else ((), (), ())):
            corners = (box_outline(b) + o) * s + A[:2, 2]
            polyline(img, corners, style.DETECTION, t)
            if style.show_label(False, labels):
                todo.append((style.detection_label(names, int(c), float(sc)), corners))
    for text, corners in todo:
        placer.add(text, np.concatenate([corners.min(0), corners.max(0)]), style.DETECTION)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), rgb(color), 3)
    y, x = (size[1] - h) // 2, (size[0] - w) // 2
    out[y:y + h, x:x + w] = img
    return out


def _title(panel: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((30, panel.shape[1], 3), style.CAPTION_BACKGROUND, np.uint8)
    cv2.putText(bar, text, (8, 21), FONT, 0.6, rgb(style.TEXT), 1, cv2.LINE_AA)
    return np.vstack([bar, panel])


def compose_frame(result: FrameResult, names: Mapping[int, str], panel_height: int = 360,
                  labels: str = style.LABELS_ERRORS, outcomes: Outcomes | None = None,
                  zoom: bool = True) -> np.ndarray:
    """(H, W, 3) uint8 RGB: raw + baseline | rectified + tiles | ours, titled, over the caption.

    ``zoom`` crops both raw panels to the signs and detections (:func:`focus_region`), the same crop
    for before and after. The size depends on the image size and ``panel_height`` only, so every
    frame of a video matches, and both sides are even, as video encoders want.
    """
    outcomes = outcomes or judge(result)
    fw, fh = result.frame.size
    size = (2 * int(round(panel_height * fw / fh / 2)), 2 * int(round(panel_height / 2)))
    region = focus_region(result_boxes(result), result.frame.size, size[0] / size[1]) if zoom else None
    panels = [
        raw_panel(result, outcomes, outcomes.baseline, names, size, labels, False, None, region),
        rectified_panel(result, outcomes, names, size, labels),
        raw_panel(result, outcomes, outcomes.ours, names, size, labels, True, outcomes.causes, region),
    ]
    if not outcomes.baseline.ran:
        draw_text(panels[0], "no baseline (no detector)", (10, 10), style.TEXT, 0.6)
    titled = [_title(p, t) for p, t in zip(panels, PANEL_TITLES)]
    gap = np.full((titled[0].shape[0], 4, 3), style.CAPTION_BACKGROUND, np.uint8)
    row = np.hstack([titled[0], gap, titled[1], gap, titled[2]])
    bar = np.full((44, row.shape[1], 3), style.CAPTION_BACKGROUND, np.uint8)
    cv2.putText(bar, caption(result, outcomes), (10, 31), FONT, 0.9, rgb(style.TEXT), 2, cv2.LINE_AA)
    out = np.vstack([row, bar])
    return np.ascontiguousarray(out[: out.shape[0] // 2 * 2, : out.shape[1] // 2 * 2])
