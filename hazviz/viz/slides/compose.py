"""Frames for slides, drawn with OpenCV from a FrameResult: no viewer, no screenshot.

One composed frame is 16:9, three panels side by side over a caption bar::

    baseline on the raw image | rectified view + tiles | ours, back-projected
     [baseline 2 / 13]                                     [ours 12 / 13 · 1 FP]
    60° · 1.5 m · baseline 2 / 13 · ours 12 / 13 · 1 FP

Both raw panels zoom on the same region, the plane with the signs, and carry their count badge;
the caption's text is as large as the badges. The visual language is :mod:`hazviz.viz.style`'s,
the drawing :mod:`hazviz.viz.canvas_draw`'s, the same as the rerun recording's.
"""

from __future__ import annotations

from typing import Mapping

import cv2
import numpy as np

from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.canvas import focus_region, plane_region, rectify, result_boxes, view_image_transform
from hazviz.viz.canvas_draw import (BADGE_FRACTION, Labels, box_outline, draw_badge, draw_judged, draw_text,
                                    label_px, polyline, rgb)
from hazviz.viz.outcomes import Judged, Outcomes, badge_text, caption, judge

PANEL_TITLES = ("before: the detector on the raw image", "rectified + tiles", "after: ours, back-projected")
ASPECT = 16 / 9
SHARES = (0.39, 0.22, 0.39)  # of the width: before, rectified, after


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
              region: np.ndarray | None = None, badge: tuple[str, style.RGB] | None = None) -> np.ndarray:
    """(h, w, 3) the original image (or its ``region``) scaled to ``size`` with one method's
    outcomes and its count ``badge`` (text, method colour)."""
    region = np.array([0, 0, *result.frame.size], np.float64) if region is None else region
    A, (w, h) = view_image_transform(region, size, upscale=True)
    img = cv2.warpAffine(result.frame.rgb, A[:2], (w, h), flags=cv2.INTER_AREA if A[0, 0] < 1 else cv2.INTER_LINEAR)
    blocked = [draw_badge(img, badge[0], np.array([0, 0, w, h]), badge[1])] if badge else []
    draw_judged(img, judged, outcomes, result, names, A, labels, quads=quads, causes=causes,
                px=label_px(h, 0.032, 12), blocked=blocked)
    return _fit(img, size)


def rectified_panel(result: FrameResult, outcomes: Outcomes, names: Mapping[int, str], size: tuple[int, int],
                    labels: str = style.LABELS_ERRORS) -> np.ndarray:
    """(h, w, 3) the most meaningful view rectified, its tiles in its plane's colour and the tile
    detections in white (labelled on demand); black with the reason when no plane was found."""
    out = np.zeros((size[1], size[0], 3), np.uint8)
    if not outcomes.view_order:
        draw_text(out, f"no plane: {result.planes.reason or 'none found'}", (10, size[1] // 2), style.TEXT,
                  label_px(size[1], 0.035))
        return out
    j = outcomes.view_order[0]
    view = result.views[j]
    A, (w, h) = view_image_transform(view.box, size, upscale=True)
    img = rectify(result.frame.rgb, view.H, A, (w, h))
    color = outcomes.view_color(result, j)
    s = float(A[0, 0])
    t = max(1, int(round(2 * max(s, 0.5))))
    placer = Labels(img, label_px(size[1], 0.03))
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


def _bar(width: int, height: int, text: str, px: int) -> np.ndarray:
    bar = np.full((height, width, 3), style.CAPTION_BACKGROUND, np.uint8)
    draw_text(bar, text, (6, (height - px * 1.25) / 2 - max(2, px // 4)), style.TEXT, px)
    return bar


def slide_region(result: FrameResult, outcomes: Outcomes, aspect: float) -> np.ndarray:
    """(4,) the part of the original image both raw panels show: the plane holding the signs with
    every sign and detection on it, widened to ``aspect``."""
    boxes = result_boxes(result)
    if outcomes.view_order:
        x0, y0, x1, y1 = plane_region(result, outcomes.view_order[0], margin=0.02)
        boxes = np.concatenate([boxes, [[x0, y0, x1, y1]]]) if len(boxes) else np.array([[x0, y0, x1, y1]])
    return focus_region(boxes, result.frame.size, aspect, margin=0.04)


def compose_frame(result: FrameResult, names: Mapping[int, str], height: int = 720,
                  labels: str = style.LABELS_ERRORS, outcomes: Outcomes | None = None,
                  zoom: bool = True) -> np.ndarray:
    """(height, 16/9 height, 3) uint8 RGB: before | rectified + tiles | after, titled, badged,
    over the caption.

    ``zoom`` crops both raw panels to the plane with the signs (:func:`slide_region`), the same
    crop for before and after. The size depends on ``height`` only, so every frame of a video
    matches, and both sides are even, as video encoders want.
    """
    outcomes = outcomes or judge(result)
    height = 2 * int(round(height / 2))
    width = 2 * int(round(height * ASPECT / 2))
    caption_px = label_px(height, BADGE_FRACTION * 0.62, 14)  # as big as the badges on screen
    caption_h = int(round(caption_px * 2.1))
    title_px = label_px(height, 0.026, 12)
    title_h = int(round(title_px * 1.9))
    gap = max(2, width // 320)
    panel_h = height - caption_h - title_h
    widths = [int(round(s * (width - 2 * gap))) for s in SHARES]
    widths[-1] = width - 2 * gap - widths[0] - widths[1]
    raw_size = (widths[0], panel_h)
    region = slide_region(result, outcomes, raw_size[0] / raw_size[1]) if zoom else None
    panels = [
        raw_panel(result, outcomes, outcomes.baseline, names, raw_size, labels, False, None, region,
                  badge=(badge_text("baseline", outcomes.baseline, outcomes), style.BASELINE)),
        rectified_panel(result, outcomes, names, (widths[1], panel_h), labels),
        raw_panel(result, outcomes, outcomes.ours, names, (widths[2], panel_h), labels, True, outcomes.causes,
                  region, badge=(badge_text("ours", outcomes.ours, outcomes), style.OURS)),
    ]
    titled = [np.vstack([_bar(p.shape[1], title_h, t, title_px), p]) for p, t in zip(panels, PANEL_TITLES)]
    sep = np.full((titled[0].shape[0], gap, 3), style.CAPTION_BACKGROUND, np.uint8)
    row = np.hstack([titled[0], sep, titled[1], sep, titled[2]])
    out = np.vstack([row, _bar(width, caption_h, caption(result, outcomes), caption_px)])
    return np.ascontiguousarray(out[:height, :width])
