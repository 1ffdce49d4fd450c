"""The annotation canvas: one view (a plane's rectified view, or the camera image) with its boxes,
drawn into the viser scene's background image, and the pointer's screen position mapped back.

viser stretches the background image over the whole 3D canvas, whatever the camera does, so a
pointer event's screen position (0..1 across the canvas) is a position in that image: drawing
the view letterboxed into an image of the canvas's own aspect keeps it undistorted, and one
affine map (view pixels -> canvas pixels) serves both drawing and reading the pointer. No 3D
camera maths is involved, and orbiting or zooming the (empty) 3D scene moves nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hazviz.data.frame import CLASS_NAMES
from hazviz.geometry.homography import apply_homography, translation
from hazviz.labelling.session import Session, View
from hazviz.viz import style
from hazviz.viz.canvas_draw import Labels, box_outline, draw_text, polyline

LABEL = style.GROUND_TRUTH          # a label is ground truth: white, as everywhere
PROPOSAL = (120, 170, 255)          # a pending proposal: light blue, no outcome hue
SELECTED = (255, 110, 255)          # the box the keys act on
MAX_CANVAS_SIDE = 1600              # px drawn at most, whatever the screen (JPEG cost per change)


@dataclass(frozen=True, eq=False)
class Layout:
    """How a view sits on the canvas.

    Attributes:
        A: (3, 3) affine, view pixels -> canvas pixels (scale, then centre the view's box).
        size: (width, height) of the canvas image.
    """

    A: np.ndarray
    size: tuple[int, int]

    @property
    def scale(self) -> float:
        return float(self.A[0, 0])

    def to_view(self, screen: tuple[float, float]) -> tuple[float, float]:
        """A screen position (0..1 across the canvas, OpenCV order) -> view pixels."""
        w, h = self.size
        x, y = apply_homography(np.linalg.inv(self.A), np.array([[screen[0] * w - 0.5, screen[1] * h - 0.5]]))[0]
        return float(x), float(y)


def canvas_size(screen: tuple[int, int]) -> tuple[int, int]:
    """(width, height) of the image drawn for a canvas of ``screen`` pixels: its aspect, at most
    :data:`MAX_CANVAS_SIDE` on its long side."""
    w, h = max(int(screen[0]), 1), max(int(screen[1]), 1)
    s = min(1.0, MAX_CANVAS_SIDE / max(w, h))
    return max(1, int(round(w * s))), max(1, int(round(h * s)))


def fit(box: np.ndarray, size: tuple[int, int], margin: float = 0.02) -> Layout:
    """The :class:`Layout` showing the view region ``box`` (x0, y0, x1, y1 view pixels) whole and
    centred on a canvas of ``size``, with a small margin."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = size
    bw, bh = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
    s = (1 - 2 * margin) * min(w / bw, h / bh)
    A = translation(w / 2 - 0.5, h / 2 - 0.5) @ np.diag([s, s, 1.0]) @ translation(-(x0 + x1) / 2, -(y0 + y1) / 2)
    return Layout(A, (w, h))


def view_region(view: View, plane_box: np.ndarray | None) -> np.ndarray:
    """(4,) the part of ``view`` worth showing: the plane's clipped box in a rectified view, the
    whole image for the camera image."""
    if view.H is None or plane_box is None:
        return np.array([-0.5, -0.5, view.size[0] - 0.5, view.size[1] - 0.5])
    return np.asarray(plane_box, np.float64)


def zoomed(region: np.ndarray, zoom: float, centre: tuple[float, float] | None = None) -> np.ndarray:
    """(4,) the part of ``region`` shown at ``zoom`` (1: all of it), centred on ``centre`` (view
    pixels; default the region's centre) and kept inside the region where it fits."""
    x0, y0, x1, y1 = (float(v) for v in region)
    if zoom <= 1:
        return np.array([x0, y0, x1, y1])
    hw, hh = (x1 - x0) / (2 * zoom), (y1 - y0) / (2 * zoom)
    cx, cy = centre if centre is not None else ((x0 + x1) / 2, (y0 + y1) / 2)
    cx, cy = min(max(cx, x0 + hw), x1 - hw), min(max(cy, y0 + hh), y1 - hh)
    return np.array([cx - hw, cy - hh, cx + hw, cy + hh])


def draw_view(rgb: np.ndarray, view: View, layout: Layout) -> np.ndarray:
    """(h, w, 3) uint8: the camera image ``rgb`` seen through ``view``, placed by ``layout``."""
    M = layout.A if view.H is None else layout.A @ view.H
    flags = cv2.INTER_AREA if layout.scale < 1 and view.H is None else cv2.INTER_LINEAR
    return cv2.warpPerspective(rgb, M, layout.size, flags=flags, borderValue=style.PREVIEW_BACKGROUND)


def draw_boxes(img: np.ndarray, session: Session, view: View, layout: Layout) -> np.ndarray:
    """Draw every label and pending proposal ``view`` shows on ``img`` (in place; returned):
    labels white with their number and class, proposals light blue with class and score, the
    selected one magenta and thick."""
    names = style.class_names(CLASS_NAMES)
    labels = Labels(img, 14)
    shown = session.boxes(view)
    shown.sort(key=lambda t: t[0] == session.selected)  # the selected box last, on top
    for sel, box in shown:
        corners = apply_homography(layout.A, box_outline(box))
        lo, hi = corners.min(0), corners.max(0)
        if hi[0] < 0 or hi[1] < 0 or lo[0] > layout.size[0] or lo[1] > layout.size[1]:
            continue  # off the canvas (zoomed in): no label pinned to its edge
        if sel.kind == "label":
            lab = session.labels.labels[sel.index]
            color, text = LABEL, f"{sel.index + 1} {style.class_label(names, lab.category)}"
        else:
            p = session.proposals[sel.index]
            color, text = PROPOSAL, f"? {style.detection_label(names, p.category, p.score)}"
        chosen = sel == session.selected
        polyline(img, corners, SELECTED if chosen else color, 3 if chosen else (2 if sel.kind == "label" else 1))
        labels.add(text, np.concatenate([corners.min(0), corners.max(0)]), SELECTED if chosen else color)
    return img


def render(base: np.ndarray, session: Session, view: View, layout: Layout, title: str) -> np.ndarray:
    """The whole canvas image: the view ``base`` (:func:`draw_view`, unchanged), its boxes and a title line."""
    img = draw_boxes(base.copy(), session, view, layout)
    draw_text(img, title, (4, img.shape[0] - 28), style.TEXT, 16)  # the bottom: notifications pin at the top
    return img
