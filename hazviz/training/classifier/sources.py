"""The images the classifier's samples are cut from: ``skimage.data`` photographs
(:mod:`hazviz.synth.photos`), the generator's
textures and out-of-focus rooms, placards pasted onto them (:func:`paste_placards`), and the
generator's canonical crops."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from hazviz.data.frame import CATEGORIES
from hazviz.training.classifier.labels import SKULLS, TWIN


def texture_images(rng: np.random.Generator, count: int, size: tuple[int, int] = (640, 480)) -> list[np.ndarray]:
    """The generator's board, floor and wall textures at random grain scales, and out-of-focus rooms."""
    from hazviz.synth.textures import BACKGROUNDS, FLOORS, far_scene, surface

    kinds = BACKGROUNDS + FLOORS
    out = []
    for i in range(count):
        if i % 6 == 5:
            img = far_scene(rng, size[1], size[0])
        else:
            px_per_m = math.exp(rng.uniform(math.log(300), math.log(1500)))
            img = surface(kinds[i % len(kinds)], rng, (size[0] / px_per_m, size[1] / px_per_m), px_per_m)
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        out.append(np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8))
    return out


def paste_placards(background: np.ndarray, rng: np.random.Generator, size: int = 320
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A composite: up to 6 printed placards, upright within a few degrees, on a crop of
    ``background``, and its twin: the same pixels with every skull placard swapped for the other.

    A pair that differs only where the digit differs shows the classifier the one thing that
    tells the two apart; nothing else in the crop can explain the label.

    Returns:
        (size, size, 3) uint8 composite, its (size, size, 3) uint8 twin, and (M, 5)
        ``category_id, x0, y0, x1, y1`` boxes of the diamonds' tips in the composite (the twin's
        classes are :data:`.labels.TWIN` of these).
    """
    from hazviz.synth.placards import placard_level, printed_look

    h, w = background.shape[:2]
    side = int(min(h, w, rng.uniform(160, 640)))
    x0, y0 = int(rng.integers(0, w - side + 1)), int(rng.integers(0, h - side + 1))
    canvas = cv2.resize(background[y0:y0 + side, x0:x0 + side], (size, size),
                        interpolation=cv2.INTER_AREA if side > size else cv2.INTER_LINEAR).astype(np.float32) / 255
    twin = canvas.copy()
    weights = np.array([3.0 if c in SKULLS else 1.0 for c in CATEGORIES])
    boxes: list[list[float]] = []
    for _ in range(int(rng.integers(1, 7))):
        sign = int(round(math.exp(rng.uniform(math.log(50), math.log(170)))))
        cx, cy = rng.uniform(sign * 0.4, size - sign * 0.4, 2)
        if any(abs(cx - (b[1] + b[3]) / 2) < (sign + b[3] - b[1]) * 0.52 and abs(cy - (b[2] + b[4]) / 2)
               < (sign + b[4] - b[2]) * 0.52 for b in boxes):
            continue  # placards never overlap; neighbours may touch
        cid = int(rng.choice(list(CATEGORIES), p=weights / weights.sum()))
        angle = rng.uniform(-5, 5)
        pad = int(sign * 0.1) + 2
        M = cv2.getRotationMatrix2D((sign / 2 + pad, sign / 2 + pad), angle, 1.0)
        left, top = int(round(cx - sign / 2 - pad)), int(round(cy - sign / 2 - pad))
        print_seed = int(rng.integers(2**31))
        for target, c in ((canvas, cid), (twin, TWIN.get(cid, cid))):
            art = cv2.resize(placard_level(c, sign), (sign, sign), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
            art = cv2.warpAffine(cv2.copyMakeBorder(art, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0), M,
                                 (sign + 2 * pad, sign + 2 * pad), flags=cv2.INTER_LINEAR)
            rgb, alpha = printed_look(art[..., :3], np.random.default_rng(print_seed)), art[..., 3:]
            l0, t0 = max(left, 0), max(top, 0)
            r0, b0 = min(left + art.shape[1], size), min(top + art.shape[0], size)
            sl = (slice(t0 - top, b0 - top), slice(l0 - left, r0 - left))
            target[t0:b0, l0:r0] = alpha[sl] * rgb[sl] + (1 - alpha[sl]) * target[t0:b0, l0:r0]
        tips = np.array([[sign / 2, 0], [sign, sign / 2], [sign / 2, sign], [0, sign / 2]]) + pad
        tips = tips @ M[:, :2].T + M[:, 2] + [left, top]
        lo, hi = np.clip(tips.min(0), 0, size), np.clip(tips.max(0), 0, size)
        boxes.append([cid, lo[0], lo[1], hi[0], hi[1]])
    # light falls off across the scene; the camera's own effects come with each crop's degradation
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size - 0.5
    light = (1 + rng.uniform(-0.35, 0.35) * xx + rng.uniform(-0.35, 0.35) * yy)[..., None]
    to_uint8 = lambda x: np.clip(x * light * 255 + 0.5, 0, 255).astype(np.uint8)  # noqa: E731
    return to_uint8(canvas), to_uint8(twin), np.asarray(boxes, np.float32).reshape(-1, 5)


def canonical_images(root: Path, split: str, limit: int | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The generator's canonical crops of one split and their (M, 5) boxes."""
    from hazviz.training.data import CanonicalSet

    data = CanonicalSet(root, split)
    if not len(data):
        raise SystemExit(f"{root}: no canonical {split} crops (write them with hazviz synth OUT --protocol canonical)")
    n = len(data) if limit is None else min(limit, len(data))
    return data.images[:n], data.boxes[:n]
