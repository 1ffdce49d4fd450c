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
        stride: pixel stride of the sampling grid: ``pixels // stride`` indexes a
            ``grid_shape`` image in which every point has its own cell (used to find connected regions).
        grid_shape: (rows, cols) of that grid.
    """

    points: np.ndarray
    pixels: np.ndarray
    colors: np.ndarray
    stride: int = 1
    grid_shape: tuple[int, int] = (0, 0)

    def __len__(self) -> int:
        return len(self.points)


def backproject(depth: np.ndarray, K: np.ndarray, rgb: np.ndarray, params: CloudParams) -> Cloud:
    """Back-project valid depth pixels on a ``stride`` grid, optionally thinned to one point per voxel.

    Args:
        depth: (H, W) float32 metres, 0 = missing (NaN and inf count as missing too).
        K: (3, 3) intrinsics.
        rgb: (H, W, 3) uint8.
        params: stride, voxel size and depth range.

    Returns:
        A :class:`Cloud` of N points (N = 0 when no pixel has a depth in range).
    """
    s = int(params.stride)
    h, w = depth.shape[:2]
    sub = depth[::s, ::s]
    grid_shape = sub.shape
    with np.errstate(invalid="ignore"):
        valid = (sub >= params.depth_min) & (sub <= params.depth_max) & (sub > 0)  # NaN compares False
    rows, cols = np.nonzero(valid)
    z = sub[rows, cols].astype(np.float32)
    u = (cols * s).astype(np.int32)
    v = (rows * s).astype(np.int32)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    points = np.empty((len(z), 3), np.float32)
    points[:, 0] = (u - cx) * (z / fx)
    points[:, 1] = (v - cy) * (z / fy)
    points[:, 2] = z
    pixels = np.stack([u, v], axis=1)
    if params.voxel_size > 0 and len(points):
        keep = _one_per_voxel(points, params.voxel_size)
        points, pixels = points[keep], pixels[keep]
    colors = rgb[pixels[:, 1], pixels[:, 0]] if len(pixels) else np.zeros((0, 3), np.uint8)
    return Cloud(points=points, pixels=pixels, colors=np.ascontiguousarray(colors, np.uint8),
                 stride=s, grid_shape=(int(grid_shape[0]), int(grid_shape[1])))


def _one_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (sorted) of the first point in each occupied voxel of side ``voxel``; points (N, 3)."""
    cells = np.floor(points / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, first = np.unique(keys, return_index=True)
    return np.sort(first)
