"""The virtual fronto-parallel camera for a plane, and its plane-induced homography."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hazviz.geometry.homography import (apply_homography, box_lines_through, clip_polygon, dlt_homography,
                                        homogeneous_w, image_rectangle, plane_homography, translation)
from hazviz.geometry.planes import Plane
from hazviz.params import ViewParams

DLT_HALF_SIDE = 0.1  # metres: the paper's DLT uses 4 plane points this far from the centroid


@dataclass(frozen=True, eq=False)
class VirtualView:
    """A virtual camera looking straight at one plane.

    The virtual image's pixel (0, 0) is the top-left corner of ``box``: the principal point of
    ``K`` is chosen so, which makes the rectified plane start at the origin whatever its size.

    Attributes:
        plane: index of the plane in ``PlaneSet.planes``.
        R: (3, 3) rotation camera <- virtual (its columns are the virtual x, y, z axes in the camera frame).
        center: (3,) virtual camera centre in the camera frame, metres.
        K: (3, 3) virtual intrinsics.
        H: (3, 3) homography, original pixel -> virtual pixel, scaled so that w > 0 exactly for
            pixels that see the plane in front of the camera (w = 1 at the plane's centroid).
        outline: (P, 2) the plane polygon in virtual pixels.
        box: (4,) ``x0, y0, x1, y1`` virtual-pixel box of the plane, clipped to what the camera sees
            (all zeros when the camera sees none of it).
        support, support_stride: the plane's :attr:`~hazviz.geometry.planes.Plane.support` in the
            original image (tiles that see none of it are skipped).
    """

    plane: int
    R: np.ndarray
    center: np.ndarray
    K: np.ndarray
    H: np.ndarray
    outline: np.ndarray
    box: np.ndarray
    support: np.ndarray | None = None
    support_stride: int = 1

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels of an image holding the whole clipped box."""
        return int(np.ceil(self.box[2])), int(np.ceil(self.box[3]))

    def __repr__(self) -> str:
        """``VirtualView(plane 0, 2693×1644 px, centre [-0.3, -0.02, 1.29] m)``."""
        w, h = self.size
        return f"VirtualView(plane {self.plane}, {w}×{h} px, centre {np.round(self.center, 2).tolist()} m)"


def virtual_rotation(normal: np.ndarray, up: np.ndarray | None = None, horizontal: bool = False) -> np.ndarray:
    """(3, 3) rotation camera <- virtual with columns x, y, z: z = normal, y = the image's "down"
    on the plane, x = y x z.

    A standing plane (a wall, a board): y is "down" (``-up``) projected on the plane, so the
    rectified image is upright. ``up`` is the scene's up in the camera frame
    (:attr:`~hazviz.geometry.planes.PlaneSet.up`: from the floor or an IMU, so a sign stays upright
    when the camera is rolled); None means the camera's -y, whose projection keeps the image as
    upright as the camera is.

    A ``horizontal`` plane (a floor, a table top: down and its normal nearly coincide, so their
    projection says nothing): the virtual camera looks straight down (or up, at a ceiling) and the
    image's up is the camera's forward direction projected on the plane, so a sign lying on a
    table reads upright to a camera that faces it, whatever the camera's roll; near things are at
    the bottom. When a projection vanishes (the camera looks straight along the normal) the other
    rule is used.
    """
    z = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    down = np.array([0.0, 1.0, 0.0]) if up is None else -np.asarray(up, np.float64) / np.linalg.norm(up)
    backward = np.array([0.0, 0.0, -1.0])  # minus the camera's forward direction
    for ref in ((backward, down) if horizontal else (down, backward)):
        y = ref - (ref @ z) * z
        norm = np.linalg.norm(y)
        if norm > 1e-6:
            break
    y /= norm
    x = np.array([y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]])  # y x z
    return np.stack([x, y, z], axis=1)


def virtual_view(plane_index: int, plane: Plane, K: np.ndarray, image_size: tuple[int, int], params: ViewParams,
                 up: np.ndarray | None = None) -> VirtualView:
    """Place a virtual camera ``virtual_distance`` in front of the plane centroid, looking along
    its normal, and build the homography from the original image into it.

    Args:
        plane_index: index of ``plane`` in its PlaneSet.
        plane: an accepted plane (normal pointing away from the camera); a horizontal one is seen
            from straight above (see :func:`virtual_rotation`).
        K: (3, 3) original intrinsics.
        image_size: (W, H) of the original image.
        params: virtual distance, focal scale and the homography construction.
        up: (3,) the scene's up in the camera frame (see :func:`virtual_rotation`); None = the camera's -y.
    """
    K = np.asarray(K, np.float64)
    normal = np.asarray(plane.normal, np.float64)
    centroid = np.asarray(plane.centroid, np.float64)
    distance = max(float(normal @ centroid), 1e-9)
    R = virtual_rotation(normal, up, plane.horizontal)
    center = centroid - params.virtual_distance * normal
    K_v = K.copy()
    K_v[:2, :2] *= params.focal_scale  # same principal point for now; shifted to the box below
    if params.homography == "dlt":
        H = _paper_dlt(K, K_v, R, center, centroid)
    else:
        H = plane_homography(K, K_v, R, center, normal, distance)
    # Fix scale and sign once: w = 1 at the centroid's pixel, so w > 0 means "in front".
    centroid_px = (K @ centroid)[:2] / centroid[2] if centroid[2] > 1e-9 else K[:2, 2]
    H = H / homogeneous_w(H, centroid_px)[0]
    outline = _project(K_v, R, center, plane.polygon)
    box = visible_box(H, image_size, _bbox(outline))
    shift = translation(-box[0], -box[1])
    return VirtualView(plane=plane_index, R=R, center=center, K=shift @ K_v, H=shift @ H,
                       outline=outline - box[:2], box=box - np.tile(box[:2], 2),
                       support=plane.support, support_stride=plane.support_stride)


def visible_box(H: np.ndarray, image_size: tuple[int, int], box: np.ndarray) -> np.ndarray:
    """The part of ``box`` (4,) in virtual px that the original image (W, H) sees, as a box (4,).

    The image rectangle is clipped, in original pixels, to the half-planes that map inside
    ``box`` in front of the virtual camera, and only the result is mapped through H: points
    beyond the plane's horizon never get mapped. All zeros when nothing is seen.
    """
    seen = clip_polygon(image_rectangle(image_size), box_lines_through(H, box))
    if len(seen) < 3:
        return np.zeros(4)
    return _bbox(apply_homography(H, seen))


def _paper_dlt(K: np.ndarray, K_v: np.ndarray, R: np.ndarray, center: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """The paper's construction: 4 plane points around the centroid projected into both views."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64) * DLT_HALF_SIDE
    world = centroid + corners[:, :1] * R[:, 0] + corners[:, 1:] * R[:, 1]
    original = world @ K.T
    return dlt_homography(original[:, :2] / original[:, 2:], _project(K_v, R, center, world))


def _project(K_v: np.ndarray, R: np.ndarray, center: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(P, 3) camera-frame points -> (P, 2) virtual pixels."""
    cam = (np.asarray(points, np.float64).reshape(-1, 3) - center) @ R @ K_v.T
    return cam[:, :2] / cam[:, 2:]


def _bbox(pts: np.ndarray) -> np.ndarray:
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(4)
    return np.concatenate([pts.min(axis=0), pts.max(axis=0)])
