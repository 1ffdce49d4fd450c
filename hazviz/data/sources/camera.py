"""Camera models of recorded sources: distortion, undistortion and depth-to-colour registration.

Pure functions on arrays; the readers call them once per frame. Conventions are the repo's:
OpenCV camera frame (x right, y down, z forward), pixel (0, 0) the centre of the top-left pixel,
depth in metres with 0 for "no measurement".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

# Distortion models with OpenCV's radial-tangential (Brown-Conrady) coefficient order
# k1, k2, p1, p2[, k3[, k4, k5, k6]]: ROS's names and librealsense's (rs2_distortion_to_string).
# Adjacent footprints meet only approximately (each is projected at its own depth), so an exact
# tiling leaves hairline gaps that miss a pixel centre now and then (1 % of a slanted board);
# this much slack closes them without librealsense's full-pixel dilation.
FOOTPRINT_SLACK_PX = 0.05
MAX_FOOTPRINT_PX = 8
# Distortion models whose undistortion maps OpenCV builds (ROS's names and librealsense's
# rs2_distortion_to_string), and librealsense's two variants built here (see _distort).
OPENCV_MODELS = {"plumb_bob", "rational_polynomial", "brown conrady"}
REALSENSE_MODELS = {"modified brown conrady", "inverse brown conrady"}
FISHEYE_MODELS = {"equidistant", "kannala brandt4"}


@dataclass(frozen=True, eq=False)
class CameraModel:
    """One camera's intrinsics as a recording stores them.

    Attributes:
        width, height: image size in pixels.
        K: (3, 3) float64 pinhole matrix.
        D: (N,) float64 distortion coefficients (empty or all zero: none).
        model: the distortion model's name as recorded ("plumb_bob", "Brown Conrady", ...).
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    model: str = ""

    @property
    def distorted(self) -> bool:
        return bool(np.any(np.asarray(self.D) != 0))

    def describe(self) -> str:
        """``plumb_bob D=[...]`` or ``none``."""
        if not self.distorted:
            return "none"
        return f"{self.model or 'unnamed model'} D=[{', '.join(f'{v:.4g}' for v in self.D)}]"


def undistortion_supported(camera: CameraModel) -> bool:
    """Whether :class:`Undistorter` can remove ``camera``'s distortion."""
    return not camera.distorted or camera.model.strip().lower() in OPENCV_MODELS | REALSENSE_MODELS | FISHEYE_MODELS


def _brown_conrady(x: np.ndarray, y: np.ndarray, c: np.ndarray, modified: bool) -> tuple[np.ndarray, np.ndarray]:
    """librealsense's radial-tangential formula on normalised coordinates, c = k1, k2, p1, p2, k3.
    The modified variant computes the tangential terms from the radially distorted point."""
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
    tx, ty = (x * f, y * f) if modified else (x, y)
    return (x * f + 2 * c[2] * tx * ty + c[3] * (r2 + 2 * tx * tx),
            y * f + 2 * c[3] * tx * ty + c[2] * (r2 + 2 * ty * ty))


