"""The virtual fronto-parallel camera for a plane, and its plane-induced homography."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hazviz.geometry.planes import Plane
from hazviz.params import ViewParams


@dataclass(frozen=True, eq=False)
class VirtualView:
    """A virtual camera looking straight at one plane.

    Attributes:
        plane: index of the plane in ``PlaneSet.planes``.
        R: (3, 3) rotation camera <- virtual (its columns are the virtual x, y, z axes in the camera frame).
        center: (3,) virtual camera centre in the camera frame, metres.
        K: (3, 3) virtual intrinsics.
        H: (3, 3) homography, original pixel -> virtual pixel.
        outline: (P, 2) the plane polygon in virtual pixels.
        box: (4,) ``x0, y0, x1, y1`` virtual-pixel box of the plane, clipped to what the camera sees.
    """

    plane: int
    R: np.ndarray
    center: np.ndarray
    K: np.ndarray
    H: np.ndarray
    outline: np.ndarray
    box: np.ndarray


def virtual_view(plane_index: int, plane: Plane, K: np.ndarray, image_size: tuple[int, int], params: ViewParams) -> VirtualView:
    raise NotImplementedError  # implemented in the foundation issue
