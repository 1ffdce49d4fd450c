"""Where a plane's points lie in the image: the cloud's stride grid, a plane's support on it, the
split into connected regions, the noise residue of a peeled plane, statistical outlier removal, and
the plane's boundary polygon. Pure functions of a :class:`~hazviz.geometry.cloud.Cloud` and point
indices; :mod:`hazviz.geometry.planes` runs them.
"""

from __future__ import annotations

import cv2
import numpy as np

from hazviz.geometry.cloud import Cloud

RESIDUE_BAND = 2.5  # points this many tolerances off a peeled plane, inside its region, are its noise
SOR_OFFSETS = 24  # image-neighbour offsets used by the statistical outlier removal


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) spanning the plane: e1 = camera x projected on it (or z when n ~ x), e2 = n x e1."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = ref - (ref @ normal) * normal
    e1 /= np.linalg.norm(e1)
    return e1, _cross(normal, e1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for two (3,) vectors (np.cross costs ~20 us of overhead per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def hull_polygon(points: np.ndarray, normal: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """Convex hull (P, 3) of (M, 3) points projected onto the plane through ``centroid``."""
    e1, e2 = plane_basis(normal)
    uv = np.einsum("ij,kj->ik", points - centroid, np.stack([e1, e2]))
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    return centroid + hull[:, :1] * e1 + hull[:, 1:] * e2


class Grid:
    """Each cloud point's cell on the stride grid, computed once per frame's plane search."""

    def __init__(self, cloud: Cloud):
        self.rows = (cloud.pixels[:, 1] // cloud.stride).astype(np.intp)
        self.cols = (cloud.pixels[:, 0] // cloud.stride).astype(np.intp)
        if cloud.grid_shape[0]:
            self.shape = tuple(cloud.grid_shape)
        else:  # a Cloud built by hand: the grid its pixels span
            self.shape = (int(self.rows.max()) + 1, int(self.cols.max()) + 1) if len(self.rows) else (1, 1)

    def mask(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The points ``idx`` (M,) marked on the grid: (mask (rows, cols) uint8, rows (M,), cols (M,))."""
        rows, cols = self.rows[idx], self.cols[idx]
        mask = np.zeros(self.shape, np.uint8)
        mask[rows, cols] = 1
        return mask, rows, cols


def support_of(grid: Grid, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the points ``idx`` (M,) are on the grid, holes closed: (support (rows, cols) bool,
    the points of ``idx`` on its outline, i.e. whose cell has an empty 8-neighbour)."""
    mask, rows, cols = grid.mask(idx)
    kernel = np.ones((3, 3), np.uint8)
    # Closing first, so the holes that dropouts and noise leave inside do not count as outline.
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel) | mask
    inner = cv2.erode(closed, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    edge = inner[rows, cols] == 0
    return closed.astype(bool), (idx[edge] if edge.sum() >= 3 else idx)


def noise_residue(grid: Grid, inliers: np.ndarray, candidates: np.ndarray, dist: np.ndarray,
                  tolerance: np.ndarray) -> np.ndarray:
    """Mask (K,) of the ``candidates`` (K,) that are depth noise of the plane just peeled.

    ``dist`` (K,) are the candidates' distances to the plane, ``tolerance`` (K,) their inlier
    tolerances. Noise puts a share of a surface's points just beyond the tolerance, scattered among
    its inliers; left in the pool they come back as a ghost plane. They are the points within
    RESIDUE_BAND tolerances whose grid cell lies inside the closed inlier mask. A board in front
    of a wall sits in a hole of the wall's mask too big to close, so it stays.
    """
    near = (dist > tolerance) & (dist <= RESIDUE_BAND * tolerance)
    if not near.any():
        return near
    mask, _, _ = grid.mask(inliers)
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    idx = candidates[near]
    near[near] = closed[grid.rows[idx], grid.cols[idx]] > 0
    return near


def split_regions(grid: Grid, inliers: np.ndarray, min_size: int = 1) -> list[np.ndarray]:
    """Connected regions of at least ``min_size`` inliers in the image, largest first; each (M_i,) indices.

    A 3x3 closing bridges the holes that noise and dropouts leave; voxel-thinned clouds are
    sparser on the grid, so the closing grows with their local density on it.
    """
    mask, rows, cols = grid.mask(inliers)
    # Local density: the share of occupied cells around each occupied cell (about 1 on a full grid).
    density = float(cv2.boxFilter(mask.astype(np.float32), -1, (5, 5))[rows, cols].mean())
    gap = int(np.clip(round(1 / np.sqrt(max(density, 1e-3))), 1, 8))
    kernel = np.ones((2 * gap + 1, 2 * gap + 1), np.uint8)
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel) | mask
    n_labels, grid_labels = cv2.connectedComponents(closed, connectivity=8)
    point_labels = grid_labels[rows, cols]
    sizes = np.bincount(point_labels, minlength=n_labels)
    # Noise leaves many specks; only the regions that can become planes are gathered.
    big = [int(label) for label in np.argsort(-sizes, kind="stable") if sizes[label] >= max(1, min_size)]
    return [inliers[point_labels == label] for label in big]


def statistical_outliers_removed(cloud: Cloud, grid: Grid, idx: np.ndarray, neighbors: int, sigma: float) -> np.ndarray:
    """Statistical outlier removal on the points ``idx`` (M,) -> the kept subset, sorted.

    As Open3D's ``remove_statistical_outlier``: drop points whose mean distance to their
    neighbours exceeds the mean of that statistic by ``sigma`` standard deviations. The
    neighbours are taken on the image grid (a window holding about ``neighbors`` cells, sampled
    at SOR_OFFSETS offsets) instead of by a k-d tree, which makes it cost milliseconds.
    """
    if len(idx) < 3:
        return idx
    rows, cols = grid.rows[idx], grid.cols[idx]
    xyz = np.full(grid.shape + (3,), np.nan, np.float32)
    xyz[rows, cols] = cloud.points[idx]
    radius = max(1, int(round(np.sqrt(neighbors + 1) / 2)))
    offsets = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1) if dy or dx]
    step = max(1, len(offsets) // SOR_OFFSETS)
    pad = np.pad(xyz, ((radius, radius), (radius, radius), (0, 0)), constant_values=np.nan)
    total = np.zeros(len(idx), np.float64)
    count = np.zeros(len(idx), np.int64)
    for dy, dx in offsets[::step]:
        other = pad[rows + radius + dy, cols + radius + dx]
        dist = np.linalg.norm(other - cloud.points[idx], axis=1)
        ok = np.isfinite(dist)
        total[ok] += dist[ok]
        count += ok
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_dist = total / count
    has = count > 0
    if has.sum() < 3:
        return idx
    mu, sd = mean_dist[has].mean(), mean_dist[has].std()
    keep = has & (mean_dist <= mu + sigma * sd)
    return idx[keep]
