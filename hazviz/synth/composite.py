"""The ``composite`` protocol: hazmat placards pasted onto the planes of real RGB-D frames.

``hazviz synth OUT --protocol composite --onto SOURCE`` turns a recording of a real place (any
source :func:`~hazviz.data.sources.open_source` reads) into a labelled benchmark of that place.
Each output frame is one source frame with 1-3 placards printed, in perspective, on one flat
surface of it, or the source frame unchanged (a sign-free frame, for false positives per frame).
The depth is the source's, unchanged: a paper placard does not change the geometry.

Placement (:func:`place_sign`):

* candidate surfaces are the planes :func:`~hazviz.geometry.planes.find_planes` peels off the
  frame's cloud with no ground rejection, so floors and table tops are candidates too; each is
  ``vertical`` (normal at least :data:`VERTICAL_MIN_TILT_DEG` from up) or ``horizontal`` (within
  :data:`HORIZONTAL_MAX_TILT_DEG` of up, below the camera); planes in between are not used. Up is
  the frame's gravity when its record has one, else the floor the plane finder saw, else the
  camera's -y;
* a sign is a diamond :data:`PLACARD_SIZE_M` tip to tip, centred on a random pixel of a surface.
  Its own plane is fitted by least squares to the depth under it (twice: around the pixel, then
  under the diamond), and it is kept only when every pixel under the diamond has valid depth, the
  depth is flat there to within the sensor's noise at that distance (:func:`depth_sigma`), the
  view is at most :data:`MAX_VIEW_ANGLE_DEG` off the normal, the sign lies wholly in the image and
  is at least :data:`MIN_SIGN_PX` px each way, and it keeps clear of the other signs;
* a sign on a wall is upright: its top is up projected on the wall (or, without a known up, the
  direction that is straight up in the image at its centre); on a floor or table its top points
  away from the camera, so it reads upright to someone facing it.

Appearance (:func:`paste_signs`): the placard art (:mod:`~hazviz.synth.placards`, with its
printed look) is warped at 4x supersampling and area-averaged, then lit in linear light by the
frame around it: the light and colour cast are the surrounding surface's, spread over the sign by
normalised convolution (so gradients and vignetting carry on under it), with the paper's white
between the local level and the frame's white; the sign is blurred like the frame
(:func:`estimate_blur_sigma`, gradient ratio at edges) and gets the frame's noise level measured
on the surrounding surface (:func:`estimate_noise_sigma`).

Every frame's record carries ``surface`` (vertical, horizontal, or none for a sign-free frame),
``angle_deg`` and ``distance_m`` (of its first sign, in bins of :data:`ANGLE_BIN_DEG` and
:data:`DISTANCE_BIN_M`), ``source_frame`` (the stem it came from) and ``signs`` (each sign's
exact angle, distance and normal). A frame is a function of the source frame, its index and the
seed, so the output is byte-identical whatever ``--workers``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hazviz.data.frame import Frame
from hazviz.data.sources.folder import write_intrinsics
from hazviz.errors import DatasetError
from hazviz.data.import_source import depth_units
from hazviz.data.sources import SourceRef, as_source
from hazviz.synth.placards import placard_level, printed_look
from hazviz.synth.protocols import CATEGORY_IDS, frame_seed
from hazviz.synth.render import texel_to_image
from hazviz.synth.scene import Plane as PrintPlane
from hazviz.synth.scene import project, sign_annotation
from hazviz.synth.writer import coco_categories, encode_depth_png, parallel_map
from hazviz.geometry.cloud import backproject
from hazviz.geometry.planes import find_planes
from hazviz.params import CloudParams, PlaneParams

PROTOCOL = "composite"
PLACARD_SIZE_M = 0.27  # tip to tip, as the signs a rescue robot meets (the synthetic boards use 0.15 m)
VARIANTS_PER_SOURCE_FRAME = 5  # the default frame count is this many per source frame
# The slot of frame i of source frame s is (i // n + s) % 5: each source frame gets two wall
# frames, two floor/table frames and one sign-free frame in every five variants.
SLOTS = ("vertical", "horizontal", "vertical", "horizontal", "none")
SIGNS_PER_FRAME = (1, 3)
SURFACES = ("vertical", "horizontal")
HORIZONTAL_MAX_TILT_DEG = 35.0
VERTICAL_MIN_TILT_DEG = 55.0
MAX_VIEW_ANGLE_DEG = 75.0
MIN_SIGN_PX = 16.0
EDGE_MARGIN_PX = 2.0
DEPTH_RANGE_M = (0.3, 5.0)
# Depth noise of a structured-light or stereo sensor grows with z^2; a Kinect's quantisation and
# its low-frequency waviness give about 6 mm + 4 mm * z^2 (RMS about a least-squares plane over a
# placard-sized patch of a flat wall).
DEPTH_SIGMA = (0.006, 0.004)
FLAT_RMS_SIGMAS = 1.5
FLAT_MAX_SIGMAS = 5.0
MAX_LOCAL_TILT_DEG = 8.0  # the patch's own fit against the plane it was drawn from
FIRST_SIGN_TRIES = 120
MORE_SIGN_TRIES = 60
SIGN_GAP_PX = 6
ANGLE_BIN_DEG = 15
DISTANCE_BIN_M = 0.5
SUPERSAMPLING = 4
PAPER_WHITE_LINEAR = 0.93 ** 2.2  # the printed paper's white (placards.printed_look) in linear light
BLUR_PROBE_SIGMA = 2.0
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


# --------------------------------------------------------------------------------------------- geometry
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
    up_source: str  # "imu" (the frame's gravity record), "floor" or "camera" (its -y axis)

    def of_kind(self, kind: str) -> list[Surface]:
        return [s for s in self.surfaces if s.kind == kind]


@dataclass(frozen=True, eq=False)
class Placement:
    """One sign placed on a frame.

    Attributes:
        category_id: its class (1..13).
        centre: (3,) its centre in the camera frame, metres.
        right, down: (3,) unit axes of the placard as its reader sees it.
        normal: (3,) unit normal of its local fit, away from the camera.
        tips: (4, 2) projected tips, clockwise from the top.
        footprint: (H, W) bool, the pixels under the diamond.
        angle_deg: angle between the viewing ray to its centre and the normal.
        distance_m: distance from the camera centre to its centre.
    """

    category_id: int
    centre: np.ndarray
    right: np.ndarray
    down: np.ndarray
    normal: np.ndarray
    tips: np.ndarray
    footprint: np.ndarray
    angle_deg: float
    distance_m: float

    def record(self, kind: str) -> dict[str, Any]:
        return {"category_id": self.category_id, "surface": kind, "angle_deg": round(self.angle_deg, 2),
                "distance_m": round(self.distance_m, 3), "normal": [round(float(c), 4) for c in self.normal]}


def depth_sigma(z: np.ndarray | float) -> np.ndarray | float:
    """The depth noise (metres) expected at depth ``z`` (metres): :data:`DEPTH_SIGMA`."""
    return DEPTH_SIGMA[0] + DEPTH_SIGMA[1] * np.square(z)


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: a measurement in :data:`DEPTH_RANGE_M` (0, NaN and a 16-bit sensor's 65535
    marker, 13.1 m at 5000 units per metre, are none)."""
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


