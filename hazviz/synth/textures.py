"""Procedural surface textures (no downloads): board backgrounds, floor, wall and the far scene.

Every texture is generated for a physical size, so its grain has the same size in metres at any
resolution. Values are float32 sRGB in [0, 1], shape (h, w, 3).
"""

from __future__ import annotations

import cv2
import numpy as np

BACKGROUNDS = ("plain", "plywood", "painted", "cardboard", "concrete")
FLOORS = ("concrete", "tiles", "linoleum")


def smooth_noise(rng: np.random.Generator, h: int, w: int, cell_px: float, cell_px_y: float | None = None) -> np.ndarray:
    """(h, w) float32 band-limited noise with unit-ish variance and features of ``cell_px`` pixels
    (``cell_px_y`` vertically if given, for streaks)."""
    cy = max(cell_px if cell_px_y is None else cell_px_y, 1.0)
    cx = max(cell_px, 1.0)
    gh, gw = int(np.ceil(h / cy)) + 3, int(np.ceil(w / cx)) + 3
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    up = cv2.resize(grid, (int(round(gw * cx)), int(round(gh * cy))), interpolation=cv2.INTER_CUBIC)
    oy, ox = int(cy), int(cx)
    return up[oy:oy + h, ox:ox + w]


def fbm(rng: np.random.Generator, h: int, w: int, cell_px: float, octaves: int = 4, gain: float = 0.5) -> np.ndarray:
    """(h, w) float32 fractal noise: octaves of :func:`smooth_noise`, normalised to unit std."""
    out = np.zeros((h, w), np.float32)
    amp = 1.0
    for i in range(octaves):
        out += amp * smooth_noise(rng, h, w, cell_px / 2**i)
        amp *= gain
    return out / max(float(out.std()), 1e-6)


def _tint(base: tuple[float, float, float], rng: np.random.Generator, spread: float) -> np.ndarray:
    return np.clip(np.asarray(base, np.float32) * rng.uniform(1 - spread, 1 + spread, 3).astype(np.float32), 0, 1)


