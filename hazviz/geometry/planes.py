"""Plane extraction: iterative RANSAC peels candidate planes, then the plane budget chooses which to rectify.

The peeling takes the best plane off the remaining points while more than ``(1 - preserve_ratio)``
of the cloud remains and fewer than ``max_candidates`` candidates were gathered; each peeled plane
is split into connected regions of the image, so two boards at the same depth stay two planes, and
each region large enough is a candidate of its own. Then :mod:`hazviz.geometry.plane_budget` keeps
the ``max_planes`` candidates of the highest expected yield; horizontal planes (``|n . up| >=
ground_threshold``: floor, table top, crate lid, ceiling) are kept when their region carries
structure. With ``horizontal_prior = 0`` they are rejected as ground while peeling and do not count
towards ``max_candidates``: the paper's rule.

The inlier tolerance of each point is ``distance_threshold``, or ``step_tolerance`` depth steps of
the sensor at the point's distance where that is wider (:func:`~hazviz.geometry.ransac.point_tolerance`):
real depth is quantised in steps that grow with z^2. The step at 1 m is ``depth_step``, or read from
the frame's own depth levels (:attr:`PlaneSet.depth_step` says which it used).

"Up" comes from the scene where it can (``PlaneParams.up``): the frame's gravity (an IMU) when the
source provides one, else the floor, the first large peeled plane whose normal lies within
:data:`FLOOR_MAX_TILT_DEG` of the camera's -y and that lies below the camera; else a corner, two
large standing planes (walls, a cabinet's sides) whose normals are at least
:data:`CORNER_MIN_ANGLE_DEG` apart: walls stand upright, so up is the line they meet along, unless
that line lies within :data:`CORNER_AGREES_DEG` of the camera's -y (upright and agreeing: the
camera is level to within the corner's own noise, and its -y is the better of the two). Without
any, up is the camera's -y. :attr:`PlaneSet.up_source` says which rule gave it.

Noise puts a share of a surface's points just beyond the tolerance; they are peeled with it
(see :func:`~hazviz.geometry.plane_regions.noise_residue`) instead of coming back as a ghost plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hazviz.compat import StrEnum
from hazviz.geometry.cloud import Cloud
from hazviz.geometry.plane_budget import BudgetCandidate, PlaneRejection, PlaneYield, choose_planes, plane_yields
from hazviz.geometry.plane_regions import (Grid, hull_polygon, noise_residue, split_regions,
                                           statistical_outliers_removed, support_of)
from hazviz.geometry.ransac import FIT_SAMPLE, depth_step_from_levels, fit_plane, plane_distances, point_tolerance, ransac_plane
from hazviz.params import PlaneParams

UP = np.array([0.0, -1.0, 0.0])  # the camera's -y axis (OpenCV frame: y points down)
# A floor seen by a camera pitched 35 degrees down and rolled 25 degrees is 42 degrees off its -y.
FLOOR_MAX_TILT_DEG = 50.0
# Two standing planes closer than this to parallel meet along a line their noise turns a lot.
CORNER_MIN_ANGLE_DEG = 30.0
# A corner line this close to the camera's -y agrees with it: a wall and a board that is itself a
# degree or two off vertical turn their line by as much, so within this the camera is taken as
# level and its -y kept; a corner farther off is a tilted camera, and its line is used.
CORNER_AGREES_DEG = 2.0
FLOOR_MIN_INLIERS = 4  # x min_inliers: a floor is a large plane
FLOOR_MIN_BELOW_M = 0.25  # the floor's centroid lies at least this far below the camera
EXTRA_PEELS = 8  # peels beyond max_candidates (those that give no candidate), so the loop always ends


class NoPlaneCause(StrEnum):
    """Why a frame has no plane to rectify."""

    NO_DEPTH = "no depth"  # the cloud has fewer than 3 points with valid depth
    TOO_FEW_INLIERS = "too few inliers"  # no plane with min_inliers points
    DEGENERATE = "degenerate"  # the remaining points are collinear
    ALL_REJECTED = "all rejected"  # planes were found, and none was kept


@dataclass(frozen=True)
class NoPlane:
    """Why no plane was kept: the cause, and a sentence for people."""

    cause: NoPlaneCause
    detail: str

    @property
    def no_depth(self) -> bool:
        """The frame had (nearly) no valid depth: a sensor or reader problem, not a scene without planes."""
        return self.cause is NoPlaneCause.NO_DEPTH

    def __str__(self) -> str:
        return self.detail


@dataclass(frozen=True, eq=False)
class Plane:
    """One planar region.

    Attributes:
        normal: (3,) unit normal, oriented so that ``normal . centroid > 0`` (away from the camera).
        offset: d in ``normal . x + d = 0`` (negative for a plane in front of the camera).
        centroid: (3,) inlier centroid, metres.
        inliers: (M,) int64 indices into the cloud.
        polygon: (P, 3) boundary polygon on the plane, metres (convex hull of the inliers projected on it).
        rejected: None for a kept plane, else why it is not rectified.
        support: (rows, cols) bool, where the plane is seen in the image: its inliers on the cloud's
            stride grid, small holes closed (pixel (u, v) is cell (v // support_stride, u // support_stride));
            None when unknown. The convex polygon also covers what stands in front of the plane; this does not.
        support_stride: pixels per support cell.
        horizontal: ``|normal . up| >= ground_threshold``: a floor, table top, crate lid or ceiling.
        expected_yield: what the plane budget expected of it; None without an image to judge it by.
    """

    normal: np.ndarray
    offset: float
    centroid: np.ndarray
    inliers: np.ndarray
    polygon: np.ndarray
    rejected: PlaneRejection | None = None
    support: np.ndarray | None = None
    support_stride: int = 1
    horizontal: bool = False
    expected_yield: PlaneYield | None = None

    def __repr__(self) -> str:
        """``Plane(vertical, 20237 inliers, 2.48 m away, kept)``."""
        verdict = "kept" if self.rejected is None else f"not kept: {self.rejected}"
        return (f"Plane({'horizontal' if self.horizontal else 'vertical'}, {len(self.inliers)} inliers, "
                f"{float(np.linalg.norm(self.centroid)):.2f} m away, {verdict})")


@dataclass(frozen=True, eq=False)
class PlaneSet:
    """All candidate planes found in a cloud, kept and not.

    Attributes:
        planes: every candidate, in the order RANSAC peeled them.
        labels: (N,) int32 per cloud point: index into ``planes``, or -1 for unassigned.
        reason: why no plane was kept (None when at least one was).
        up: (3,) unit "up" in the camera frame that the horizontal rule used (and the virtual views use).
        up_source: where ``up`` came from: "floor" (the floor plane), "imu" (the frame's gravity), "walls" (a corner) or
            "camera" (the camera's -y axis: no floor seen, or ``up = "camera"``).
        floor: index into ``planes`` of the floor that gave ``up``, else None.
        depth_step: the sensor's depth step at 1 m (metres) that the inlier tolerance used.
    """

    planes: tuple[Plane, ...]
    labels: np.ndarray
    reason: NoPlane | None = None
    up: np.ndarray = field(default_factory=UP.copy)
    up_source: str = "camera"
    floor: int | None = None
    depth_step: float = 0.0

    @property
    def accepted(self) -> list[int]:
        return [i for i, p in enumerate(self.planes) if p.rejected is None]

    def __repr__(self) -> str:
        """``PlaneSet(2 of 3 planes kept, up from floor)``; :meth:`selection` says why for each."""
        why = f", no plane: {self.reason}" if self.reason else ""
        return f"PlaneSet({len(self.accepted)} of {len(self.planes)} planes kept, up from {self.up_source}{why})"

    def selection(self) -> list[str]:
        """One line per candidate: kept or why not, and what the budget expected of it."""
        lines = []
        for i, p in enumerate(self.planes):
            kind = "horizontal" if p.horizontal else "vertical"
            verdict = "kept" if p.rejected is None else f"not kept ({p.rejected})"
            why = f": {p.expected_yield.describe()}" if p.expected_yield is not None else ""
            lines.append(f"plane {i} ({kind}, {len(p.inliers)} pts) {verdict}{why}")
        return lines


@dataclass
class _Candidate:
    inliers: np.ndarray
    normal: np.ndarray
    ground: bool  # rejected as ground while peeling (horizontal_prior = 0)


@dataclass
class _Peeled:
    """The peeling's outcome: its candidates, why it stopped early (None: it ran out of budget or
    points), and the up it found."""

    candidates: list[_Candidate]
    stop: NoPlane | None
    up: np.ndarray
    up_source: str
    floor: int | None


def find_planes(cloud: Cloud, params: PlaneParams, gravity: np.ndarray | None = None,
                rgb: np.ndarray | None = None, K: np.ndarray | None = None) -> PlaneSet:
    """Peel candidate planes off ``cloud`` (N points) by iterative RANSAC and keep those the budget chooses.

    Never raises on degenerate input: an empty cloud, fewer than 3 points, no plane with
    ``min_inliers`` points, or every plane rejected all give a PlaneSet whose ``reason`` says why.

    Args:
        gravity: (3,) the direction of gravity in the camera frame from the frame's source (an
            IMU), used when ``params.up == "imu"``; None when the source has none.
        rgb: (H, W, 3) uint8 image the cloud came from, and ``K`` (3, 3) its intrinsics: the
            budget's structure and sign size. Without them horizontal planes are rejected as ground
            and the largest planes are kept.

    Returns:
        PlaneSet with ``labels`` (N,) int32.
    """
    up, up_source = _initial_up(params, gravity)
    labels = np.full(len(cloud), -1, np.int32)
    if len(cloud) < 3:
        n = len(cloud)
        detail = "no valid depth in range" if n == 0 else f"only {n} point{'s' if n != 1 else ''} with valid depth"
        return PlaneSet((), labels, NoPlane(NoPlaneCause.NO_DEPTH, detail), up, up_source)
    step = params.depth_step if params.depth_step > 0 else depth_step_from_levels(cloud.points[:, 2])
    tolerance = point_tolerance(cloud.points[:, 2], params.distance_threshold, step, params.step_tolerance)
    grid = Grid(cloud)
    peeled = _peel(cloud, grid, tolerance, params, up, up_source)
    if peeled.up_source == "camera" and params.up != "camera":
        corner = up_from_corner([c.normal for c in peeled.candidates], [len(c.inliers) for c in peeled.candidates],
                                FLOOR_MIN_INLIERS * params.min_inliers)
        if corner is not None and corner @ UP < np.cos(np.radians(CORNER_AGREES_DEG)):
            peeled.up, peeled.up_source = corner, "walls"
    planes = _judge(cloud, grid, peeled, params, rgb, K)
    for i, p in enumerate(planes):
        labels[p.inliers] = i
    return PlaneSet(tuple(planes), labels, _no_plane_reason(planes, peeled.stop), peeled.up, peeled.up_source,
                    peeled.floor, step)


def up_from_corner(normals: list[np.ndarray], sizes: list[int], min_size: int) -> np.ndarray | None:
    """(3,) up from the two largest standing planes (at least ``min_size`` points each, ``normals``
    (3,) and ``sizes`` per plane) whose normals are at least :data:`CORNER_MIN_ANGLE_DEG` apart: the
    unit direction they meet along, turned towards the camera's -y; a pair whose line is more than
    :data:`FLOOR_MAX_TILT_DEG` off the camera's -y is not an upright corner and is passed over.
    None when no pair is left. A standing plane's normal is more than 90 - FLOOR_MAX_TILT_DEG degrees off
    the camera's -y."""
    standing = [i for i in np.argsort(-np.asarray(sizes, np.int64), kind="stable")
                if sizes[i] >= min_size and abs(float(normals[i] @ UP)) <= np.sin(np.radians(FLOOR_MAX_TILT_DEG))]
    for k, i in enumerate(standing):
        for j in standing[k + 1:]:
            line = np.cross(np.asarray(normals[i], np.float64), np.asarray(normals[j], np.float64))
            if np.linalg.norm(line) < np.sin(np.radians(CORNER_MIN_ANGLE_DEG)):
                continue
            line /= np.linalg.norm(line)
            line = line if line @ UP >= 0 else -line
            if line @ UP >= np.cos(np.radians(FLOOR_MAX_TILT_DEG)):
                return line
    return None


def _initial_up(params: PlaneParams, gravity: np.ndarray | None) -> tuple[np.ndarray, str]:
    if params.up == "imu" and gravity is not None and np.linalg.norm(gravity) > 0:
        return -np.asarray(gravity, np.float64) / np.linalg.norm(gravity), "imu"
    return UP, "camera"


def _peel(cloud: Cloud, grid: Grid, tolerance: np.ndarray, params: PlaneParams, up: np.ndarray,
          up_source: str) -> _Peeled:
    """Peel planes off the cloud until ``max_candidates`` candidates (not counting those rejected
    as ground), the points run out, or no plane with ``min_inliers`` is left."""
    points = np.ascontiguousarray(cloud.points, np.float32)
    rng = np.random.default_rng(params.seed)
    remaining = np.arange(len(points))
    out = _Peeled([], None, up, up_source, None)
    seek_floor = params.up != "camera" and up_source == "camera"
    reject_ground = params.horizontal_prior <= 0
    for _ in range(params.max_candidates + EXTRA_PEELS):
        counted = sum(not c.ground for c in out.candidates)
        if not (len(remaining) > (1 - params.preserve_ratio) * len(points) and counted < params.max_candidates):
            break
        peel = _peel_one(points, tolerance, remaining, params, rng)
        if isinstance(peel, NoPlane):
            out.stop = peel
            break
        normal, offset, inliers, on_plane, dist = peel
        remaining = remaining[~(on_plane | noise_residue(grid, inliers, remaining, dist, tolerance[remaining]))]
        first = len(out.candidates)
        if seek_floor and _is_floor(normal, offset, len(inliers), params.min_inliers):
            out.up, out.up_source, out.floor, seek_floor = -np.asarray(normal, np.float64), "floor", first, False
            for c in out.candidates:  # candidates peeled before the floor was seen, judged against the true up
                c.ground = c.ground or (reject_ground and _is_ground(c.normal, params.ground_threshold, out.up))
        if reject_ground and _is_ground(normal, params.ground_threshold, out.up):
            out.candidates.append(_Candidate(inliers, normal, ground=True))
            continue
        _add_regions(cloud, grid, points, tolerance, inliers, params, out, reject_ground)
        if out.floor == first and len(out.candidates) == first:
            out.floor = None  # the floor left no region large enough to be a plane
    return out


def _peel_one(points: np.ndarray, tolerance: np.ndarray, remaining: np.ndarray, params: PlaneParams,
              rng: np.random.Generator) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray] | NoPlane:
    """The best plane among the ``remaining`` points: (normal, offset, its inliers (M,) into the
    cloud, which of ``remaining`` (K,) bool it holds, their distances (K,) to it), or why there is none."""
    if len(remaining) < max(3, params.min_inliers):
        return NoPlane(NoPlaneCause.TOO_FEW_INLIERS,
                       f"{len(remaining)} points left, fewer than min_inliers={params.min_inliers}")
    rest, rest_tol = points[remaining], tolerance[remaining]
    model = ransac_plane(rest, rest_tol, params.iterations, rng)
    if model is None:
        return NoPlane(NoPlaneCause.DEGENERATE, "the remaining points are degenerate (collinear)")
    # One least-squares refit on the inliers (of an even subsample) tightens the 3-point hypothesis.
    every = max(1, len(rest) // FIT_SAMPLE)
    some, some_tol = rest[::every], rest_tol[::every]
    normal, offset = fit_plane(some[plane_distances(some, *model) <= some_tol])
    dist = plane_distances(rest, normal, offset)
    on_plane = dist <= rest_tol
    inliers = remaining[on_plane]
    if len(inliers) < params.min_inliers:
        return NoPlane(NoPlaneCause.TOO_FEW_INLIERS, f"the best remaining plane has {len(inliers)} inliers, "
                                                     f"fewer than min_inliers={params.min_inliers}")
    return normal, offset, inliers, on_plane, dist


def _add_regions(cloud: Cloud, grid: Grid, points: np.ndarray, tolerance: np.ndarray, inliers: np.ndarray,
                 params: PlaneParams, out: _Peeled, reject_ground: bool) -> None:
    """Split a peeled plane into its connected image regions, refit each, and add those large
    enough as candidates (until ``max_candidates``)."""
    regions = split_regions(grid, inliers, params.min_inliers) if params.split_regions else [inliers]
    for region in regions:
        if sum(not c.ground for c in out.candidates) >= params.max_candidates:
            break
        if params.outlier_removal:
            region = statistical_outliers_removed(cloud, grid, region, params.sor_neighbors, params.sor_sigma)
        if len(region) < params.min_inliers:
            continue
        normal, offset = fit_plane(points[region])
        # Its own fit moves the plane a little: keep the inliers within the tolerance of it.
        region = region[plane_distances(points[region], normal, offset) <= tolerance[region]]
        if len(region) < params.min_inliers:
            continue
        # A region's own fit can turn out ground where the peeled plane as a whole was not.
        out.candidates.append(_Candidate(region, normal, reject_ground and _is_ground(normal, params.ground_threshold, out.up)))


def _judge(cloud: Cloud, grid: Grid, peeled: _Peeled, params: PlaneParams, rgb: np.ndarray | None,
           K: np.ndarray | None) -> list[Plane]:
    """The candidates as planes, each kept or not by the plane budget against the final up."""
    made = [_make_plane(cloud, grid, c.inliers, c.normal) for c in peeled.candidates]
    budget = [BudgetCandidate(p.support, p.support_stride, p.normal, p.centroid, len(p.inliers),
                              c.ground or _is_ground(p.normal, params.ground_threshold, peeled.up))
              for p, c in zip(made, peeled.candidates)]
    yields = (plane_yields(budget, rgb, K, params.min_structure, params.horizontal_prior, params.max_planes)
              if rgb is not None and K is not None else None)
    verdicts = choose_planes(budget, yields, params.max_planes, params.horizontal_prior)
    return [Plane(normal=p.normal, offset=p.offset, centroid=p.centroid, inliers=p.inliers, polygon=p.polygon,
                  rejected=verdict, support=p.support, support_stride=p.support_stride, horizontal=b.horizontal,
                  expected_yield=yields[i] if yields is not None else None)
            for i, (p, b, verdict) in enumerate(zip(made, budget, verdicts))]


def _no_plane_reason(planes: list[Plane], stop: NoPlane | None) -> NoPlane | None:
    if any(p.rejected is None for p in planes):
        return None
    if planes:
        why = ", ".join(sorted({str(p.rejected) for p in planes}))
        return NoPlane(NoPlaneCause.ALL_REJECTED, f"all {len(planes)} planes rejected ({why})")
    return stop or NoPlane(NoPlaneCause.TOO_FEW_INLIERS, "no plane found")


def _is_ground(normal: np.ndarray, threshold: float, up: np.ndarray = UP) -> bool:
    return threshold < 1 and abs(float(normal @ up)) >= threshold


def _is_floor(normal: np.ndarray, offset: float, n_inliers: int, min_inliers: int) -> bool:
    """A large plane below the camera whose normal (oriented away from the camera, so down for a
    floor) is within FLOOR_MAX_TILT_DEG of the camera's y axis."""
    down = float(np.asarray(normal) @ -UP)
    # offset = -n . x on the plane: the plane's distance along its downward normal
    return (n_inliers >= FLOOR_MIN_INLIERS * min_inliers and down >= np.cos(np.radians(FLOOR_MAX_TILT_DEG))
            and -offset >= FLOOR_MIN_BELOW_M)


def _make_plane(cloud: Cloud, grid: Grid, inliers: np.ndarray, normal: np.ndarray) -> Plane:
    centroid = cloud.points[inliers].mean(axis=0).astype(np.float64)  # float32 pairwise sums are exact enough
    support, on_outline = support_of(grid, inliers)
    # The hull's vertices lie on the region's outline in the image, so only those points are hulled.
    outline = cloud.points[on_outline].astype(np.float64)
    return Plane(normal=normal, offset=float(-normal @ centroid), centroid=centroid, inliers=inliers,
                 polygon=hull_polygon(outline, normal, centroid), support=support, support_stride=cloud.stride)
