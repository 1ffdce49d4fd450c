"""What the recording draws as images of its own over the camera's: the transparent overlay of
labels and badges, the no-depth mask, the depth's colour bar, and the text of an empty view slot.

They are PNGs (transparent where nothing is drawn), or JPEGs encoded once, placed in their 2D
space by a Transform3D, drawn above the outlines (:data:`DRAW_ORDER`).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import cv2
import numpy as np
import rerun as rr

from hazviz.viz import style
from hazviz.viz.canvas_draw import Rect, draw_text, label_px, text_size
from hazviz.viz.recording.jpeg import JPEG_QUALITY, jpeg
from hazviz.viz.recording.paths import DEPTH_LEGEND

# --- what is drawn above what on the original image: nothing hides an error ------------------------
DRAW_ORDER = {"hits": 20.0, "false_positives": 22.0, "missed": 24.0, "anchors": 26.0, "overlay": 30.0}
OUTLINE_RADIUS = 2.0        # px of the outcome outlines
LABEL_FRACTION = 0.035      # label text height, of the height of the region the before/after pair shows


# Flat colour on transparency compresses as well without PNG's row filters, at half the encoding time.
# OpenCV 4.10 has no option to turn them off, and writes them.
PNG_OPTIONS = [cv2.IMWRITE_PNG_COMPRESSION, 1] + (
    [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE] if hasattr(cv2, "IMWRITE_PNG_FILTER") else [])


def png(rgba: np.ndarray, draw_order: float) -> rr.EncodedImage:
    """(H, W, 4) uint8 RGBA -> a PNG (transparent where alpha is 0) drawn at ``draw_order``."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA), PNG_OPTIONS)
    if not ok:
        raise ValueError("PNG encoding failed")
    return rr.EncodedImage(contents=buf.tobytes(), media_type=rr.MediaType.PNG, draw_order=draw_order)


def drawn_region(rgba: np.ndarray, rects: Sequence[Rect] | None = None) -> Rect:
    """(x0, y0, x1, y1) the part of a transparent (H, W, 4) overlay that holds what was drawn: the
    union of the ``rects`` drawn (clipped to the overlay), else of its pixels that are not
    transparent; one pixel at the top-left when nothing was."""
    if rects is None:
        alpha = rgba[..., 3]
        rows, cols = np.flatnonzero(alpha.any(1)), np.flatnonzero(alpha.any(0))
        if not len(rows):
            return (0, 0, 1, 1)
        return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
    h, w = rgba.shape[:2]
    boxes = np.clip(np.asarray(rects, np.int64).reshape(-1, 4), 0, [w, h, w, h])
    boxes = boxes[(boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])]
    if not len(boxes):
        return (0, 0, 1, 1)
    return (int(boxes[:, 0].min()), int(boxes[:, 1].min()), int(boxes[:, 2].max()), int(boxes[:, 3].max()))


def log_overlay(rec: rr.RecordingStream, path: str, rgba: np.ndarray, origin: tuple[int, int] = (0, 0),
                drawn: Sequence[Rect] | None = None) -> None:
    """The drawn part (:func:`drawn_region` of the ``drawn`` rectangles) of a transparent (H, W, 4)
    overlay whose top-left lies at ``origin`` of the image, shifted to where it was drawn (a
    whole-image PNG costs more to encode than the rest of a frame)."""
    x0, y0, x1, y1 = drawn_region(rgba, drawn)
    rec.log(path, rr.Transform3D(translation=(float(x0 + origin[0]), float(y0 + origin[1]), 0.0)),
            png(np.ascontiguousarray(rgba[y0:y1, x0:x1]), DRAW_ORDER["overlay"]))


LEGEND_SIZE = (640, 80)  # px of the depth colour bar image


def depth_legend(depth_range: tuple[float, float], size: tuple[int, int] = LEGEND_SIZE) -> np.ndarray:
    """(h, w, 3) RGB the depth view's colour bar: turbo from near (left) to far (right) as rerun
    maps it, ticks in metres, and a black swatch for pixels without depth."""
    w, h = size
    lo, hi = (float(v) for v in depth_range)
    img = np.full((h, w, 3), style.CAPTION_BACKGROUND, np.uint8)
    px = max(11, h // 5)
    swatch = text_size("no depth", px)[0] + 4
    x0, x1, y0, y1 = 10, w - swatch - 24, 6, h // 2
    ramp = cv2.applyColorMap(np.linspace(0, 255, x1 - x0).astype(np.uint8)[None], cv2.COLORMAP_TURBO)
    img[y0:y1, x0:x1] = cv2.cvtColor(ramp, cv2.COLOR_BGR2RGB)
    sx0 = x1 + 20
    img[y0:y1, sx0:w - 8] = 0
    cv2.rectangle(img, (sx0, y0), (w - 9, y1 - 1), style.TEXT, 1)
    ticks = np.unique(np.round(np.linspace(lo, hi, 5), 1))
    for t in ticks:
        x = int(round(x0 + (t - lo) / max(hi - lo, 1e-9) * (x1 - x0 - 1)))
        cv2.line(img, (x, y1), (x, y1 + 4), style.TEXT, 1)
        text = f"{t:g} m" + (" near" if t == ticks[0] else " far" if t == ticks[-1] else "")
        tw = text_size(text, px)[0]
        draw_text(img, text, (int(np.clip(x - tw / 2, 0, x1 - tw)), y1 + 5), style.TEXT, px)
    draw_text(img, "no depth", (sx0 - 2, y1 + 5), style.TEXT, px)
    return img


def log_depth_legend(rec: rr.RecordingStream, depth_range: tuple[float, float]) -> None:
    """The depth colour bar for ``depth_range`` (m), at :data:`~.paths.DEPTH_LEGEND`: static, so
    every frame shows it whatever order the frames were logged in (a new range replaces it)."""
    rec.log(DEPTH_LEGEND, rr.Image(depth_legend(depth_range)), static=True)


@lru_cache(maxsize=32)
def empty_slot_jpeg(canvas: tuple[int, int], why: str) -> rr.EncodedImage:
    """:func:`empty_slot_image`, encoded once per canvas and text (it is logged every frame the slot is empty)."""
    return jpeg(empty_slot_image(canvas, why), JPEG_QUALITY)


def empty_slot_image(canvas: tuple[int, int], why: str) -> np.ndarray:
    """(h, w, 3) a dark canvas that says ``why`` it is empty, in the middle, large enough to read."""
    w, h = canvas
    img = np.full((h, w, 3), style.CAPTION_BACKGROUND, np.uint8)
    px = label_px(h, 0.06, 12)
    while px > 10 and text_size(why, px)[0] > w - 16:
        px -= 1
    tw, th = text_size(why, px)
    draw_text(img, why, ((w - tw) / 2, (h - th) / 2), style.TEXT, px)
    return img