def _points(depth: np.ndarray, K: np.ndarray, mask: np.ndarray, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(M, 3) camera-frame points of the pixels of ``mask`` (h, w), a window of ``depth`` (H, W)
    whose top-left pixel is ``origin`` = (x0, y0)."""
    v, u = np.nonzero(mask)
    u, v = u + origin[0], v + origin[1]
    z = depth[v, u].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)


def _box(lo: np.ndarray, hi: np.ndarray, pad: int, W: int, H: int) -> tuple[int, int, int, int]:
    """The pixel window (x0, y0, x1, y1) covering [lo, hi] (2,) plus ``pad``, clipped to the image."""
    return (max(int(math.floor(lo[0])) - pad, 0), max(int(math.floor(lo[1])) - pad, 0),
            min(int(math.ceil(hi[0])) + pad + 1, W), min(int(math.ceil(hi[1])) + pad + 1, H))


def _ray_on_plane(K: np.ndarray, pixel: tuple[float, float], normal: np.ndarray, offset: float) -> np.ndarray | None:
    ray = np.linalg.solve(K, np.array([pixel[0], pixel[1], 1.0]))
    denom = float(normal @ ray)
    if abs(denom) < 1e-9 or -offset / denom <= 0:
        return None
    return ray * (-offset / denom)


def _rotate(v: np.ndarray, axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """``v`` turned by ``angle_deg`` about the unit ``axis`` (Rodrigues)."""
    t = math.radians(angle_deg)
    return v * math.cos(t) + np.cross(axis, v) * math.sin(t) + axis * (axis @ v) * (1 - math.cos(t))


def sign_axes(kind: str, centre: np.ndarray, normal: np.ndarray, offset: float, pixel: tuple[float, float],
              K: np.ndarray, up: np.ndarray | None, roll_deg: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The placard's (right, down) unit axes (3,) on the plane ``normal . X + offset = 0``.

    Its top is ``up`` projected on a vertical plane (None: the direction straight up in the image at
    ``pixel``) and the camera's forward direction projected on a horizontal one, then turned by
    ``roll_deg`` about the normal.
    """
    top = None
    if kind == "horizontal":
        forward = np.array([0.0, 0.0, 1.0])
        top = forward - (forward @ normal) * normal
    elif up is not None:
        top = up - (up @ normal) * normal
    if top is None or np.linalg.norm(top) < 0.2:
        above = _ray_on_plane(K, (pixel[0], pixel[1] - 1.0), normal, offset)
        if above is None:
            return None
        top = above - centre
    top = _rotate(top / np.linalg.norm(top), normal, roll_deg)
    right = np.cross(top, -normal)  # -normal faces the camera: the reader's right
    return right, -top


def _footprint(tips: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool of the pixel centres inside the diamond ``tips`` (4, 2)."""
    mask = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(tips * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def place_sign(frame: Frame, valid: np.ndarray, surface: Surface, pixel: tuple[int, int], up: np.ndarray | None,
               roll_deg: float, category_id: int, occupied: np.ndarray,
               size_m: float = PLACARD_SIZE_M) -> Placement | None:
    """The sign centred at ``pixel`` of ``surface``, or None when the spot fails a rule of the
    module docstring.

    Args:
        valid: (H, W) bool, :func:`valid_depth` of the frame.
        up: (3,) the scene's up in the camera frame, or None when it is not known (vertical signs
            are then upright in the image).
        occupied: (H, W) bool, pixels the sign must keep clear of (other signs).
    """
    depth, K = frame.depth, frame.K
    H, W = depth.shape
    u0, v0 = int(pixel[0]), int(pixel[1])
    if not valid[v0, u0]:
        return None
    radius = 0.5 * size_m * K[0, 0] / float(depth[v0, u0])
    x0, y0, x1, y1 = _box(np.array([u0 - radius, v0 - radius]), np.array([u0 + radius, v0 + radius]), 0, W, H)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    disc = (xx - u0) ** 2 + (yy - v0) ** 2 <= radius ** 2
    near = disc & valid[y0:y1, x0:x1]
    if near.sum() < 0.9 * disc.sum() or near.sum() < 12:
        return None
    points = _points(depth, K, near, (x0, y0))
    on_plane = np.abs(points @ surface.normal + surface.offset) <= FLAT_MAX_SIGMAS * depth_sigma(points[:, 2])
    if on_plane.sum() < 0.9 * len(points):
        return None
    normal, offset, _ = fit_plane(points[on_plane])
    for refit in (True, False):
        if math.degrees(math.acos(min(1.0, abs(float(normal @ surface.normal))))) > MAX_LOCAL_TILT_DEG:
            return None
        centre = _ray_on_plane(K, (u0, v0), normal, offset)
        if centre is None:
            return None
        axes = sign_axes(surface.kind, centre, normal, offset, (u0, v0), K, up, roll_deg)
        if axes is None:
            return None
        right, down = axes
        tips3d = centre + size_m / 2 * np.stack([-down, right, down, -right])
        if np.any(tips3d[:, 2] <= 1e-3):
            return None
        tips = project(K, tips3d)
        lo, hi = tips.min(axis=0), tips.max(axis=0)
        if (np.any(lo < EDGE_MARGIN_PX) or hi[0] > W - 1 - EDGE_MARGIN_PX or hi[1] > H - 1 - EDGE_MARGIN_PX
                or np.any(hi - lo < MIN_SIGN_PX)):
            return None
        distance = float(np.linalg.norm(centre))
        angle = math.degrees(math.acos(min(1.0, abs(float(normal @ centre)) / distance)))
        if angle > MAX_VIEW_ANGLE_DEG:
            return None
        x0, y0, x1, y1 = _box(lo, hi, SIGN_GAP_PX, W, H)
        footprint = _footprint(tips - (x0, y0), (y1 - y0, x1 - x0))
        if not footprint.any() or not valid[y0:y1, x0:x1][footprint].all():
            return None
        points = _points(depth, K, footprint, (x0, y0))
        if refit:  # the diamond's own depth, not the disc around its centre
            normal, offset, _ = fit_plane(points)
            continue
        residual = np.abs(points @ normal + offset)
        sigma = depth_sigma(float(np.median(points[:, 2])))
        if np.sqrt(np.mean(residual ** 2)) > FLAT_RMS_SIGMAS * sigma or residual.max() > FLAT_MAX_SIGMAS * sigma:
            return None
        gap = cv2.dilate(footprint.astype(np.uint8), np.ones((2 * SIGN_GAP_PX + 1,) * 2, np.uint8)).astype(bool)
        if (gap & occupied[y0:y1, x0:x1]).any():
            return None
        full = np.zeros((H, W), bool)
        full[y0:y1, x0:x1] = footprint
        return Placement(int(category_id), centre, right, down, normal, tips, full, angle, distance)
    return None


def place_signs(frame: Frame, surfaces: FrameSurfaces, kind: str, count: int, first_class: int,
                rng: np.random.Generator, occupied: np.ndarray | None = None) -> list[Placement]:
    """Up to ``count`` signs on one surface of ``kind``: the first at a random pixel of any such
    surface (so larger surfaces get more signs), the others on the same surface. Classes follow
    :data:`CATEGORY_IDS` from index ``first_class``."""
    candidates = surfaces.of_kind(kind)
    if not candidates:
        return []
    valid = valid_depth(frame.depth)
    H, W = frame.depth.shape
    occupied = np.zeros((H, W), bool) if occupied is None else occupied.copy()
    up = None if surfaces.up_source == "camera" else surfaces.up
    roll_spread = 12.0 if kind == "horizontal" else 3.0
    sizes = np.array([len(s.pixels) for s in candidates], np.float64)
    placed: list[Placement] = []
    chosen: Surface | None = None
    tries = 0
    while len(placed) < count and tries < FIRST_SIGN_TRIES + MORE_SIGN_TRIES * (count - 1):
        tries += 1
        surface = chosen or candidates[int(rng.choice(len(candidates), p=sizes / sizes.sum()))]
        u, v = surface.pixels[int(rng.integers(len(surface.pixels)))]
        cid = CATEGORY_IDS[(first_class + len(placed)) % len(CATEGORY_IDS)]
        sign = place_sign(frame, valid, surface, (int(u), int(v)), up, float(rng.uniform(-roll_spread, roll_spread)),
                          cid, occupied)
        if sign is None:
            if chosen is None and tries >= FIRST_SIGN_TRIES:
                break
            continue
        placed.append(sign)
        chosen = surface
        occupied |= sign.footprint
    return placed


# ------------------------------------------------------------------------------------------ appearance
def estimate_blur_sigma(grey: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    """The Gaussian blur (sigma, px) of an image, from the gradient ratio at its edges.

    At an edge blurred by sigma, re-blurring by s0 lowers the gradient by
    ``R = sqrt((sigma^2 + s0^2 + c) / (sigma^2 + c))`` (Zhuo and Sim 2011; c = 1/3 is the central
    difference's own spread), so ``sigma^2 = s0^2 / (R^2 - 1) - c``. The median over the edge
    pixels is returned: it includes the pixel's own footprint (sigma about 0.29 for a perfectly
    sharp image), and small blurs read about 0.2 px high.

    Args:
        grey: (H, W) float32 in 0..1.
        mask: (H, W) bool, where to look (None: everywhere).

    Returns:
        sigma in pixels, or None with fewer than 40 edge pixels.
    """
    grey = grey.astype(np.float32)
    smooth = cv2.GaussianBlur(grey, (0, 0), 1.0)
    edges = cv2.Canny(np.clip(smooth * 255 + 0.5, 0, 255).astype(np.uint8), 20, 50) > 0
    if mask is not None:
        edges &= mask

    def gradient(img: np.ndarray) -> np.ndarray:
        gx = np.zeros_like(img)
        gy = np.zeros_like(img)
        gx[:, 1:-1] = (img[:, 2:] - img[:, :-2]) / 2
        gy[1:-1] = (img[2:] - img[:-2]) / 2
        return np.hypot(gx, gy)

    g1, g2 = gradient(grey), gradient(cv2.GaussianBlur(grey, (0, 0), BLUR_PROBE_SIGMA))
    strong = edges & (g1 > 0.02)
    if strong.sum() < 40:
        return None
    ratio = g1[strong] / np.maximum(g2[strong], 1e-6)
    ratio = ratio[ratio > 1.0005]
    if len(ratio) < 40:
        return None
    var = BLUR_PROBE_SIGMA ** 2 / (ratio ** 2 - 1) - 1 / 3
    return float(np.sqrt(max(float(np.median(var)), 0.0)))


def estimate_noise_sigma(img: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
    """Per-channel noise std of an image over ``mask``, robust to edges: the median absolute
    response to Immerkaer's (1996) Laplacian difference kernel, which is 6 sigma for white noise.

    Args:
        img: (H, W, C) float32.
        mask: (H, W) bool, where to measure (eroded by one pixel so the kernel stays inside).

    Returns:
        (C,) float32, or None with fewer than 20 pixels to measure.
    """
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0).astype(bool)
    if inner.sum() < 20:
        return None
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    out = []
    for c in range(img.shape[2]):
        response = cv2.filter2D(img[..., c].astype(np.float32), -1, kernel, borderType=cv2.BORDER_REFLECT)
        out.append(1.4826 * float(np.median(np.abs(response[inner]))) / 6.0)
    return np.array(out, np.float32)


def _normalised_blur(values: np.ndarray, weight: np.ndarray, sigma: float) -> np.ndarray:
    """Normalised convolution: a (h, w, C) field where only ``weight`` (h, w) pixels were measured,
    spread over the rest by a Gaussian of ``sigma`` px."""
    w = cv2.GaussianBlur(weight.astype(np.float32), (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    v = cv2.GaussianBlur(values * weight[..., None].astype(np.float32), (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
    return v / np.maximum(w, 1e-6)[..., None]


def sign_layer(sign: Placement, K: np.ndarray, box: tuple[int, int, int, int], rng: np.random.Generator,
               size_m: float = PLACARD_SIZE_M) -> tuple[np.ndarray, np.ndarray]:
    """The placard over the image window ``box`` = (x0, y0, x1, y1): premultiplied linear reflectance
    (h, w, 3) float32 and coverage (h, w) float32, rendered at :data:`SUPERSAMPLING`x."""
    x0, y0, x1, y1 = box
    ss = SUPERSAMPLING
    top_left = sign.centre - (sign.right + sign.down) * size_m / 2
    plane = PrintPlane("board", "", top_left, sign.right, sign.down, (size_m, size_m))
    span = float(np.ptp(sign.tips, axis=0).max())
    art = placard_level(sign.category_id, int(math.ceil(span * ss)))
    n = art.shape[0]
    rgba = art.astype(np.float32) / 255.0
    alpha = rgba[..., 3:]
    linear = printed_look(rgba[..., :3], rng) ** np.float32(2.2)
    premultiplied = np.concatenate([linear * alpha, alpha], axis=2)
    M = texel_to_image(plane, K, (n, n), ss, (x0, y0))
    big = cv2.warpPerspective(premultiplied, M, ((x1 - x0) * ss, (y1 - y0) * ss), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    small = cv2.resize(big, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return small[..., :3], small[..., 3]


def paste_signs(frame: Frame, signs: list[Placement], rng: np.random.Generator,
                size_m: float = PLACARD_SIZE_M) -> np.ndarray:
    """The frame's colour with ``signs`` printed on it, lit, blurred and noisy like their
    surroundings (see the module docstring). Returns (H, W, 3) uint8."""
    rgb = frame.rgb
    H, W = rgb.shape[:2]
    srgb = rgb.astype(np.float32) / 255.0
    linear = srgb ** np.float32(2.2)
    luma = linear @ LUMA
    white = max(float(np.percentile(luma, 99)), 1e-3)
    grey_world = linear.reshape(-1, 3).mean(axis=0) + 1e-4
    grey_world /= float(grey_world @ LUMA)
    # an undistorted frame's corners are black fill, and its curved border the sharpest edge in it
    seen = cv2.erode((rgb.max(axis=2) > 0).astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
    frame_blur = estimate_blur_sigma(srgb @ LUMA, seen)
    valid = valid_depth(frame.depth)
    all_signs = np.zeros((H, W), bool)
    for s in signs:
        all_signs |= s.footprint
    out = linear.copy()
    noise_layers = []
    for sign in signs:
        span = float(np.ptp(sign.tips, axis=0).max())
        margin = int(math.ceil(max(8.0, 0.6 * span)))
        lo = np.floor(sign.tips.min(axis=0)).astype(int) - margin
        hi = np.ceil(sign.tips.max(axis=0)).astype(int) + margin + 1
        x0, y0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        x1, y1 = min(int(hi[0]), W), min(int(hi[1]), H)
        window = (slice(y0, y1), slice(x0, x1))
        footprint = sign.footprint[window].astype(np.uint8)
        # the surface around the sign: within reach, on its plane, off every sign
        near = cv2.dilate(footprint, np.ones((3, 3), np.uint8), iterations=2).astype(bool)
        points = np.zeros((y1 - y0, x1 - x0), bool)
        sub_valid = valid[window]
        pts = _points(frame.depth, frame.K, sub_valid, (x0, y0))
        on_plane = np.abs(pts @ sign.normal + float(-sign.normal @ sign.centre)) <= FLAT_MAX_SIGMAS * depth_sigma(pts[:, 2])
        points[sub_valid] = on_plane
        ring = points & ~near & ~all_signs[window] & seen[window]
        if ring.sum() < 30:  # a sign whose surroundings have no depth: the window's colour still lights it
            ring = ~near & ~all_signs[window] & seen[window]
        local = _normalised_blur(linear[window], ring, max(2.0, 0.35 * span))
        local_luma = np.maximum(local @ LUMA, 1e-4)
        chroma = np.sqrt(local / local_luma[..., None] * grey_world)
        chroma /= np.maximum(chroma @ LUMA, 1e-4)[..., None]
        # white paper is as bright as the surface around it when that is white, brighter when darker
        paper = np.clip(np.sqrt(local_luma * white) * float(np.exp(rng.uniform(-0.12, 0.12))), local_luma * 0.9, 1.0)
        light = chroma * (paper / PAPER_WHITE_LINEAR)[..., None]
        reflectance, cover = sign_layer(sign, frame.K, (x0, y0, x1, y1), rng, size_m)
        local_blur = estimate_blur_sigma(srgb[window] @ LUMA, ring)
        sigma = local_blur if local_blur is not None else frame_blur
        extra = math.sqrt(max((sigma or 0.0) ** 2 - 1 / 12, 0.0))  # the render has the pixel's own 1/12 px^2
        if extra > 0.15:
            reflectance = cv2.GaussianBlur(reflectance, (0, 0), extra)
            cover = cv2.GaussianBlur(cover, (0, 0), extra)
        out[window] = out[window] * (1 - cover[..., None]) + reflectance * light
        noise = estimate_noise_sigma(srgb[window], ring)
        if noise is not None:
            ring_luma = max(float(np.median(local_luma[ring])) if ring.any() else white, 1e-4)
            noise_layers.append((window, cover, noise, ring_luma))
    result = np.clip(out, 0, 1) ** np.float32(1 / 2.2)
    for window, cover, noise, ring_luma in noise_layers:
        # shot noise: the std grows with the square root of the light the pixel collected
        scale = np.sqrt(np.clip((out[window] @ LUMA) / ring_luma, 0.25, 4.0))
        grain = rng.standard_normal(result[window].shape, dtype=np.float32) * noise
        result[window] += grain * (cover * scale)[..., None]
    return np.clip(result * 255 + 0.5, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------------------------ frames
@dataclass(frozen=True)
class FramePlan:
    """One output frame: ``index`` (its stem and id - 1), the source frame it starts from, its slot."""

    index: int
    source_index: int
    slot: str
    seed: int


def frame_plans(count: int, sources: int, seed: int) -> list[FramePlan]:
    """The output frames: source frames round robin (evenly spread when ``count`` < ``sources``),
    each frame's :data:`SLOTS` entry shifted by its source frame, so every source frame gets every
    slot."""
    if count < 1:
        raise DatasetError(f"--count must be at least 1, got {count}")
    plans = []
    for i in range(count):
        s = i % sources if count >= sources else i * sources // count
        variant = i // sources if count >= sources else 0
        plans.append(FramePlan(i, s, SLOTS[(variant + s) % len(SLOTS)], frame_seed(seed, i)))
    return plans


@dataclass(frozen=True)
class SourceJob:
    """The output frames of one source frame (planes are found once per source frame)."""

    source: SourceRef
    source_index: int
    plans: tuple[FramePlan, ...]
    root: str


@dataclass(frozen=True)
class FrameResult:
    """What a worker wrote for one planned frame: its record and annotations, or why it was skipped."""

    plan: FramePlan
    record: dict[str, Any] | None
    annotations: list[dict[str, Any]]
    skipped: str | None = None
    depth_dropped: int = 0


def _bin(value: float, step: float) -> float:
    return round(round(value / step) * step, 3)


def carried_annotations(frame: Frame) -> list[dict[str, Any]]:
    """The source frame's own ground truth (COCO, ids filled later): it stays true after pasting."""
    W, H = frame.size
    out = []
    for box, cid, poly in zip(frame.gt_boxes, frame.gt_classes, frame.gt_polygons or [np.zeros((0, 2))] * len(frame.gt_boxes)):
        if len(poly) >= 3:
            out.append(sign_annotation(int(cid), np.asarray(poly, np.float64), W, H))
        else:
            x0, y0, x1, y1 = (float(c) for c in box)
            out.append({"category_id": int(cid), "bbox": [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)],
                        "area": round((x1 - x0) * (y1 - y0), 2), "iscrowd": 0})
    return out


