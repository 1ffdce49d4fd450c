"""What a depth image's values mean: metres, or one of the markers sensors write for "no measurement".

Every reader turns its raw depth into (H, W) float32 metres through these two functions, so that a
marker never becomes a distance: a 16-bit 0 ("no return") and 65535 (the saturated value that
Kinect-style drivers write for "too far", "too near" or "unknown"; TUM recordings hold it, and at
5000 units per metre it would read as 13.1 m), and a float NaN, infinity, zero or negative value.
0 stands for all of them downstream.
"""

from __future__ import annotations

import numpy as np

INVALID_RAW = (0, 65535)  # 16-bit depth values that are markers, never distances


def raw_depth_metres(raw: np.ndarray, units_per_metre: float) -> np.ndarray:
    """(H, W) unsigned-integer depth in ``1 / units_per_metre`` metres -> (H, W) float32 metres,
    0 where the raw value is an :data:`INVALID_RAW` marker."""
    metres = raw.astype(np.float32) / np.float32(units_per_metre)
    metres[np.isin(raw, INVALID_RAW)] = 0
    return metres


def clean_metres(depth: np.ndarray) -> np.ndarray:
    """(H, W) float depth in metres -> (H, W) float32 with NaN, infinities and values <= 0 set to 0."""
    depth = np.asarray(depth, np.float32)
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(0)).astype(np.float32, copy=False)
