"""Frames for slides, drawn with OpenCV from a FrameResult: no viewer, no screenshot.

One composed frame is three panels side by side over a caption bar::

    raw + baseline | rectified view + tiles | ours, back-projected
    60° · 1.5 m · baseline 3/13 · ours 13/13 · 1 FP

in the visual language of :mod:`hazviz.viz.style`. The geometry helpers here (the rectified
view's canvas transform, a plane's region in the original image) are shared with the rerun
recording, so both show the same crops.
"""

from __future__ import annotations

from typing import Mapping

import cv2
import numpy as np

from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.outcomes import Judged, Outcomes, caption, judge

PANEL_TITLES = ("baseline: detector on the raw image", "rectified view + tiles", "ours: back-projected")
FONT = cv2.FONT_HERSHEY_SIMPLEX


# --- geometry shared with the recording ------------------------------------------------------------
def view_canvas(image_size: tuple[int, int], max_side: int) -> tuple[int, int]:
    """(width, height) of the fixed canvas every rectified view is drawn on: the original image's
    aspect with its long side ``max_side``."""
    w, h = image_size
    s = max_side / max(w, h)
    return max(1, int(round(w * s))), max(1, int(round(h * s)))


def view_image_transform(view_box: np.ndarray, canvas: tuple[int, int],
                         upscale: bool = False) -> tuple[np.ndarray, tuple[int, int]]:
    """The affine (3, 3) virtual px -> canvas px (crop to the box, then scale it to fit the canvas;
    only down unless ``upscale``), and the (width, height) the box covers on the canvas."""
    x0, y0, x1, y1 = (float(v) for v in view_box)
    w, h = max(1.0, x1 - x0), max(1.0, y1 - y0)
    s = min(canvas[0] / w, canvas[1] / h)
    if not upscale:
        s = min(1.0, s)
    A = np.array([[s, 0, -s * x0], [0, s, -s * y0], [0, 0, 1]], np.float64)
    return A, (min(canvas[0], max(1, int(round(w * s)))), min(canvas[1], max(1, int(round(h * s)))))


def rectify(rgb: np.ndarray, H: np.ndarray, A: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w, 3) the plane seen by the virtual camera: ``rgb`` warped by ``A @ H`` into ``size``."""
    return cv2.warpPerspective(rgb, A @ H, size, flags=cv2.INTER_AREA if A[0, 0] < 1 else cv2.INTER_LINEAR)


def plane_region(result: FrameResult, view: int, margin: float = 0.05) -> np.ndarray:
    """(4,) ``x0, y0, x1, y1``: where view ``view``'s plane is seen in the original image (its
    support, or its projected outline when the support is unknown), with a small margin."""
    frame = result.frame
    w, h = frame.size
    plane = result.planes.planes[result.views[view].plane]
    if plane.support is not None and plane.support.any():
        rows, cols = np.nonzero(plane.support)
        s = plane.support_stride
        box = np.array([cols.min() * s, rows.min() * s, (cols.max() + 1) * s, (rows.max() + 1) * s], np.float64)
    else:
        p = np.asarray(plane.polygon, np.float64).reshape(-1, 3)
        p = p[p[:, 2] > 1e-6]
        if not len(p):
            return np.array([0, 0, w, h], np.float64)
        uv = (frame.K @ p.T).T
        uv = uv[:, :2] / uv[:, 2:]
        box = np.concatenate([uv.min(0), uv.max(0)])
    pad = margin * max(box[2] - box[0], box[3] - box[1])
    return np.clip(box + [-pad, -pad, pad, pad], [0, 0, 0, 0], [w, h, w, h])


# --- drawing ------------------------------------------------------------------------------------
def _rgb(color) -> tuple[int, int, int]:
    return int(color[0]), int(color[1]), int(color[2])


def _text_size(text: str, scale: float) -> tuple[int, int, int]:
    """(width, height, baseline) of the dark box :func:`draw_text` draws for ``text``."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, max(1, int(round(scale * 2))))
    return tw + 4, th + base + 4, base


def draw_text(img: np.ndarray, text: str, xy: tuple[float, float], color, scale: float = 0.5) -> None:
    """Draw ``text`` on one line on a dark box with its top-left at ``xy``."""
    w, h, base = _text_size(text, scale)
    x, y = int(xy[0]), int(xy[1])
    cv2.rectangle(img, (x, y), (x + w, y + h), style.LABEL_BACKGROUND, -1)
    cv2.putText(img, text, (x + 2, y + h - base - 2), FONT, scale, _rgb(color), max(1, int(round(scale * 2))),
                cv2.LINE_AA)


