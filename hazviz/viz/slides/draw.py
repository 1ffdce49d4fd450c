"""OpenCV drawing in the visual language of :mod:`hazviz.viz.style`: text on a dark box, labels
placed without overlap, polygons; for the slides and the panel's tile preview."""

from __future__ import annotations

import cv2
import numpy as np

from hazviz.detect.boxes import box_corners
from hazviz.viz import style

FONT = cv2.FONT_HERSHEY_SIMPLEX


def rgb(color) -> tuple[int, int, int]:
    """A colour as the int triple OpenCV draws with."""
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
    cv2.putText(img, text, (x + 2, y + h - base - 2), FONT, scale, rgb(color), max(1, int(round(scale * 2))),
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


def polyline(img: np.ndarray, pts: np.ndarray, color, thickness: int) -> None:
    """Draw the closed (P, 2) polygon ``pts`` on ``img``; nothing when a point is not finite."""
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    if len(pts) and np.isfinite(pts).all():
        cv2.polylines(img, [np.round(pts).astype(np.int32)], True, rgb(color), thickness, cv2.LINE_AA)


def box_outline(box) -> np.ndarray:
    """(4,) ``x0, y0, x1, y1`` -> (4, 2) float64 corners TL, TR, BR, BL."""
    return box_corners(np.asarray(box, np.float64).reshape(1, 4), np.float64)[0]
