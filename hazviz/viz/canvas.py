"""Where things sit on a canvas, shared by the rerun recording and the slides, so both show the
same crops: the fixed canvas of a rectified view and the transform onto it, a plane's region in the
original image, and the part of an image worth showing.
"""

from __future__ import annotations

import cv2
import numpy as np

from hazviz.pipeline import FrameResult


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


PAIR_ASPECT = 1.1   # w / h of the before/after pair's region in the recording's layouts
PAIR_MARGIN = 0.12  # around the signs and detections, of the region's long side
# a viewer fits the region's height to a panel narrower than it and crops its sides: what is
# placed on the images (badges) keeps inside the middle of this aspect
PAIR_SAFE_ASPECT = 0.8


def pair_region(result: FrameResult, aspect: float = PAIR_ASPECT) -> np.ndarray:
    """(4,) the region of the original image the before/after pair shows for this frame: every sign
    and detection with a margin, at ``aspect``; where a frame's badges and labels are sized."""
    return focus_region(result_boxes(result), result.frame.size, aspect, margin=PAIR_MARGIN)


def pair_safe_region(result: FrameResult) -> np.ndarray:
    """(4,) the part of :func:`pair_region` every panel shape shows: its full height, the middle
    :data:`PAIR_SAFE_ASPECT` of its width."""
    x0, y0, x1, y1 = pair_region(result)
    half = min(x1 - x0, PAIR_SAFE_ASPECT * (y1 - y0)) / 2
    cx = (x0 + x1) / 2
    return np.array([cx - half, y0, cx + half, y1])