class Labels:
    """Single-line labels placed without overlap: each tries above, below, right and left of its
    box and is left out when all four are taken (a slide never shows a label over a label)."""

    def __init__(self, img: np.ndarray, scale: float):
        self.img, self.scale = img, scale
        self.placed: list[tuple[int, int, int, int]] = []

    def _free(self, r: tuple[int, int, int, int]) -> bool:
        return all(r[2] <= p[0] or r[0] >= p[2] or r[3] <= p[1] or r[1] >= p[3] for p in self.placed)

    def add(self, text: str, box: np.ndarray, color) -> bool:
        """Place ``text`` next to ``box`` (x0, y0, x1, y1 in ``img`` pixels); False when no room."""
        w, h, _ = _text_size(text, self.scale)
        x0, y0, x1, y1 = (float(v) for v in box)
        H, W = self.img.shape[:2]
        for x, y in ((x0, y0 - h - 1), (x0, y1 + 1), (x1 + 2, y0), (x0 - w - 2, y0)):
            x, y = int(np.clip(x, 0, max(0, W - w))), int(np.clip(y, 0, max(0, H - h)))
            r = (x, y, x + w, y + h)
            if self._free(r):
                self.placed.append(r)
                draw_text(self.img, text, (x, y), color, self.scale)
                return True
        return False


def _poly(img: np.ndarray, pts: np.ndarray, color, thickness: int) -> None:
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    if len(pts) and np.isfinite(pts).all():
        cv2.polylines(img, [np.round(pts).astype(np.int32)], True, _rgb(color), thickness, cv2.LINE_AA)


def _box_corners(b: np.ndarray) -> np.ndarray:
    x0, y0, x1, y1 = (float(v) for v in b)
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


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
        corners = mapped(_box_corners(frame.gt_boxes[k]))
        _poly(img, corners, style.MISSED, t)
        if causes is not None and style.show_label(True, labels):
            todo.append((style.missed_label(names, int(frame.gt_classes[k]), causes.get(int(k))), corners, style.MISSED))
    d = judged.detections
    for i in range(len(d)):
        hit = bool(judged.match.tp[i]) if outcomes.has_gt else None
        color = style.DETECTION if hit is None else style.HIT if hit else style.FALSE_POSITIVE
        shape = mapped(d.quads[i] if quads else _box_corners(d.boxes[i]))
        _poly(img, shape, color, t)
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


def focus_region(boxes: np.ndarray, image_size: tuple[int, int], aspect: float, margin: float = 0.35) -> np.ndarray:
    """(4,) the part of an image worth a slide: the union of (N, 4) ``boxes`` with a margin,
    widened to ``aspect`` (w / h), inside the image; the whole image when there is no box."""
    w, h = image_size
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    if not len(b):
        return np.array([0, 0, w, h], np.float64)
    x0, y0 = b[:, :2].min(0)
    x1, y1 = b[:, 2:].max(0)
    pad = margin * max(x1 - x0, y1 - y0)
    bw, bh = x1 - x0 + 2 * pad, y1 - y0 + 2 * pad
    bw, bh = max(bw, bh * aspect), max(bh, bw / aspect)
    bw, bh = min(bw, w), min(bh, h)
    cx, cy = np.clip((x0 + x1) / 2, bw / 2, w - bw / 2), np.clip((y0 + y1) / 2, bh / 2, h - bh / 2)
    return np.array([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2])


def result_boxes(result: FrameResult) -> np.ndarray:
    """(N, 4) every ground-truth sign and every detection of ours and the baseline."""
    boxes = [np.asarray(result.frame.gt_boxes, np.float64).reshape(-1, 4)]
    boxes += [np.asarray(d.boxes, np.float64).reshape(-1, 4) for d in (result.detections, result.baseline) if d is not None]
    return np.concatenate(boxes)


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
        _poly(img, (_box_corners([0, 0, *tile.size]) + o) * s + A[:2, 2], color, t)
        dets = result.tile_detections[tile.id] if result.tile_detections is not None else None
        for b, c, sc in zip(*(dets.boxes, dets.classes, dets.scores) if dets is not None else ((), (), ())):
            corners = (_box_corners(b) + o) * s + A[:2, 2]
            _poly(img, corners, style.DETECTION, t)
            if style.show_label(False, labels):
                todo.append((style.detection_label(names, int(c), float(sc)), corners))
    for text, corners in todo:
        placer.add(text, np.concatenate([corners.min(0), corners.max(0)]), style.DETECTION)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), _rgb(color), 3)
    y, x = (size[1] - h) // 2, (size[0] - w) // 2
    out[y:y + h, x:x + w] = img
    return out


def _title(panel: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((30, panel.shape[1], 3), style.CAPTION_BACKGROUND, np.uint8)
    cv2.putText(bar, text, (8, 21), FONT, 0.6, _rgb(style.TEXT), 1, cv2.LINE_AA)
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
    cv2.putText(bar, caption(result, outcomes), (10, 31), FONT, 0.9, _rgb(style.TEXT), 2, cv2.LINE_AA)
    out = np.vstack([row, bar])
    return np.ascontiguousarray(out[: out.shape[0] // 2 * 2, : out.shape[1] // 2 * 2])
