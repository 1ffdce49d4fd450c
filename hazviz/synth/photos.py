"""Real photographs as training backgrounds: the ones scikit-image ships in ``skimage.data``.

Rendered textures are clean; real rooms hold faces, print, machines and clutter that the
detector and the crop classifier must learn to leave alone. ``skimage.data`` ships its images
inside the wheel (each function's docstring names its source and licence), so no download is
needed and nothing is redistributed by hazviz. :data:`HELD_OUT_PHOTOS` are never trained on:
they are kept for measuring false positives on sign-free photographs.
"""

from __future__ import annotations

import functools
from typing import Sequence

import cv2
import numpy as np

# skimage.data photographs (and one microscopy image); HELD_OUT_PHOTOS are only measured on.
TRAIN_PHOTOS = ("astronaut", "brick", "camera", "cell", "clock", "coins", "colorwheel", "grass", "gravel", "horse",
                "hubble_deep_field", "immunohistochemistry", "logo", "moon", "page", "retina", "text",
                "stereo_motorcycle")
HELD_OUT_PHOTOS = ("chelsea", "coffee", "rocket")


def load_photos(names: Sequence[str], max_side: int = 640) -> list[np.ndarray]:
    """The named ``skimage.data`` images as (H, W, 3) uint8 RGB (grey and masks repeated, alpha
    dropped), shrunk to ``max_side``."""
    try:
        import skimage.data
    except ImportError:
        raise SystemExit("real-photo backgrounds need scikit-image: pip install 'hazviz[train]'") from None
    out = []
    for name in names:
        img = getattr(skimage.data, name)()
        img = img[0] if isinstance(img, tuple) else img
        img = np.asarray(img)
        if img.dtype == bool:
            img = img.astype(np.uint8) * 255
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        img = np.ascontiguousarray(img[..., :3]).astype(np.uint8)
        scale = max_side / max(img.shape[:2])
        out.append(cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) if scale < 1 else img)
    return out


@functools.lru_cache(maxsize=len(TRAIN_PHOTOS) + len(HELD_OUT_PHOTOS))
def cached_photo(name: str) -> np.ndarray:
    """One :func:`load_photos` image, decoded once per process (read-only)."""
    img = load_photos([name])[0]
    img.flags.writeable = False
    return img


def photo_patch(photo: np.ndarray, rng: np.random.Generator, size: int) -> np.ndarray:
    """A random square of ``photo`` ((H, W, 3) uint8) at a random scale, resampled to
    (size, size, 3) float32 sRGB in [0, 1], with a random exposure and colour cast so that grey
    photographs and one photograph's many crops do not all look alike."""
    h, w = photo.shape[:2]
    side = int(min(h, w) * rng.uniform(0.3, 1.0))
    side = max(side, 16)
    x0, y0 = int(rng.integers(0, w - side + 1)), int(rng.integers(0, h - side + 1))
    patch = photo[y0:y0 + side, x0:x0 + side]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    out = cv2.resize(patch, (size, size), interpolation=interp).astype(np.float32) / 255
    out = out * rng.uniform(0.6, 1.15) * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.45, 0.8))  # the lens blur the renderer gives its own pixels
    return np.clip(out, 0, 1).astype(np.float32)
