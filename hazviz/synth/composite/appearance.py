"""Matching a pasted sign's appearance to its frame: light, colour cast, blur and noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hazviz.data.frame import Frame
from hazviz.synth.composite.placement import PLACARD_SIZE_M, Placement
from hazviz.synth.composite.surfaces import FLAT_MAX_SIGMAS, depth_sigma, valid_depth, window_points
from hazviz.synth.placards import placard_level, printed_look
from hazviz.synth.render import texel_to_image
from hazviz.synth.scene import Plane as PrintPlane

SUPERSAMPLING = 4
PAPER_WHITE_LINEAR = 0.93 ** 2.2  # the printed paper's white (placards.printed_look) in linear light
BLUR_PROBE_SIGMA = 2.0
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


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


@dataclass(frozen=True, eq=False)
class _FrameLook:
    """What the signs of one frame are matched to.

    Attributes:
        srgb: (H, W, 3) float32, the frame's colour in 0..1.
        linear: (H, W, 3) float32, ``srgb`` in linear light.
        white: the frame's white, the 99th percentile of its linear luma.
        grey_world: (3,) float32, the frame's mean linear colour scaled to luma 1.
        seen: (H, W) bool, the pixels of the image proper.
        blur: the frame's blur sigma (px), :func:`estimate_blur_sigma`; None with too few edges.
        valid: (H, W) bool, :func:`valid_depth` of the frame.
    """

    srgb: np.ndarray
    linear: np.ndarray
    white: float
    grey_world: np.ndarray
    seen: np.ndarray
    blur: float | None
    valid: np.ndarray


def _frame_look(frame: Frame) -> _FrameLook:
    rgb = frame.rgb
    srgb = rgb.astype(np.float32) / 255.0
    linear = srgb ** np.float32(2.2)
    luma = linear @ LUMA
    white = max(float(np.percentile(luma, 99)), 1e-3)
    grey_world = linear.reshape(-1, 3).mean(axis=0) + 1e-4
    grey_world /= float(grey_world @ LUMA)
    # an undistorted frame's corners are black fill, and its curved border the sharpest edge in it
    seen = cv2.erode((rgb.max(axis=2) > 0).astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
    return _FrameLook(srgb, linear, white, grey_world, seen, estimate_blur_sigma(srgb @ LUMA, seen),
                      valid_depth(frame.depth))


def _sign_window(sign: Placement, span: float, W: int, H: int) -> tuple[int, int, int, int]:
    """The image window (x0, y0, x1, y1) around ``sign`` whose surface lights it: its tips plus a
    margin that grows with its ``span`` (px)."""
    margin = int(math.ceil(max(8.0, 0.6 * span)))
    lo = np.floor(sign.tips.min(axis=0)).astype(int) - margin
    hi = np.ceil(sign.tips.max(axis=0)).astype(int) + margin + 1
    return max(int(lo[0]), 0), max(int(lo[1]), 0), min(int(hi[0]), W), min(int(hi[1]), H)


def _surround(frame: Frame, look: _FrameLook, sign: Placement, box: tuple[int, int, int, int],
              all_signs: np.ndarray) -> np.ndarray:
    """(h, w) bool over the window ``box``: the surface around the sign, within reach, on its plane
    and off every sign of ``all_signs`` (H, W)."""
    x0, y0, x1, y1 = box
    window = (slice(y0, y1), slice(x0, x1))
    footprint = sign.footprint[window].astype(np.uint8)
    near = cv2.dilate(footprint, np.ones((3, 3), np.uint8), iterations=2).astype(bool)
    points = np.zeros((y1 - y0, x1 - x0), bool)
    sub_valid = look.valid[window]
    pts = window_points(frame.depth, frame.K, sub_valid, (x0, y0))
    on_plane = np.abs(pts @ sign.normal + float(-sign.normal @ sign.centre)) <= FLAT_MAX_SIGMAS * depth_sigma(pts[:, 2])
    points[sub_valid] = on_plane
    ring = points & ~near & ~all_signs[window] & look.seen[window]
    if ring.sum() < 30:  # a sign whose surroundings have no depth: the window's colour still lights it
        ring = ~near & ~all_signs[window] & look.seen[window]
    return ring


def _surface_light(look: _FrameLook, window: tuple[slice, slice], ring: np.ndarray, span: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The light falling on the sign, (h, w, 3) float32 per unit of the placard art's reflectance,
    and the local linear luma (h, w) of the surface ``ring`` it is spread from."""
    local = _normalised_blur(look.linear[window], ring, max(2.0, 0.35 * span))
    local_luma = np.maximum(local @ LUMA, 1e-4)
    chroma = np.sqrt(local / local_luma[..., None] * look.grey_world)
    chroma /= np.maximum(chroma @ LUMA, 1e-4)[..., None]
    # white paper is as bright as the surface around it when that is white, brighter when darker
    paper = np.clip(np.sqrt(local_luma * look.white) * float(np.exp(rng.uniform(-0.12, 0.12))), local_luma * 0.9, 1.0)
    return chroma * (paper / PAPER_WHITE_LINEAR)[..., None], local_luma


