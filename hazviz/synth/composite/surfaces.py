"""The surfaces of a frame that can carry a sign, and the depth sensor's noise on them.

A surface is a plane :func:`~hazviz.geometry.planes.find_planes` peels off the frame's cloud,
floors kept, classified ``vertical`` or ``horizontal`` against the frame's up.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from hazviz.data.frame import Frame
from hazviz.geometry.cloud import backproject
from hazviz.geometry.planes import find_planes
from hazviz.params import CloudParams, PlaneParams

SURFACES = ("vertical", "horizontal")
HORIZONTAL_MAX_TILT_DEG = 35.0
VERTICAL_MIN_TILT_DEG = 55.0
DEPTH_RANGE_M = (0.3, 5.0)
# Depth noise of a structured-light or stereo sensor grows with z^2; a Kinect's quantisation and
# its low-frequency waviness give about 6 mm + 4 mm * z^2 (RMS about a least-squares plane over a
# placard-sized patch of a flat wall).
DEPTH_SIGMA = (0.006, 0.004)
FLAT_MAX_SIGMAS = 5.0


@dataclass(frozen=True, eq=False)
class Surface:
    """A plane of the frame that can carry signs.

    Attributes:
        kind: ``vertical`` or ``horizontal``.
        normal: (3,) unit normal, pointing away from the camera.
        offset: d of ``normal . X + d = 0``.
        pixels: (M, 2) int32 ``(u, v)`` of its cloud inliers: where sign centres are drawn.
        tilt_deg: angle between the normal and the up axis.
    """

    kind: str
    normal: np.ndarray
    offset: float
    pixels: np.ndarray
    tilt_deg: float


@dataclass(frozen=True, eq=False)
class FrameSurfaces:
    """The surfaces of one frame and the up direction they were classified by (camera frame)."""

    surfaces: tuple[Surface, ...]
    up: np.ndarray
    up_source: str  # "imu" (the frame's gravity record), "floor", "walls" (a corner) or "camera" (its -y axis)

    def of_kind(self, kind: str) -> list[Surface]:
        return [s for s in self.surfaces if s.kind == kind]



def depth_sigma(z: np.ndarray | float) -> np.ndarray | float:
    """The depth noise (metres) expected at depth ``z`` (metres): :data:`DEPTH_SIGMA`."""
    return DEPTH_SIGMA[0] + DEPTH_SIGMA[1] * np.square(z)


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: a measurement in :data:`DEPTH_RANGE_M` (the readers give 0 for every
    no-measurement marker, :mod:`hazviz.data.depth_values`; NaN is refused here too for arrays
    built by hand)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth >= DEPTH_RANGE_M[0]) & (depth <= DEPTH_RANGE_M[1])


def frame_surfaces(frame: Frame) -> FrameSurfaces:
    """The vertical and horizontal surfaces of ``frame`` (planes of its cloud, floors kept)."""
    width = frame.size[0]
    stride = max(2, int(round(width / 160)))
    cloud_params = dataclasses.replace(CloudParams(), stride=stride, depth_min=DEPTH_RANGE_M[0],
                                       depth_max=DEPTH_RANGE_M[1])
    cloud = backproject(frame.depth, frame.K, frame.rgb, cloud_params)
    gravity = frame.gravity
    plane_params = dataclasses.replace(PlaneParams(), ground_threshold=1.0, max_planes=8,
                                       min_inliers=max(20, int(1200 / stride ** 2)),
                                       up="imu" if gravity is not None else "floor")
    found = find_planes(cloud, plane_params, gravity)
    up = np.asarray(found.up, np.float64)
    surfaces = []
    for plane in found.planes:  # rejected ones too: the detector's choices are not the benchmark's
        normal = np.asarray(plane.normal, np.float64)
        tilt = math.degrees(math.acos(min(1.0, abs(float(normal @ up)))))
        below = float(up @ plane.centroid) < 0
        kind = ("horizontal" if tilt <= HORIZONTAL_MAX_TILT_DEG and below
                else "vertical" if tilt >= VERTICAL_MIN_TILT_DEG else None)
        if kind is not None:
            surfaces.append(Surface(kind, normal, float(plane.offset), cloud.pixels[plane.inliers], tilt))
    return FrameSurfaces(tuple(surfaces), up, found.up_source)


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares plane of (M, 3) points: (unit normal (3,) away from the camera, offset d of
    ``n . X + d = 0``, residuals (M,))."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, vecs = np.linalg.eigh(centred.T @ centred)
    normal = vecs[:, 0]
    if normal @ centroid < 0:
        normal = -normal
    return normal, float(-normal @ centroid), centred @ normal


def window_points(depth: np.ndarray, K: np.ndarray, mask: np.ndarray, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(M, 3) camera-frame points of the pixels of ``mask`` (h, w), a window of ``depth`` (H, W)
    whose top-left pixel is ``origin`` = (x0, y0)."""
    v, u = np.nonzero(mask)
    u, v = u + origin[0], v + origin[1]
    z = depth[v, u].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)

