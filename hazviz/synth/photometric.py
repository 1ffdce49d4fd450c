"""Photometric degradations of an RGB image: what a real camera and a real placard do to the pixels.

Pure functions on ``(H, W, 3)`` float32 RGB images in 0..1 (display-referred sRGB), each with
explicit parameters, plus :func:`random_degradation`, which draws a plausible mix of them. The
detector's training jitters canonical crops with them and the ``wild`` synthetic protocol uses
them for its low-light and glare conditions, so both share one definition of each effect.

None of them moves a pixel's content to another place beyond a blur kernel: the geometry of a
canonical crop, and so its boxes, stays valid.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def exposure(rgb: np.ndarray, stops: float, gamma: float = 1.0) -> np.ndarray:
    """Scale the light by ``2**stops`` in linear space (then apply an extra display ``gamma``), clipped.

    Args:
        rgb: (H, W, 3) float32 0..1.
        stops: exposure change; -2 is a quarter of the light.
        gamma: exponent on the result (> 1 darkens mid-tones).
    """
    lin = np.clip(rgb, 0, 1) ** 2.2 * np.float32(2.0 ** stops)
    return (np.clip(lin, 0, 1) ** (1 / 2.2)) ** np.float32(gamma)


def gain_noise(rgb: np.ndarray, rng: np.random.Generator, gain: float, read_sigma: float = 0.004) -> np.ndarray:
    """Sensor noise of an image taken at analogue ``gain`` (1 = base ISO): shot noise that grows with
    ``sqrt(gain * signal)`` plus read noise that grows with ``gain``, added in linear space.

    Args:
        rgb: (H, W, 3) float32 0..1.
        gain: the amplification that brought a dark exposure back to this brightness.
    """
    lin = np.clip(rgb, 0, 1) ** 2.2
    shot = 0.0006 * gain
    sigma = np.sqrt(shot * lin + (read_sigma * gain) ** 2).astype(np.float32)
    lin = lin + sigma * rng.standard_normal(lin.shape, dtype=np.float32)
    return np.clip(lin, 0, 1) ** (1 / 2.2)


def low_light(rgb: np.ndarray, rng: np.random.Generator, stops: float) -> np.ndarray:
    """A dim scene brought back by gain: the exposure drops by ``stops`` (> 0) and the gain of
    ``2**stops`` restores the brightness but amplifies the noise; the deep shadows lose what the
    sensor never collected (a black level crush)."""
    gain = float(2.0 ** stops)
    noisy = gain_noise(exposure(rgb, -0.35 * stops), rng, gain)
    return np.clip((noisy - 0.02 * stops / 3) / (1 - 0.02 * stops / 3), 0, 1).astype(np.float32)


def motion_blur(rgb: np.ndarray, length_px: float, angle_deg: float) -> np.ndarray:
    """Linear motion blur of ``length_px`` along ``angle_deg`` (0 = horizontal), as a camera that
    moves during the exposure gives. Lengths below 1 px return the image unchanged."""
    if length_px < 1:
        return rgb.astype(np.float32, copy=True)
    k = int(math.ceil(length_px)) | 1
    kernel = np.zeros((k, k), np.float32)
    c = k // 2
    dx, dy = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    for t in np.linspace(-length_px / 2, length_px / 2, max(2, int(length_px * 3))):
        x, y = c + t * dx, c + t * dy
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        for yy, xx, w in ((y0, x0, (1 - fx) * (1 - fy)), (y0, x0 + 1, fx * (1 - fy)),
                          (y0 + 1, x0, (1 - fx) * fy), (y0 + 1, x0 + 1, fx * fy)):
            if 0 <= yy < k and 0 <= xx < k:
                kernel[yy, xx] += w
    kernel /= kernel.sum()
    return cv2.filter2D(rgb.astype(np.float32), -1, kernel, borderType=cv2.BORDER_REFLECT)


def defocus_blur(rgb: np.ndarray, radius_px: float) -> np.ndarray:
    """Out-of-focus blur: a uniform disc of ``radius_px`` (the lens's circle of confusion)."""
    if radius_px < 0.5:
        return rgb.astype(np.float32, copy=True)
    r = int(math.ceil(radius_px))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float32)
    # antialiased disc edge
    kernel = np.clip(radius_px + 0.5 - np.sqrt(xx * xx + yy * yy), 0, 1)
    kernel /= kernel.sum()
    return cv2.filter2D(rgb.astype(np.float32), -1, kernel, borderType=cv2.BORDER_REFLECT)