def _blurred_like(reflectance: np.ndarray, cover: np.ndarray, sigma: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The sign layer, reflectance (h, w, 3) and coverage (h, w), blurred to a total of ``sigma`` px."""
    extra = math.sqrt(max((sigma or 0.0) ** 2 - 1 / 12, 0.0))  # the render has the pixel's own 1/12 px^2
    if extra > 0.15:
        reflectance = cv2.GaussianBlur(reflectance, (0, 0), extra)
        cover = cv2.GaussianBlur(cover, (0, 0), extra)
    return reflectance, cover


def _with_grain(out: np.ndarray, noise_layers: list[tuple[tuple[slice, slice], np.ndarray, np.ndarray, float]],
                rng: np.random.Generator) -> np.ndarray:
    """The linear image ``out`` (H, W, 3) in sRGB uint8, each sign's window given its surface's noise
    (window, coverage (h, w), per-channel sigma (3,), the surface's luma)."""
    result = np.clip(out, 0, 1) ** np.float32(1 / 2.2)
    for window, cover, noise, ring_luma in noise_layers:
        # shot noise: the std grows with the square root of the light the pixel collected
        scale = np.sqrt(np.clip((out[window] @ LUMA) / ring_luma, 0.25, 4.0))
        grain = rng.standard_normal(result[window].shape, dtype=np.float32) * noise
        result[window] += grain * (cover * scale)[..., None]
    return np.clip(result * 255 + 0.5, 0, 255).astype(np.uint8)


def paste_signs(frame: Frame, signs: list[Placement], rng: np.random.Generator,
                size_m: float = PLACARD_SIZE_M) -> np.ndarray:
    """The frame's colour with ``signs`` printed on it, lit, blurred and noisy like their
    surroundings (see the package docstring). Returns (H, W, 3) uint8."""
    look = _frame_look(frame)
    H, W = frame.rgb.shape[:2]
    all_signs = np.zeros((H, W), bool)
    for s in signs:
        all_signs |= s.footprint
    out = look.linear.copy()
    noise_layers = []
    for sign in signs:
        span = float(np.ptp(sign.tips, axis=0).max())
        box = _sign_window(sign, span, W, H)
        window = (slice(box[1], box[3]), slice(box[0], box[2]))
        ring = _surround(frame, look, sign, box, all_signs)
        light, local_luma = _surface_light(look, window, ring, span, rng)
        reflectance, cover = sign_layer(sign, frame.K, box, rng, size_m)
        local_blur = estimate_blur_sigma(look.srgb[window] @ LUMA, ring)
        reflectance, cover = _blurred_like(reflectance, cover, local_blur if local_blur is not None else look.blur)
        out[window] = out[window] * (1 - cover[..., None]) + reflectance * light
        noise = estimate_noise_sigma(look.srgb[window], ring)
        if noise is not None:
            ring_luma = max(float(np.median(local_luma[ring])) if ring.any() else look.white, 1e-4)
            noise_layers.append((window, cover, noise, ring_luma))
    return _with_grain(out, noise_layers, rng)