def composite_frame(frame: Frame, surfaces: FrameSurfaces, plan: FramePlan) -> tuple[np.ndarray, dict[str, Any], list[dict[str, Any]]] | str:
    """Paste the signs of ``plan`` on ``frame``: (rgb (H, W, 3) uint8, record metadata, annotations),
    or the reason no sign fits."""
    rng = np.random.default_rng(plan.seed)
    carried = carried_annotations(frame)
    meta: dict[str, Any] = {"surface": "none", "source_frame": frame.stem, "seed": plan.seed}
    gravity = frame.gravity
    if gravity is not None:
        meta["gravity"] = [round(float(g), 6) for g in gravity]
    if plan.slot == "none":
        meta["signs"] = []
        return frame.rgb, meta, carried
    H, W = frame.depth.shape
    occupied = np.zeros((H, W), bool)
    for box in frame.gt_boxes:  # the source's own signs stay visible
        x0, y0, x1, y1 = np.round(box).astype(int)
        occupied[max(y0, 0):max(y1 + 1, 0), max(x0, 0):max(x1 + 1, 0)] = True
    count = int(rng.integers(SIGNS_PER_FRAME[0], SIGNS_PER_FRAME[1] + 1))
    first_class = (plan.index * 3) % len(CATEGORY_IDS)
    signs, kind = [], plan.slot
    for kind in (plan.slot, SURFACES[1 - SURFACES.index(plan.slot)]):
        signs = place_signs(frame, surfaces, kind, count, first_class, rng, occupied)
        if signs:
            break
    if not signs:
        found = ", ".join(f"{len(surfaces.of_kind(k))} {k}" for k in SURFACES)
        return f"no flat, fully measured spot for a {PLACARD_SIZE_M:g} m sign ({found} surfaces)"
    rgb = paste_signs(frame, signs, rng)
    first = signs[0]
    meta.update({"surface": kind, "angle_deg": _bin(first.angle_deg, ANGLE_BIN_DEG),
                 "distance_m": _bin(first.distance_m, DISTANCE_BIN_M), "signs": [s.record(kind) for s in signs]})
    meta["angle_deg"] = int(meta["angle_deg"])
    anns = [sign_annotation(s.category_id, s.tips, W, H) for s in signs]
    return rgb, meta, carried + anns


