"""Depth image -> point cloud in the camera frame (OpenCV: x right, y down, z forward)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hazviz.params import CloudParams


@dataclass(frozen=True, eq=False)
class Cloud:
    """A down-sampled point cloud that remembers where each point came from.

    Attributes:
        points: (N, 3) float32 metres, camera frame.
        pixels: (N, 2) int32 ``(u, v)`` pixel each point was back-projected from.
        colors: (N, 3) uint8 RGB of that pixel.
    """

    points: np.ndarray
    pixels: np.ndarray
    colors: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def backproject(depth: np.ndarray, K: np.ndarray, rgb: np.ndarray, params: CloudParams) -> Cloud:
    """Back-project valid depth pixels.

    Args:
        depth: (H, W) float32 metres, 0 = missing.
        K: (3, 3) intrinsics.
        rgb: (H, W, 3) uint8.
        params: stride, voxel size and depth range.
    """
    raise NotImplementedError  # implemented in the foundation issue