def surface(kind: str, rng: np.random.Generator, size_m: tuple[float, float], px_per_m: float) -> np.ndarray:
    """A texture of ``kind`` for a surface ``size_m`` = (width, height) metres.

    Returns:
        (round(height * px_per_m), round(width * px_per_m), 3) float32 sRGB.
    """
    w = max(int(round(size_m[0] * px_per_m)), 4)
    h = max(int(round(size_m[1] * px_per_m)), 4)
    mm = px_per_m / 1000.0  # pixels per millimetre
    if kind == "plain":  # white/grey foam board or whiteboard
        base = _tint(rng.choice([(0.88, 0.88, 0.86), (0.80, 0.80, 0.79), (0.86, 0.84, 0.78)]), rng, 0.03)
        shade = 0.015 * fbm(rng, h, w, 120 * mm) + 0.006 * smooth_noise(rng, h, w, 1.5 * mm)
        img = base * (1 + shade[..., None])
    elif kind == "plywood":
        light = _tint((0.80, 0.64, 0.44), rng, 0.06)
        dark = _tint((0.60, 0.42, 0.25), rng, 0.06)
        v = np.arange(h, dtype=np.float32)[:, None] / px_per_m  # grain runs along the board's width
        warp = 0.008 * fbm(rng, h, w, 400 * mm, octaves=3) + 0.002 * smooth_noise(rng, h, w, 60 * mm, 12 * mm)
        period = rng.uniform(0.010, 0.022)
        rings = 0.5 + 0.5 * np.sin(2 * np.pi * (v + warp) / period)
        rings = rings**4  # narrow late-wood bands
        fibres = smooth_noise(rng, h, w, 40 * mm, 0.6 * mm)
        mix = np.clip(0.25 + 0.30 * rings + 0.10 * fibres + 0.18 * fbm(rng, h, w, 120 * mm, octaves=3), 0, 1)
        img = light + (dark - light) * mix[..., None]
    elif kind == "painted":  # painted wall or board: flat colour, slight roller marks
        base = _tint(rng.choice([(0.85, 0.83, 0.76), (0.74, 0.80, 0.84), (0.82, 0.80, 0.70),
                                 (0.76, 0.82, 0.74), (0.88, 0.86, 0.84)]), rng, 0.04)
        shade = 0.02 * fbm(rng, h, w, 250 * mm, octaves=3) + 0.012 * smooth_noise(rng, h, w, 1.2 * mm)
        img = base * (1 + shade[..., None])
    elif kind == "cardboard":
        base = _tint((0.66, 0.51, 0.34), rng, 0.05)
        y = np.arange(h, dtype=np.float32)[:, None] / px_per_m
        flutes = 0.015 * np.sin(2 * np.pi * y / 0.008)  # corrugation seen through the liner
        fibres = 0.03 * smooth_noise(rng, h, w, 3 * mm, 0.8 * mm)
        img = base * (1 + (0.04 * fbm(rng, h, w, 100 * mm, 3) + flutes + fibres)[..., None])
    elif kind == "concrete":
        base = _tint((0.60, 0.60, 0.58), rng, 0.05)
        tone = 0.04 * fbm(rng, h, w, 180 * mm, octaves=5)
        speck = 0.05 * smooth_noise(rng, h, w, 1.5 * mm)
        pores = (smooth_noise(rng, h, w, 2.5 * mm) > 2.3).astype(np.float32) * -0.25
        img = base * (1 + (tone + speck + pores)[..., None])
    elif kind == "tiles":
        base = _tint(rng.choice([(0.70, 0.70, 0.68), (0.55, 0.52, 0.48), (0.78, 0.76, 0.70)]), rng, 0.05)
        tile = rng.uniform(0.3, 0.6)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) / px_per_m
        grout = ((np.mod(xx, tile) < 0.006) | (np.mod(yy, tile) < 0.006)).astype(np.float32)
        img = base * (1 + 0.03 * fbm(rng, h, w, 150 * mm, 3)[..., None]) * (1 - 0.35 * grout[..., None])
    elif kind == "linoleum":
        base = _tint(rng.choice([(0.45, 0.50, 0.52), (0.55, 0.47, 0.40), (0.40, 0.42, 0.40)]), rng, 0.05)
        img = base * (1 + (0.05 * fbm(rng, h, w, 60 * mm, 4) + 0.03 * smooth_noise(rng, h, w, 2 * mm))[..., None])
    else:
        raise ValueError(f"unknown surface kind {kind!r}; choose from {BACKGROUNDS + FLOORS}")
    return np.clip(img, 0, 1).astype(np.float32)


def far_scene(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """(h, w, 3) float32 sRGB: an out-of-focus room beyond the depth sensor's range."""
    # furniture, doors and shelves as soft blocks, drawn small and blurred (out of focus)
    sh, sw = max(h // 8, 8), max(w // 8, 8)
    img = np.empty((sh, sw, 3), np.float32)
    img[:] = _tint((0.36, 0.35, 0.33), rng, 0.12)
    for _ in range(int(rng.integers(6, 16))):
        x0, y0 = int(rng.integers(-sw // 4, sw)), int(rng.integers(-sh // 4, sh))
        bw, bh = int(rng.integers(sw // 12, sw // 2)), int(rng.integers(sh // 8, sh))
        grey = rng.uniform(0.12, 0.7)
        colour = np.clip(grey * rng.uniform(0.85, 1.15, 3), 0, 1).astype(np.float32)
        img[max(y0, 0):max(y0 + bh, 0), max(x0, 0):max(x0 + bw, 0)] = colour
    img *= 1 + 0.15 * fbm(rng, sh, sw, sw / 5, octaves=3)[..., None]
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(1.0, 2.5))
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.clip(img, 0.02, 1).astype(np.float32)