_SOURCES: dict[tuple, Any] = {}


def _open(ref: SourceRef):
    """The source of ``ref``, opened once per process."""
    key = (ref.spec, tuple(sorted((k, repr(v)) for k, v in ref.options.items())))
    if key not in _SOURCES:
        _SOURCES[key] = as_source(ref)
    return _SOURCES[key]


def write_source_frame(job: SourceJob) -> list[FrameResult]:
    """Composite and write the planned frames of one source frame."""
    source = _open(job.source)
    frame = source[job.source_index]
    if not valid_depth(frame.depth).any():
        why = f"source frame {frame.stem} has no valid depth"
        return [FrameResult(p, None, [], why) for p in job.plans]
    surfaces = frame_surfaces(frame)
    scale = float(source.intrinsics.depth_scale)
    units, dropped = depth_units(frame.depth, scale)
    depth_png = encode_depth_png(units)
    root = Path(job.root)
    results = []
    for plan in job.plans:
        made = composite_frame(frame, surfaces, plan)
        if isinstance(made, str):
            results.append(FrameResult(plan, None, [], f"source frame {frame.stem}: {made}"))
            continue
        rgb, meta, anns = made
        stem = f"{plan.index:06d}"
        ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
        if not ok:
            raise RuntimeError("PNG encoding failed")
        (root / "color" / f"{stem}.png").write_bytes(png.tobytes())
        (root / "depth" / f"{stem}.png").write_bytes(depth_png)
        record = {"id": plan.index + 1, "file_name": f"color/{stem}.png", "width": frame.size[0], "height": frame.size[1],
                  **meta}
        if not np.allclose(frame.K, source.intrinsics.K):
            record["intrinsic_matrix"] = [float(v) for v in np.asarray(frame.K).T.reshape(-1)]
        results.append(FrameResult(plan, record, anns, None, dropped))
    return results


