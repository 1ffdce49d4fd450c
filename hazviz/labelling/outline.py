"""A sign's outline in the camera image, and the boxes it is drawn and shown as.

The outline of a label is the four tips of a diamond placard, top, right, bottom, left, in camera
pixels: the ``segmentation`` of the dataset format, whose axis-aligned box is the COCO ``bbox``.
A diamond's tips are the midpoints of the edges of its upright box, so a box drawn around the
sign in a rectified view, where the sign is upright and square, maps to the exact projected
tips through the inverse of the plane's homography, however skewed the sign is in the camera
image. A box drawn in the camera image (where no plane was found) gives its own edge midpoints.

Pixels follow :mod:`hazviz.geometry.homography`: (0, 0) is the centre of the top-left pixel.
"""

from __future__ import annotations

import numpy as np

from hazviz.detect.boxes import box_iou
from hazviz.detect.merge import box_tips
from hazviz.geometry.homography import apply_homography, dlt_homography, homogeneous_w

_UNIT_CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
_UNIT_TIPS = np.array([[0.5, 0.0], [1.0, 0.5], [0.5, 1.0], [0.0, 0.5]])


def box_outline(box: np.ndarray) -> np.ndarray:
    """(4,) ``x0, y0, x1, y1`` -> (4, 2) float64 tips of the diamond it holds: top, right, bottom, left."""
    return box_tips(np.asarray(box, np.float64).reshape(1, 4))[0]


def outline_from_view_box(H: np.ndarray, box: np.ndarray) -> np.ndarray:
    """A box drawn in a rectified view -> (4, 2) the sign's tips in camera pixels.

    Args:
        H: (3, 3) camera pixel -> view pixel (:attr:`~hazviz.geometry.viewpoint.VirtualView.H`).
        box: (4,) ``x0, y0, x1, y1`` in view pixels.
    """
    return apply_homography(np.linalg.inv(np.asarray(H, np.float64)), box_outline(box))


def outline_from_quad(quad: np.ndarray) -> np.ndarray:
    """A detection's quadrilateral (the corners TL, TR, BR, BL of its tile box, back-projected)
    -> (4, 2) the tips: the edge midpoints of the tile box, mapped by the homography that takes
    the box's corners to ``quad``. The midpoints of the quadrilateral's own edges would be off
    under perspective."""
    quad = np.asarray(quad, np.float64).reshape(4, 2)
    return apply_homography(dlt_homography(_UNIT_CORNERS, quad), _UNIT_TIPS)


def outline_in_view(H: np.ndarray, outline: np.ndarray) -> np.ndarray | None:
    """(4, 2) camera-pixel tips -> (4, 2) view pixels; None when a tip lies behind the view's camera."""
    outline = np.asarray(outline, np.float64).reshape(-1, 2)
    if np.any(homogeneous_w(H, outline) <= 0):
        return None
    return apply_homography(H, outline)


def outline_box(outline: np.ndarray) -> np.ndarray:
    """(P, 2) points -> (4,) their axis-aligned box ``x0, y0, x1, y1``."""
    p = np.asarray(outline, np.float64).reshape(-1, 2)
    return np.concatenate([p.min(0), p.max(0)])


def view_box(H: np.ndarray | None, outline: np.ndarray) -> np.ndarray | None:
    """(4,) the box a label is shown as in a view (``H``: camera -> view; None: the camera image
    itself); None when the label cannot be seen from that view."""
    shown = outline if H is None else outline_in_view(H, outline)
    return None if shown is None else outline_box(shown)


def coco_bbox(outline: np.ndarray, size: tuple[int, int]) -> list[float] | None:
    """``[x, y, w, h]`` of the tips, clipped to the (width, height) image; None when nothing of the
    sign is inside it."""
    x0, y0, x1, y1 = outline_box(outline)
    w, h = size
    x0, y0, x1, y1 = max(x0, 0.0), max(y0, 0.0), min(x1, float(w)), min(y1, float(h))
    if x1 - x0 <= 0 or y1 - y0 <= 0:
        return None
    return [x0, y0, x1 - x0, y1 - y0]


def nudged(outline: np.ndarray, H: np.ndarray | None, delta: tuple[float, float, float, float]) -> np.ndarray:
    """The outline after its box in a view moved by ``delta`` = (dx0, dy0, dx1, dy1) view pixels
    (a move adds the same to both corners; a resize to one). ``H``: camera -> view, None for the
    camera image. A box never turns inside out: each side stays at least 2 px long."""
    box = view_box(H, outline)
    if box is None:
        return np.asarray(outline, np.float64)
    new = box + np.asarray(delta, np.float64)
    if new[2] - new[0] < 2 or new[3] - new[1] < 2:
        return np.asarray(outline, np.float64)
    return box_outline(new) if H is None else outline_from_view_box(H, new)


def outline_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of the axis-aligned boxes of two (P, 2) outlines."""
    return float(box_iou(outline_box(a)[None], outline_box(b)[None])[0, 0])