def jpeg(rgb: np.ndarray, quality: int) -> np.ndarray:
    """A JPEG round trip at ``quality`` (1..100): blocking and ringing of a compressed stream."""
    bgr = cv2.cvtColor(np.clip(rgb * 255 + 0.5, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
    ok, enc = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed at quality {quality}")
    return cv2.cvtColor(cv2.imdecode(enc, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB).astype(np.float32) / 255


def glare(rgb: np.ndarray, centre_xy: tuple[float, float], radius_px: float, strength: float) -> np.ndarray:
    """A specular highlight: light reflected off a glossy surface adds a bright, desaturating spot
    with a Gaussian falloff (``radius_px`` its sigma) that saturates to white at its core when
    ``strength`` >= 1."""
    h, w = rgb.shape[:2]
    yy = (np.arange(h, dtype=np.float32) - np.float32(centre_xy[1]))[:, None]
    xx = (np.arange(w, dtype=np.float32) - np.float32(centre_xy[0]))[None, :]
    spot = np.float32(strength) * np.exp(-(xx * xx + yy * yy) / np.float32(2 * radius_px * radius_px))
    lin = np.clip(rgb, 0, 1) ** 2.2 + spot[..., None]
    return np.clip(lin, 0, 1) ** (1 / 2.2)


def colour_cast(rgb: np.ndarray, gains: tuple[float, float, float]) -> np.ndarray:
    """Per-channel gains in linear space: a wrong white balance or a coloured light source."""
    lin = np.clip(rgb, 0, 1) ** 2.2 * np.asarray(gains, np.float32)
    return np.clip(lin, 0, 1) ** (1 / 2.2)


def print_fading(rgb: np.ndarray, amount: float, tint: tuple[float, float, float] = (1.0, 0.97, 0.88)) -> np.ndarray:
    """Sun-faded print: the inks lose saturation and density towards the paper's (yellowed) white.

    Args:
        amount: 0 (new) .. 1 (washed out).
    """
    a = np.float32(np.clip(amount, 0, 1))
    grey = rgb.mean(axis=2, keepdims=True)
    desat = rgb + (grey - rgb) * (0.7 * a)
    paper = np.asarray(tint, np.float32)
    return np.clip(desat + (paper - desat) * (0.45 * a), 0, 1).astype(np.float32)


def random_degradation(rgb: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """A random mix of the effects above, each with its own probability, in the order the light
    meets them: the print fades, the light is coloured, glare reflects off the surface, the exposure
    is off, the lens and the motion blur, the sensor adds gain noise, the stream is compressed.

    ``strength`` scales the probabilities (0 = unchanged image, 1 = the training mix).

    Args:
        rgb: (H, W, 3) float32 0..1.

    Returns:
        (H, W, 3) float32 0..1.
    """
    p = lambda base: rng.random() < base * strength  # noqa: E731
    h, w = rgb.shape[:2]
    x = rgb.astype(np.float32, copy=True)
    if p(0.2):
        x = print_fading(x, rng.uniform(0.15, 0.8))
    if p(0.5):
        x = colour_cast(x, tuple(np.exp(rng.uniform(-0.25, 0.25, 3))))
    if p(0.15):
        x = glare(x, (rng.uniform(0, w), rng.uniform(0, h)), rng.uniform(0.04, 0.2) * max(h, w), rng.uniform(0.3, 1.5))
    if p(0.6):
        x = exposure(x, rng.uniform(-1.5, 1.2), rng.uniform(0.8, 1.25))
    if p(0.25):
        x = defocus_blur(x, rng.uniform(0.7, 2.5))
    if p(0.25):
        x = motion_blur(x, rng.uniform(2, 12), rng.uniform(0, 180))
    if p(0.25):
        x = low_light(x, rng, rng.uniform(1, 4))
    elif p(0.3):
        x = gain_noise(x, rng, rng.uniform(1, 6))
    if p(0.35):
        x = jpeg(x, int(rng.integers(25, 95)))
    return np.clip(x, 0, 1).astype(np.float32)
