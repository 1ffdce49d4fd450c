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
            ``grid_shape`` image in which every point has its own cell (used to find connected
            regions). With voxel thinning it is about one voxel's footprint in pixels, and
            points may share a cell.
        grid_shape: (rows, cols) of that grid.
    """

    points: np.ndarray
    pixels: np.ndarray
    colors: np.ndarray
    stride: int = 1
    grid_shape: tuple[int, int] = (0, 0)

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        """``Cloud(25000 points, stride 6)``, as Open3D prints a point cloud."""
        return f"Cloud({len(self)} points, stride {self.stride})"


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
    x = (u.astype(np.float32) - np.float32(cx)) * (z / np.float32(fx))  # int32 - float32 would give float64
    y = (v.astype(np.float32) - np.float32(cy)) * (z / np.float32(fy))
    grid_stride = s
    if params.voxel_size > 0 and len(z):
        keep = _one_per_voxel(x, y, z, params.voxel_size)
        x, y, z, u, v = x[keep], y[keep], z[keep], u[keep], v[keep]
        # Voxel thinning spreads the points over the pixel grid; a grid of about one voxel's
        # footprint keeps neighbouring points in neighbouring cells (for the region split).
        footprint = fx * params.voxel_size / float(np.median(z))
        grid_stride = max(s, int(round(footprint)))
        grid_shape = ((h - 1) // grid_stride + 1, (w - 1) // grid_stride + 1)
    points = np.stack([x, y, z], axis=1)
    pixels = np.stack([u, v], axis=1)
    colors = rgb[pixels[:, 1], pixels[:, 0]] if len(pixels) else np.zeros((0, 3), np.uint8)
    return Cloud(points=points, pixels=pixels, colors=np.ascontiguousarray(colors, np.uint8),
                 stride=grid_stride, grid_shape=(int(grid_shape[0]), int(grid_shape[1])))


def _one_per_voxel(x: np.ndarray, y: np.ndarray, z: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (sorted) of the first point in each occupied voxel of side ``voxel``; x, y, z (N,)."""
    cells = [np.floor(c / np.float32(voxel)).astype(np.int64) for c in (x, y, z)]
    cells = [c - c.min() for c in cells]  # 1-D reductions: far faster than along axis 0 of (N, 3)
    dims = np.array([int(c.max()) + 1 for c in cells], np.int64)
    keys = (cells[0] * dims[1] + cells[1]) * dims[2] + cells[2]
    if dims.prod() >= 2**31:
        _, first = np.unique(keys, return_index=True)
        return np.sort(first)
    # Voxel key in the high 32 bits, point index in the low: one plain (SIMD) sort of int64 puts
    # each voxel's first point at the start of its run. Four times faster than np.unique's argsort.
    packed = (keys << 32) | np.arange(len(keys), dtype=np.int64)
    packed.sort()
    voxel_of = packed >> 32
    starts = np.empty(len(packed), bool)
    starts[0] = True
    np.not_equal(voxel_of[1:], voxel_of[:-1], out=starts[1:])
    return np.sort(packed[starts] & 0xFFFFFFFF)
