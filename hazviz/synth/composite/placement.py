"""Placing a sign on a flat, fully measured spot of a surface (rules: the package docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from hazviz.data.frame import Frame
from hazviz.synth.composite.surfaces import (FLAT_MAX_SIGMAS, FrameSurfaces, Surface, depth_sigma, fit_plane,
                                             valid_depth, window_points)
from hazviz.synth.protocols import CATEGORY_IDS
from hazviz.synth.scene import project

PLACARD_SIZE_M = 0.27  # tip to tip, as the signs a rescue robot meets (the synthetic boards use 0.15 m)
MAX_VIEW_ANGLE_DEG = 75.0
MIN_SIGN_PX = 16.0
EDGE_MARGIN_PX = 2.0
FLAT_RMS_SIGMAS = 1.5
MAX_LOCAL_TILT_DEG = 8.0  # the patch's own fit against the plane it was drawn from
FIRST_SIGN_TRIES = 120
MORE_SIGN_TRIES = 60
SIGN_GAP_PX = 6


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

    Its top is ``up`` projected on a vertical plane (None, or an up along the normal: the direction
    straight up in the image at ``pixel``) and the camera's forward direction projected on a
    horizontal one, then turned by ``roll_deg`` about the normal.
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


@dataclass(frozen=True, eq=False)
class _Spot:
    """A diamond on a fitted plane that keeps the image and view rules, its flatness not yet judged.

    Attributes:
        centre, right, down: (3,) as in :class:`Placement`.
        tips: (4, 2) projected tips, clockwise from the top.
        box: (x0, y0, x1, y1), the window around the tips plus :data:`SIGN_GAP_PX`.
        footprint: (y1 - y0, x1 - x0) bool, the window's pixels under the diamond.
        points: (M, 3) camera-frame points of the footprint's pixels.
        angle_deg, distance_m: as in :class:`Placement`.
    """

    centre: np.ndarray
    right: np.ndarray
    down: np.ndarray
    tips: np.ndarray
    box: tuple[int, int, int, int]
    footprint: np.ndarray
    points: np.ndarray
    angle_deg: float
    distance_m: float


def _centre_fit(depth: np.ndarray, K: np.ndarray, valid: np.ndarray, surface: Surface, pixel: tuple[int, int],
                size_m: float) -> tuple[np.ndarray, float] | None:
    """The plane (unit normal (3,), offset) fitted to the depth (H, W) of a sign-sized disc around
    ``pixel`` = (u, v), or None where under 90 % of the disc is measured and on ``surface``."""
    H, W = depth.shape
    u0, v0 = pixel
    if not valid[v0, u0]:
        return None
    radius = 0.5 * size_m * K[0, 0] / float(depth[v0, u0])
    x0, y0, x1, y1 = _box(np.array([u0 - radius, v0 - radius]), np.array([u0 + radius, v0 + radius]), 0, W, H)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    disc = (xx - u0) ** 2 + (yy - v0) ** 2 <= radius ** 2
    near = disc & valid[y0:y1, x0:x1]
    if near.sum() < 0.9 * disc.sum() or near.sum() < 12:
        return None
    points = window_points(depth, K, near, (x0, y0))
    on_plane = np.abs(points @ surface.normal + surface.offset) <= FLAT_MAX_SIGMAS * depth_sigma(points[:, 2])
    if on_plane.sum() < 0.9 * len(points):
        return None
    normal, offset, _ = fit_plane(points[on_plane])
    return normal, offset


def _projected_tips(K: np.ndarray, centre: np.ndarray, right: np.ndarray, down: np.ndarray, size_m: float,
                    W: int, H: int) -> np.ndarray | None:
    """The diamond's (4, 2) image tips, clockwise from the top, or None when it reaches behind the
    camera or within :data:`EDGE_MARGIN_PX` of the image's edge, or is under :data:`MIN_SIGN_PX`."""
    tips3d = centre + size_m / 2 * np.stack([-down, right, down, -right])
    if np.any(tips3d[:, 2] <= 1e-3):
        return None
    tips = project(K, tips3d)
    lo, hi = tips.min(axis=0), tips.max(axis=0)
    if (np.any(lo < EDGE_MARGIN_PX) or hi[0] > W - 1 - EDGE_MARGIN_PX or hi[1] > H - 1 - EDGE_MARGIN_PX
            or np.any(hi - lo < MIN_SIGN_PX)):
        return None
    return tips