def _distort(model: str, x: np.ndarray, y: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where ideal normalised points (x, y) are seen in a librealsense-distorted image.

    "Modified Brown Conrady" distorts forwards; "Inverse Brown Conrady" holds the formula that
    *undistorts* a seen point (librealsense's deprojection applies it), so the seen point is
    found by fixed-point iteration, which converges for a camera's mild distortion.
    """
    if model == "modified brown conrady":
        return _brown_conrady(x, y, c, modified=True)
    xd, yd = x.copy(), y.copy()
    for _ in range(20):
        ux, uy = _brown_conrady(xd, yd, c, modified=False)
        xd, yd = xd + (x - ux), yd + (y - uy)
    return xd, yd


class Undistorter:
    """Remaps images of a distorted camera to the ideal pinhole camera with the same K.

    The maps are built once; colour is resampled bilinearly, depth by nearest neighbour so no
    depth is ever interpolated across an edge into a value no surface has.
    """

    def __init__(self, camera: CameraModel):
        size = (camera.width, camera.height)
        K, D = np.asarray(camera.K, np.float64), np.asarray(camera.D, np.float64)
        model = camera.model.strip().lower()
        if model in FISHEYE_MODELS:
            self.map_x, self.map_y = cv2.fisheye.initUndistortRectifyMap(K, D[:4], np.eye(3), K, size, cv2.CV_32FC1)
        elif model in REALSENSE_MODELS:
            u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
            xd, yd = _distort(model, (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.pad(D, (0, max(0, 5 - len(D))))[:5])
            self.map_x = (xd * K[0, 0] + K[0, 2]).astype(np.float32)
            self.map_y = (yd * K[1, 1] + K[1, 2]).astype(np.float32)
        else:
            self.map_x, self.map_y = cv2.initUndistortRectifyMap(K, D, None, K, size, cv2.CV_32FC1)

    def color(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (H, W, 3) uint8, bilinear."""
        return cv2.remap(rgb, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def depth(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) float32 metres -> (H, W) float32 metres, nearest neighbour (0 outside)."""
        return cv2.remap(depth, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """(3, 3) float64 rotation of the unit quaternion (x, y, z, w) (normalised first)."""
    q = np.array([x, y, z, w], np.float64)
    n = np.linalg.norm(q)
    if n == 0:
        raise ValueError("zero quaternion")
    x, y, z, w = q / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) float64 transform with rotation ``R`` (3, 3) and translation ``t`` (3,)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t, np.float64).reshape(3)
    return T


def register_depth(depth: np.ndarray, K_depth: np.ndarray, K_color: np.ndarray, T_color_depth: np.ndarray,
                   color_size: tuple[int, int]) -> np.ndarray:
    """Depth of the depth camera re-rendered in the colour camera, as librealsense's ``align`` does.

    Every valid depth pixel's footprint (its corners at +-0.5 px) is back-projected at its depth,
    moved into the colour camera, projected, and the covered colour pixels get the point's depth;
    where several land on one pixel the nearest wins (a z-buffer, so a foreground edge is never
    overwritten by what lies behind it). Two deliberate differences from librealsense: the value
    written is the point's z in the *colour* camera, not in the depth camera (they differ with
    any rotation or a baseline along z, and back-projection needs the colour camera's); and a
    footprint covers the colour pixels whose centres lie inside it, where librealsense rounds
    both corners and so paints one pixel more along each axis (a one-pixel dilation of every
    foreground edge, down and right).

    Args:
        depth: (h, w) float32 metres in the depth camera, 0 = none.
        K_depth: (3, 3) depth intrinsics; K_color: (3, 3) colour intrinsics.
        T_color_depth: (4, 4) transform of depth-camera points into the colour camera.
        color_size: (W, H) of the colour image.
    Returns:
        (H, W) float32 metres, 0 where no depth pixel lands.
    """
    W, H = color_size
    x0, x1, y0, y1, xc, yc, zc = _project_footprints(depth, K_depth, K_color, T_color_depth)
    # The colour pixels whose centres the footprint [x0, x1) x [y0, y1) covers (plus the slack),
    # and at least the one under its centre (a footprint smaller than a pixel may cover none).
    cx, cy = np.rint(xc), np.rint(yc)
    e = FOOTPRINT_SLACK_PX
    lo_x, hi_x = np.minimum(np.ceil(np.minimum(x0, x1) - e), cx), np.maximum(np.ceil(np.maximum(x0, x1) + e) - 1, cx)
    lo_y, hi_y = np.minimum(np.ceil(np.minimum(y0, y1) - e), cy), np.maximum(np.ceil(np.maximum(y0, y1) + e) - 1, cy)
    # Clip the footprints to the image; a footprint wholly outside is dropped.
    lo_x, lo_y = np.maximum(lo_x, 0), np.maximum(lo_y, 0)
    hi_x, hi_y = np.minimum(hi_x, W - 1), np.minimum(hi_y, H - 1)
    keep = (lo_x <= hi_x) & (lo_y <= hi_y)
    lo_x, hi_x, lo_y, hi_y = (a[keep].astype(np.int64) for a in (lo_x, hi_x, lo_y, hi_y))
    return _nearest_per_pixel(lo_x, hi_x, lo_y, hi_y, zc[keep].astype(np.float32), (W, H))


def _project_footprints(depth: np.ndarray, K_depth: np.ndarray, K_color: np.ndarray,
                        T_color_depth: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each valid depth pixel's footprint in the colour camera: its corners' colour pixel
    coordinates ``x0, x1, y0, y1`` (at -0.5 and +0.5 px), its centre's ``xc, yc`` and colour-camera
    depth ``zc``, all (N,) float32 over the N pixels that land in front of the colour camera."""
    v, u = np.nonzero(depth > 0)
    # float32 throughout: pixel coordinates below 10^4 keep 10^-3 px, and it halves the time.
    z = depth[v, u].astype(np.float32)
    M = (T_color_depth[:3, :3] @ np.linalg.inv(K_depth)).astype(np.float32)  # (u, v, 1) * z -> point - t
    t = T_color_depth[:3, 3].astype(np.float32)
    Kc = np.asarray(K_color, np.float32)
    uf, vf = u.astype(np.float32), v.astype(np.float32)
    # Written out per component instead of (N, 3) @ (3, 3): BLAS threads thrash on a busy machine
    # and make the matrix products 20x slower. The point is linear in the pixel offset, so the
    # corners are the centre plus z times a fixed step.
    centre = [(M[k, 0] * uf + M[k, 1] * vf + M[k, 2]) * z + t[k] for k in range(3)]

    def to_color(du: float, dv: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X, Y, Z = (c + z * np.float32(M[k, 0] * du + M[k, 1] * dv) if du or dv else c for k, c in enumerate(centre))
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = np.float32(1) / Z
            return (Kc[0, 0] * X + Kc[0, 1] * Y) * inv_z + Kc[0, 2], Kc[1, 1] * Y * inv_z + Kc[1, 2], Z

    x0, y0, _ = to_color(-0.5, -0.5)
    x1, y1, _ = to_color(0.5, 0.5)
    xc, yc, zc = to_color(0.0, 0.0)
    ok = (zc > 0) & np.isfinite(x0 + x1 + y0 + y1 + xc + yc)
    return tuple(a[ok] for a in (x0, x1, y0, y1, xc, yc, zc))


def _nearest_per_pixel(lo_x: np.ndarray, hi_x: np.ndarray, lo_y: np.ndarray, hi_y: np.ndarray, z: np.ndarray,
                       size: tuple[int, int]) -> np.ndarray:
    """(H, W) float32: the nearest ``z`` of the pixel rectangles ``[lo_x, hi_x] x [lo_y, hi_y]``
    (each (N,) int64, inclusive, inside the ``(W, H)`` image) covering each pixel, 0 where none does."""
    W, H = size
    out = np.full(H * W, np.inf, np.float32)
    # Footprints are a few pixels wide (depth and colour resolutions differ by small factors); a
    # loop over offsets inside the largest keeps every step vectorised. A footprint stretched
    # wider than MAX_FOOTPRINT_PX lies on a surface seen edge-on, and is cut to that size.
    span_x, span_y = np.minimum(hi_x - lo_x, MAX_FOOTPRINT_PX - 1), np.minimum(hi_y - lo_y, MAX_FOOTPRINT_PX - 1)
    for oy in range(int(span_y.max(initial=-1)) + 1):
        for ox in range(int(span_x.max(initial=-1)) + 1):
            m = (span_x >= ox) & (span_y >= oy)
            np.minimum.at(out, (lo_y[m] + oy) * W + lo_x[m] + ox, z[m])
    out[~np.isfinite(out)] = 0
    return out.reshape(H, W)
