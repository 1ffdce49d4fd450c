"""Real-like sensor depth for the tests, made from the renderer's exact depth (:mod:`scenes`).

What a Kinect-style structured-light camera does to depth, each step optional:

* disparity quantisation: the sensor measures disparity d = f b / z in steps of ``q`` pixels, so
  depth comes in steps dz = z^2 q / (f b) that grow with distance (``q = 1/3`` px at f 525 px and
  b 7.5 cm is a 7.8 mm step at 1 m, 12.5 cm at 4 m);
* disparity noise before the quantisation;
* holes: on dark print (the projector's pattern is not seen on black ink), in a band along depth
  edges (the projector's shadow and mixed pixels), and random speckle;
* invalid markers as a TUM / OpenNI recording stores them: 0 for no return, 65535 beyond range.

The result is 16-bit depth at 5000 units per metre, read back by the readers' own
:func:`hazviz.data.depth_values.raw_depth_metres`.
"""

from __future__ import annotations

import cv2
import numpy as np

from hazviz.data.depth_values import raw_depth_metres

UNITS_PER_METRE = 5000.0
KINECT_F = 525.0
KINECT_BASELINE_M = 0.075
KINECT_SIZE = (640, 480)


def kinect_intrinsics() -> np.ndarray:
    return np.array([[KINECT_F, 0, 319.5], [0, KINECT_F, 239.5], [0, 0, 1]], np.float64)


def step_at_1m(q_px: float, f: float = KINECT_F, baseline: float = KINECT_BASELINE_M) -> float:
    """The depth step at 1 m of a sensor quantising disparity in steps of ``q_px``: q / (f b)."""
    return q_px / (f * baseline)


def kinect_raw(depth: np.ndarray, rgb: np.ndarray, *, q_px: float = 1 / 3, noise_px: float = 0.05,
               dark_below: int = 45, edge_band_px: int = 3, speckle: float = 0.01, max_range_m: float = 6.0,
               f: float = KINECT_F, baseline: float = KINECT_BASELINE_M, seed: int = 0) -> np.ndarray:
    """(H, W) uint16 raw depth (5000 per metre, 0 = no return, 65535 = beyond range) of a sensor
    seeing the exact ``depth`` (H, W) float32 metres (0 = nothing) and ``rgb`` (H, W, 3) uint8."""
    rng = np.random.default_rng(seed)
    seen = depth > 0
    disparity = np.where(seen, f * baseline / np.where(seen, depth, 1.0), 0.0)
    disparity = disparity + rng.normal(0.0, noise_px, depth.shape) * seen
    if q_px > 0:
        disparity = np.round(disparity / q_px) * q_px
    with np.errstate(divide="ignore"):
        z = np.where(disparity > 0, f * baseline / np.maximum(disparity, 1e-9), 0.0)
    raw = np.clip(np.round(z * UNITS_PER_METRE), 0, 65534).astype(np.uint16)
    raw[seen & (z > max_range_m)] = 65535
    hole = ~seen
    if dark_below > 0:
        hole |= cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) < dark_below
    if edge_band_px > 0:
        hole |= cv2.dilate(_depth_edges(depth).astype(np.uint8), np.ones((2 * edge_band_px + 1,) * 2, np.uint8)) > 0
    hole |= rng.random(depth.shape) < speckle
    raw[hole & (raw != 65535)] = 0
    return raw


def kinect_depth(depth: np.ndarray, rgb: np.ndarray, **kw) -> np.ndarray:
    """:func:`kinect_raw` read back as the readers do: (H, W) float32 metres, 0 where no measurement."""
    return raw_depth_metres(kinect_raw(depth, rgb, **kw), UNITS_PER_METRE)


def _depth_edges(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool where neighbouring depths differ by more than 5 % (occlusion boundaries)."""
    edges = np.zeros(depth.shape, bool)
    for dy, dx in ((0, 1), (1, 0)):
        a, b = depth[:depth.shape[0] - dy, :depth.shape[1] - dx], depth[dy:, dx:]
        jump = np.abs(a - b) > 0.05 * np.maximum(np.minimum(a, b), 1e-3)
        edges[:edges.shape[0] - dy, :edges.shape[1] - dx] |= jump
        edges[dy:, dx:] |= jump
    return edges
