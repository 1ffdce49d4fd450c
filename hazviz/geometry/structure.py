"""Image structure: where a sign's edges can be, measured once for the tile budget and the plane budget.

The measure is the image's gradient energy at a quarter of its size (:func:`structure_map`), taken
beyond the plane's own texture (:func:`structure_excess`: above its median on the plane), with the
seams where two planes meet removed (:func:`between_planes`): bare wall, floor or sky carry none;
a sign, a label or a cable does.
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

STRUCTURE_SCALE = 4  # the structure map is the gradient energy of the image at 1/4 size


def structure_map(rgb: np.ndarray) -> np.ndarray:
    """(H / 4, W / 4) float32 gradient energy of ``rgb`` (H, W, 3) uint8: the mean absolute grey-level
    step per pixel at a quarter of the size, box-averaged over 3x3 cells (12 original px), so that
    sensor noise averages out and a sign's edges stand out from bare wall."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    h, w = grey.shape
    small = cv2.resize(grey, (max(1, w // STRUCTURE_SCALE), max(1, h // STRUCTURE_SCALE)),
                       interpolation=cv2.INTER_AREA).astype(np.float32)
    gx = cv2.Sobel(small, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(small, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    return cv2.blur(np.abs(gx) + np.abs(gy), (3, 3))


def structure_excess(energy: np.ndarray, on_plane: np.ndarray) -> np.ndarray:
    """Structure beyond a plane's own texture: ``energy`` (any shape) minus its median where
    ``on_plane`` (same shape, bool), clipped at 0; the plain energy when no sample is on the plane."""
    base = np.median(energy[on_plane]) if on_plane.any() else 0.0
    return np.clip(energy - base, 0, None)


def between_planes(surfaces: Sequence[tuple[np.ndarray | None, int]], shape: tuple[int, int],
                   reach_px: float = 24.0) -> np.ndarray:
    """(h, w) bool at the structure map's size: within ``reach_px`` original pixels of two different
    planes' supports (a seam between planes, gaps of unmeasured depth between them included).

    ``surfaces`` are ``(support, stride)`` pairs (see :attr:`~hazviz.geometry.planes.Plane.support`)."""
    masks = [(m, s) for m, s in surfaces if m is not None and m.any()]
    out = np.zeros(shape, bool)
    if len(masks) < 2:
        return out
    count = np.zeros(shape, np.int32)
    for m, s in masks:
        # the support at the structure map's scale, then grown by the reach
        up = cv2.resize(m.astype(np.uint8), None, fx=s / STRUCTURE_SCALE, fy=s / STRUCTURE_SCALE,
                        interpolation=cv2.INTER_NEAREST)[:shape[0], :shape[1]]
        k = 2 * int(np.ceil(reach_px / STRUCTURE_SCALE)) + 1
        grown = cv2.dilate(up, np.ones((k, k), np.uint8))
        count[:grown.shape[0], :grown.shape[1]] += grown
    return count >= 2
