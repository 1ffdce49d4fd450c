"""Iterative RANSAC plane extraction with the paper's loop semantics.

The loop peels the best plane off the remaining points while more than ``(1 - preserve_ratio)``
of the cloud remains and fewer than ``max_planes`` planes were accepted. A peeled plane that is
ground or ceiling (``|n . up| >= ground_threshold``) is kept as rejected; the others are split into connected regions of the image, so two boards at the same depth stay
two planes, and each region large enough becomes a plane of its own.

RANSAC is our own vectorised numpy version: every hypothesis is scored at once on a small
random subsample, the best ones on a larger one, the last few on (nearly) all points, and the
winner is refitted by least squares. It runs from ``numpy.random.default_rng(seed)``, so it is
deterministic, unlike Open3D's legacy ``segment_plane`` under two OpenMP threads; it is also
several times faster than Open3D's on the same cloud (``examples/bench_geometry.py --open3d``).

"Up" comes from the scene where it can (``PlaneParams.up``): the frame's gravity (an IMU) when the
source provides one, else the floor, the first large peeled plane whose normal lies within
:data:`FLOOR_MAX_TILT_DEG` of the camera's -y and that lies below the camera; planes accepted
before the floor was found are judged again against it. Without either, up is the camera's -y.
:attr:`PlaneSet.up_source` says which rule gave it.

Noise puts a share of a surface's points just beyond the threshold; they are peeled with it
(see :func:`_noise_residue`) instead of coming back as a ghost plane.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from hazviz.geometry.cloud import Cloud
from hazviz.params import PlaneParams

UP = np.array([0.0, -1.0, 0.0])  # the camera's -y axis (OpenCV frame: y points down)
# A floor seen by a camera pitched 35 degrees down and rolled 25 degrees is 42 degrees off its -y.
FLOOR_MAX_TILT_DEG = 50.0
FLOOR_MIN_INLIERS = 4  # x min_inliers: a floor is a large plane
FLOOR_MIN_BELOW_M = 0.25  # the floor's centroid lies at least this far below the camera
# Preemptive RANSAC scoring rounds: (points sampled, hypotheses that survive the round).
SCORE_ROUNDS = ((192, 40), (1536, 4), (16384, 1))
FIT_SAMPLE = 8192  # most points a least-squares refit uses (an even subsample beyond)
RESIDUE_BAND = 2.5  # points this many thresholds off a peeled plane, inside its region, are its noise
SOR_OFFSETS = 24  # image-neighbour offsets used by the statistical outlier removal


@dataclass(frozen=True, eq=False)
class Plane:
    """One planar region.

    Attributes:
        normal: (3,) unit normal, oriented so that ``normal . centroid > 0`` (away from the camera).
        offset: d in ``normal . x + d = 0`` (negative for a plane in front of the camera).
        centroid: (3,) inlier centroid, metres.
        inliers: (M,) int64 indices into the cloud.
        polygon: (P, 3) boundary polygon on the plane, metres (convex hull of the inliers projected on it).
        rejected: None for an accepted plane, else why it was dropped (e.g. "ground").
        support: (rows, cols) bool, where the plane is seen in the image: its inliers on the cloud's
            stride grid, small holes closed (pixel (u, v) is cell (v // support_stride, u // support_stride));
            None when unknown. The convex polygon also covers what stands in front of the plane; this does not.
        support_stride: pixels per support cell.
    """

    normal: np.ndarray
    offset: float
    centroid: np.ndarray
    inliers: np.ndarray
    polygon: np.ndarray
    rejected: str | None = None
    support: np.ndarray | None = None
    support_stride: int = 1


@dataclass(frozen=True, eq=False)
class PlaneSet:
    """All planes found in a cloud, accepted and rejected.

    Attributes:
        planes: every plane, in the order RANSAC peeled them.
        labels: (N,) int32 per cloud point: index into ``planes``, or -1 for unassigned.
        reason: why no plane was accepted (None when at least one was).
        up: (3,) unit "up" in the camera frame that the ground filter used (and the virtual views use).
        up_source: where ``up`` came from: "floor" (the floor plane), "imu" (the frame's gravity) or
            "camera" (the camera's -y axis: no floor seen, or ``up = "camera"``).
        floor: index into ``planes`` of the floor that gave ``up``, else None.
    """

    planes: tuple[Plane, ...]
    labels: np.ndarray
    reason: str | None = None
    up: np.ndarray = field(default_factory=UP.copy)
    up_source: str = "camera"
    floor: int | None = None

    @property
    def accepted(self) -> list[int]:
        return [i for i, p in enumerate(self.planes) if p.rejected is None]


def find_planes(cloud: Cloud, params: PlaneParams, gravity: np.ndarray | None = None) -> PlaneSet:
    """Peel planes off ``cloud`` (N points) by iterative RANSAC.

    Never raises on degenerate input: an empty cloud, fewer than 3 points, no plane with
    ``min_inliers`` points, or every plane rejected all give a PlaneSet whose ``reason`` says why.

    Args:
        gravity: (3,) the direction of gravity in the camera frame from the frame's source (an
            IMU), used when ``params.up == "imu"``; None when the source has none.

    Returns:
        PlaneSet with ``labels`` (N,) int32.
    """
    n_points = len(cloud)
    labels = np.full(n_points, -1, np.int32)
    up, up_source = UP, "camera"
    if params.up == "imu" and gravity is not None and np.linalg.norm(gravity) > 0:
        up, up_source = -np.asarray(gravity, np.float64) / np.linalg.norm(gravity), "imu"
    if n_points == 0:
        return PlaneSet((), labels, "no valid depth in range", up, up_source)
    if n_points < 3:
        return PlaneSet((), labels, f"only {n_points} point{'s' if n_points != 1 else ''} with valid depth", up, up_source)
    points = np.ascontiguousarray(cloud.points, np.float32)
    grid = _Grid(cloud)
    rng = np.random.default_rng(params.seed)
    remaining = np.arange(n_points)
    planes: list[Plane] = []
    n_accepted, stop = 0, None
    floor: int | None = None
    seek_floor = params.up != "camera" and up_source == "camera"
    # Rejected planes do not count towards max_planes; every peel removes >= min_inliers points,
    # and the peel count is bounded too, so the loop always ends.
    for _ in range(params.max_planes + 8):
        if not (len(remaining) > (1 - params.preserve_ratio) * n_points and n_accepted < params.max_planes):
            break
        if len(remaining) < max(3, params.min_inliers):
            stop = f"{len(remaining)} points left, fewer than min_inliers={params.min_inliers}"
            break
        rest = points[remaining]
        model = _ransac(rest, params.distance_threshold, params.iterations, rng)
        if model is None:
            stop = "the remaining points are degenerate (collinear)"
            break
        # One least-squares refit on the inliers (of an even subsample) tightens the 3-point hypothesis.
        some = rest[:: max(1, len(rest) // FIT_SAMPLE)]
        normal, offset = _fit_plane(some[_distances(some, *model) <= params.distance_threshold])
        dist = _distances(rest, normal, offset)
        on_plane = dist <= params.distance_threshold
        inliers = remaining[on_plane]
        if len(inliers) < params.min_inliers:
            stop = f"the best remaining plane has {len(inliers)} inliers, fewer than min_inliers={params.min_inliers}"
            break
        remaining = remaining[~(on_plane | _noise_residue(grid, inliers, remaining, dist, params.distance_threshold))]
        if seek_floor and _is_floor(normal, offset, len(inliers), params.min_inliers):
            up, up_source, floor, seek_floor = -np.asarray(normal, np.float64), "floor", len(planes), False
            # planes accepted before the floor was seen are judged again against the true up
            for i, p in enumerate(planes):
                if p.rejected is None and _is_ground(p.normal, params.ground_threshold, up):
                    planes[i] = dataclasses.replace(p, rejected="ground")
                    n_accepted -= 1
        if _is_ground(normal, params.ground_threshold, up):
            labels[inliers] = len(planes)
            planes.append(_make_plane(cloud, grid, inliers, normal, rejected="ground"))
            continue
        regions = _split_regions(grid, inliers, params.min_inliers) if params.split_regions else [inliers]
        for region in regions:
            if n_accepted >= params.max_planes:
                break
            if params.outlier_removal:
                region = _statistical_outliers_removed(cloud, grid, region, params.sor_neighbors, params.sor_sigma)
            if len(region) < params.min_inliers:
                continue
            normal, offset = _fit_plane(points[region])
            # Its own fit moves the plane a little: keep the inliers within the threshold of it.
            region = region[_distances(points[region], normal, offset) <= params.distance_threshold]
            if len(region) < params.min_inliers:
                continue
            # A region's own fit can turn out ground where the peeled plane as a whole was not.
            ground = _is_ground(normal, params.ground_threshold, up)
            labels[region] = len(planes)
            planes.append(_make_plane(cloud, grid, region, normal, rejected="ground" if ground else None))
            n_accepted += not ground
    reason = None
    if n_accepted == 0:
        if planes:
            reason = f"all {len(planes)} planes rejected ({', '.join(sorted({p.rejected or '' for p in planes}))})"
        else:
            reason = stop or "no plane found"
    return PlaneSet(tuple(planes), labels, reason, up, up_source, floor)


def _is_ground(normal: np.ndarray, threshold: float, up: np.ndarray = UP) -> bool:
    return threshold < 1 and abs(float(normal @ up)) >= threshold


def _is_floor(normal: np.ndarray, offset: float, n_inliers: int, min_inliers: int) -> bool:
    """A large plane below the camera whose normal (oriented away from the camera, so down for a
    floor) is within FLOOR_MAX_TILT_DEG of the camera's y axis."""
    down = float(np.asarray(normal) @ -UP)
    # offset = -n . x on the plane: the plane's distance along its downward normal
    return (n_inliers >= FLOOR_MIN_INLIERS * min_inliers and down >= np.cos(np.radians(FLOOR_MAX_TILT_DEG))
            and -offset >= FLOOR_MIN_BELOW_M)


def _distances(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Unsigned distances (M,) float32 of (M, 3) float32 points to a plane."""
    # Written out instead of ``points @ normal``: BLAS threads thrash on a busy machine (10x slower).
    n = np.asarray(normal, np.float32)
    return np.abs(points[:, 0] * n[0] + points[:, 1] * n[1] + points[:, 2] * n[2] + np.float32(offset))


def _inlier_counts(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray, threshold: float) -> np.ndarray:
    """Inliers (P,) of each of P planes among (M, 3) points; in place and without BLAS (see :func:`_distances`)."""
    n = normals.T
    d = points[:, 0:1] * n[0]
    d += points[:, 1:2] * n[1]
    d += points[:, 2:3] * n[2]
    d += offsets
    np.abs(d, out=d)
    return np.count_nonzero(d <= threshold, axis=0)


def _ransac(points: np.ndarray, threshold: float, iterations: int, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """Best plane ``(normal (3,), offset)`` through (M, 3) float32 points, or None if all samples are degenerate."""
    m = len(points)
    triples = points[rng.integers(0, m, size=(iterations, 3))].astype(np.float64)
    ab, ac = triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0]
    normals = np.cross(ab, ac)
    norms = np.linalg.norm(normals, axis=1)
    # Degenerate samples: repeated or (nearly) collinear points, sin(angle at a) < 1e-3.
    ok = norms > 1e-3 * np.linalg.norm(ab, axis=1) * np.linalg.norm(ac, axis=1) + 1e-15
    if not ok.any():
        return None
    normals = (normals[ok] / norms[ok, None]).astype(np.float32)
    offsets = -np.einsum("ij,ij->i", normals, triples[ok, 0].astype(np.float32))
    # Preemptive scoring: every hypothesis on a few points, the best ones on more, the last few on
    # (up to the last round's size of) all. Each round's sample comes from the seeded generator.
    keep = np.arange(len(normals))
    for size, survivors in SCORE_ROUNDS:
        sample = points[rng.choice(m, size, replace=False)] if m > size else points
        counts = np.zeros(len(keep), np.int64)
        chunk = max(1, 2_000_000 // len(sample))  # bounds the (sample, hypotheses) matrix to ~16 MB
        for i in range(0, len(keep), chunk):
            part = keep[i:i + chunk]
            counts[i:i + chunk] = _inlier_counts(sample, normals[part], offsets[part], threshold)
        keep = keep[np.argsort(-counts, kind="stable")[:survivors]]
        if m <= size:
            break
    best = keep[0]
    return normals[best], float(offsets[best])


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through (M, 3) points, oriented away from the camera: (normal (3,) float64, offset)."""
    if len(points) > FIT_SAMPLE:
        points = points[:: len(points) // FIT_SAMPLE]
    points = points.astype(np.float64)
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, vecs = np.linalg.eigh(np.einsum("ij,ik->jk", centred, centred))
    normal = vecs[:, 0]
    if normal @ centroid < 0:
        normal = -normal
    return normal, float(-normal @ centroid)


def _make_plane(cloud: Cloud, grid: _Grid, inliers: np.ndarray, normal: np.ndarray, rejected: str | None = None) -> Plane:
    centroid = cloud.points[inliers].mean(axis=0).astype(np.float64)  # float32 pairwise sums are exact enough
    support, on_outline = _support(grid, inliers)
    # The hull's vertices lie on the region's outline in the image, so only those points are hulled.
    outline = cloud.points[on_outline].astype(np.float64)
    return Plane(normal=normal, offset=float(-normal @ centroid), centroid=centroid, inliers=inliers,
                 polygon=_hull_polygon(outline, normal, centroid), rejected=rejected,
                 support=support, support_stride=cloud.stride)


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,) spanning the plane: e1 = camera x projected on it (or z when n ~ x), e2 = n x e1."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = ref - (ref @ normal) * normal
    e1 /= np.linalg.norm(e1)
    return e1, _cross(normal, e1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for two (3,) vectors (np.cross costs ~20 us of overhead per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _hull_polygon(points: np.ndarray, normal: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """Convex hull (P, 3) of (M, 3) points projected onto the plane through ``centroid``."""
    e1, e2 = plane_basis(normal)
    uv = np.einsum("ij,kj->ik", points - centroid, np.stack([e1, e2]))
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    return centroid + hull[:, :1] * e1 + hull[:, 1:] * e2


class _Grid:
    """Each cloud point's cell on the stride grid, computed once per :func:`find_planes`."""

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


def _support(grid: _Grid, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the points ``idx`` (M,) are on the grid, holes closed: (support (rows, cols) bool,
    the points of ``idx`` on its outline, i.e. whose cell has an empty 8-neighbour)."""
    mask, rows, cols = grid.mask(idx)
    kernel = np.ones((3, 3), np.uint8)
    # Closing first, so the holes that dropouts and noise leave inside do not count as outline.
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel) | mask
    inner = cv2.erode(closed, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    edge = inner[rows, cols] == 0
    return closed.astype(bool), (idx[edge] if edge.sum() >= 3 else idx)


def _noise_residue(grid: _Grid, inliers: np.ndarray, candidates: np.ndarray, dist: np.ndarray,
                   threshold: float) -> np.ndarray:
    """Mask (K,) of the ``candidates`` (K,) that are depth noise of the plane just peeled.

    Noise puts a share of a surface's points just beyond the threshold, scattered among its
    inliers; left in the pool they come back as a ghost plane. They are the points within
    RESIDUE_BAND thresholds whose grid cell lies inside the closed inlier mask. A board in front
    of a wall sits in a hole of the wall's mask too big to close, so it stays.
    """
    near = (dist > threshold) & (dist <= RESIDUE_BAND * threshold)
    if not near.any():
        return near
    mask, _, _ = grid.mask(inliers)
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    idx = candidates[near]
    near[near] = closed[grid.rows[idx], grid.cols[idx]] > 0
    return near


def _split_regions(grid: _Grid, inliers: np.ndarray, min_size: int = 1) -> list[np.ndarray]:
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


def _statistical_outliers_removed(cloud: Cloud, grid: _Grid, idx: np.ndarray, neighbors: int, sigma: float) -> np.ndarray:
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