def _diamond_spot(depth: np.ndarray, K: np.ndarray, valid: np.ndarray, surface: Surface,
                  fit: tuple[np.ndarray, float], pixel: tuple[int, int], up: np.ndarray | None, roll_deg: float,
                  size_m: float) -> _Spot | None:
    """The diamond centred on the ray through ``pixel`` on the plane ``fit`` = (normal (3,), offset),
    or None when that plane tilts off ``surface``, the diamond leaves the image, is seen too
    obliquely, or covers a pixel without depth."""
    normal, offset = fit
    H, W = depth.shape
    if math.degrees(math.acos(min(1.0, abs(float(normal @ surface.normal))))) > MAX_LOCAL_TILT_DEG:
        return None
    centre = _ray_on_plane(K, pixel, normal, offset)
    if centre is None:
        return None
    axes = sign_axes(surface.kind, centre, normal, offset, pixel, K, up, roll_deg)
    if axes is None:
        return None
    right, down = axes
    tips = _projected_tips(K, centre, right, down, size_m, W, H)
    if tips is None:
        return None
    distance = float(np.linalg.norm(centre))
    angle = math.degrees(math.acos(min(1.0, abs(float(normal @ centre)) / distance)))
    if angle > MAX_VIEW_ANGLE_DEG:
        return None
    x0, y0, x1, y1 = _box(tips.min(axis=0), tips.max(axis=0), SIGN_GAP_PX, W, H)
    footprint = _footprint(tips - (x0, y0), (y1 - y0, x1 - x0))
    if not footprint.any() or not valid[y0:y1, x0:x1][footprint].all():
        return None
    points = window_points(depth, K, footprint, (x0, y0))
    return _Spot(centre, right, down, tips, (x0, y0, x1, y1), footprint, points, angle, distance)


def _is_flat(points: np.ndarray, normal: np.ndarray, offset: float) -> bool:
    """Whether the (M, 3) ``points`` lie on the plane ``normal . X + offset = 0`` within the sensor's
    noise at their median depth (RMS and worst residual)."""
    residual = np.abs(points @ normal + offset)
    sigma = depth_sigma(float(np.median(points[:, 2])))
    return not (np.sqrt(np.mean(residual ** 2)) > FLAT_RMS_SIGMAS * sigma or residual.max() > FLAT_MAX_SIGMAS * sigma)


def _crowds(spot: _Spot, occupied: np.ndarray) -> bool:
    """Whether ``spot`` comes within :data:`SIGN_GAP_PX` of an ``occupied`` (H, W) pixel."""
    x0, y0, x1, y1 = spot.box
    gap = cv2.dilate(spot.footprint.astype(np.uint8), np.ones((2 * SIGN_GAP_PX + 1,) * 2, np.uint8)).astype(bool)
    return bool((gap & occupied[y0:y1, x0:x1]).any())


def place_sign(frame: Frame, valid: np.ndarray, surface: Surface, pixel: tuple[int, int], up: np.ndarray | None,
               roll_deg: float, category_id: int, occupied: np.ndarray,
               size_m: float = PLACARD_SIZE_M) -> Placement | None:
    """The sign centred at ``pixel`` of ``surface``, or None when the spot fails a rule of the
    package docstring.

    Args:
        valid: (H, W) bool, :func:`valid_depth` of the frame.
        up: (3,) the scene's up in the camera frame, or None when it is not known (vertical signs
            are then upright in the image).
        occupied: (H, W) bool, pixels the sign must keep clear of (other signs).
    """
    depth, K = frame.depth, frame.K
    pixel = (int(pixel[0]), int(pixel[1]))
    fit = _centre_fit(depth, K, valid, surface, pixel, size_m)
    if fit is None:
        return None
    spot = _diamond_spot(depth, K, valid, surface, fit, pixel, up, roll_deg, size_m)
    if spot is None:
        return None
    fit = fit_plane(spot.points)[:2]  # the diamond's own depth, not the disc around its centre
    spot = _diamond_spot(depth, K, valid, surface, fit, pixel, up, roll_deg, size_m)
    if spot is None or not _is_flat(spot.points, *fit) or _crowds(spot, occupied):
        return None
    x0, y0, x1, y1 = spot.box
    full = np.zeros(depth.shape, bool)
    full[y0:y1, x0:x1] = spot.footprint
    return Placement(int(category_id), spot.centre, spot.right, spot.down, fit[0], spot.tips, full, spot.angle_deg,
                     spot.distance_m)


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
    up = surfaces.up  # without a floor, an IMU or a corner: the camera's -y, so a plane's signs all hang alike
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