@dataclass(frozen=True)
class CompositeSummary:
    """What :func:`write_composite` wrote and skipped."""

    frames: int
    signs: int
    by_surface: dict[str, int]
    skipped: tuple[str, ...]
    depth_dropped: int

    def lines(self) -> list[str]:
        parts = ", ".join(f"{n} {k}" for k, n in self.by_surface.items())
        out = [f"{self.frames} frames ({parts}), {self.signs} signs"]
        if self.depth_dropped:
            out.append(f"{self.depth_dropped} depth pixels beyond the 16-bit range written as 0")
        if self.skipped:
            reasons: dict[str, int] = {}
            for why in self.skipped:
                reasons[why] = reasons.get(why, 0) + 1
            out.append(f"skipped {len(self.skipped)} planned frames:")
            out += [f"  {n} x {why}" for why, n in sorted(reasons.items())]
        return out


def write_composite(root: Path, source: SourceRef, count: int | None, seed: int, workers: int,
                    name: str | None = None) -> tuple[dict[str, Any], CompositeSummary]:
    """Write the composite benchmark of ``source`` into the folder ``root`` (the caller stages it)
    and return its COCO dict and a summary. ``count`` None: :data:`VARIANTS_PER_SOURCE_FRAME` per
    source frame. Raises DatasetError naming the source when it has no frames or no frame could
    take a sign."""
    try:
        opened = _open(source)
    except DatasetError as exc:
        raise DatasetError(f"--onto: {exc}") from None
    n_frames = len(opened)
    where = opened.root
    if n_frames == 0:
        raise DatasetError(f"--onto {where}: the source has no frames")
    plans = frame_plans(VARIANTS_PER_SOURCE_FRAME * n_frames if count is None else count, n_frames, seed)
    root = Path(root)
    for sub in ("color", "depth"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    intr = opened.intrinsics
    write_intrinsics(root / "camera_intrinsic.json", intr.width, intr.height, intr.K, intr.depth_scale)
    by_source: dict[int, list[FramePlan]] = {}
    for p in plans:
        by_source.setdefault(p.source_index, []).append(p)
    jobs = [SourceJob(source, s, tuple(ps), str(root)) for s, ps in sorted(by_source.items())]
    results = sorted((r for rs in parallel_map(write_source_frame, jobs, workers, len(jobs), f"synth {name or root.name}")
                      for r in rs), key=lambda r: r.plan.index)
    images, annotations, skipped = [], [], []
    by_surface = {"vertical": 0, "horizontal": 0, "none": 0}
    for r in results:
        if r.record is None:
            skipped.append(r.skipped or "")
            continue
        images.append(r.record)
        by_surface[r.record["surface"]] += 1
        for a in r.annotations:
            annotations.append({"id": len(annotations) + 1, "image_id": r.record["id"], **a})
    signed = by_surface["vertical"] + by_surface["horizontal"]
    if not signed:
        reasons = "; ".join(sorted(set(skipped))) or "no frame"
        raise DatasetError(f"--onto {where}: no frame could take a sign ({reasons})")
    summary = CompositeSummary(len(images), sum(len(i["signs"]) for i in images), by_surface, tuple(skipped),
                               sum(r.depth_dropped for r in results if r.record is not None))
    coco = {"info": {"description": "hazviz composite benchmark: placards pasted onto the planes of a recording",
                     "protocol": PROTOCOL, "source": str(where), "placard_size_m": PLACARD_SIZE_M, "seed": seed,
                     "skipped": list(skipped)},
            "images": images, "annotations": annotations, "categories": coco_categories()}
    (root / "annotations.json").write_text(json.dumps(coco, indent=1) + "\n", encoding="utf-8")
    return coco, summary
