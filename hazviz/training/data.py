"""The canonical-view detector's training data: YOLO crops on disk, kept in memory, and their augmentation.

Training data are the synthetic generator's canonical 320² crops in YOLO format
(``data/canonical/yolo/``). Augmentation jitters scale and position, and degrades the pixels as
real cameras and placards do (:mod:`hazviz.synth.photometric`). It never flips (placards carry
digits and text) and never warps perspective: the method's premise is that the detector never has to learn it.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from hazviz.synth.photometric import random_degradation
from hazviz.training.model import INPUT

DEFAULT_DATA = Path("data/canonical/yolo")


def yolo_items(root: Path, split: str) -> list[tuple[Path, Path]]:
    """(image, label) paths of ``root/images/split`` whose label file exists (sorted by stem).

    YOLO class ``c`` is category ``c + 1`` (the export writes classes in category-id order).
    """
    image_dir = root / "images" / split
    label_dir = root / "labels" / split
    if not image_dir.is_dir():
        return []
    out = []
    for img in sorted(p for p in image_dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")):
        label = label_dir / f"{img.stem}.txt"
        if label.exists():
            out.append((img, label))
    return out


def to_pixel_boxes(rows: np.ndarray, w: int, h: int) -> np.ndarray:
    """YOLO rows ``c, cx, cy, bw, bh`` (normalised) -> (M, 5) ``category_id, x0, y0, x1, y1`` pixels."""
    if len(rows) == 0:
        return np.zeros((0, 5), np.float32)
    c, cx, cy, bw, bh = rows.T
    return np.stack([c + 1, (cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h], 1).astype(np.float32)


class CanonicalSet:
    """The crops of one split, decoded once and kept in memory (uint8) with their pixel boxes.

    :meth:`refresh` picks up crops written since the last call, so training can start while the
    synthetic export is still running; a crop that does not decode yet (being written) waits.
    """

    def __init__(self, root: Path, split: str):
        self.root, self.split = root, split
        self.paths: list[Path] = []
        self.images: list[np.ndarray] = []
        self.boxes: list[np.ndarray] = []
        self._known: set[Path] = set()
        self.refresh()

    def refresh(self) -> int:
        """Load crops not seen before; returns how many were added."""
        added = 0
        for img_path, label in yolo_items(self.root, self.split):
            if img_path in self._known:
                continue
            bgr = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
            text = label.read_text()
            if bgr is None or (text and not text.endswith("\n") and len(text.split()) % 5):
                continue  # still being written
            rows = np.array(text.split(), np.float64).reshape(-1, 5)
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            self._known.add(img_path)
            self.paths.append(img_path)
            self.images.append(rgb)
            self.boxes.append(to_pixel_boxes(rows, rgb.shape[1], rgb.shape[0]))
            added += 1
        return added

    def __len__(self) -> int:
        return len(self.images)


def augment(rgb: np.ndarray, boxes: np.ndarray, rng: np.random.Generator, size: int = INPUT,
            scale_range: tuple[float, float] = (0.8, 1.25), smear_max: float = 1.0,
            photometric: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Photometric and scale/position jitter; no flips, no rotation, no perspective.

    The photometric part is :func:`hazviz.synth.photometric.random_degradation` (exposure, gain
    noise, motion and defocus blur, JPEG, glare, colour cast, print fading) at ``photometric``
    strength.

    ``smear_max`` > 1 also blurs 30 % of the crops along one axis (down- and up-sampling by up to
    that factor), as the rectifying warp does to a sign seen at a grazing angle.

    Args:
        rgb: (H, W, 3) uint8.
        boxes: (M, 5) ``category_id, x0, y0, x1, y1``.

    Returns:
        (size, size, 3) uint8 and the boxes that stay at least 60 % visible, clipped.
    """
    h, w = rgb.shape[:2]
    s = math.exp(rng.uniform(math.log(scale_range[0]), math.log(scale_range[1])))
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    img = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    # place the scaled image on a size² canvas at a random offset (crop when larger, pad when smaller)
    ox = int(rng.integers(min(0, size - nw), max(0, size - nw) + 1))
    oy = int(rng.integers(min(0, size - nh), max(0, size - nh) + 1))
    fill = img.reshape(-1, 3).mean(0) if rng.random() < 0.5 else rng.integers(0, 256, 3)
    canvas = np.empty((size, size, 3), np.uint8)
    canvas[:] = np.asarray(fill, np.uint8)
    sx0, sy0 = max(0, -ox), max(0, -oy)
    dx0, dy0 = max(0, ox), max(0, oy)
    cw, ch = min(nw - sx0, size - dx0), min(nh - sy0, size - dy0)
    canvas[dy0:dy0 + ch, dx0:dx0 + cw] = img[sy0:sy0 + ch, sx0:sx0 + cw]
    out_boxes = boxes.copy()
    out_boxes[:, 1:] = boxes[:, 1:] * s + np.array([ox, oy, ox, oy], np.float32)
    clipped = out_boxes.copy()
    clipped[:, 1:] = np.clip(out_boxes[:, 1:], 0, size)
    area = lambda b: np.clip(b[:, 3] - b[:, 1], 0, None) * np.clip(b[:, 4] - b[:, 2], 0, None)  # noqa: E731
    visible = area(clipped) >= 0.6 * np.maximum(area(out_boxes), 1e-6)
    out_boxes = clipped[visible]

    x = canvas.astype(np.float32)
    if smear_max > 1 and rng.random() < 0.3:
        # resolution loss along one axis: a rectified sign seen at 75 deg yaw was ~20 px wide in the
        # camera and is stretched ~5x by the warp. Only the pixels' resolution changes, not the shape.
        factor = math.exp(rng.uniform(math.log(1.5), math.log(smear_max)))
        small = (max(1, round(size / factor)), size) if rng.random() < 0.8 else (size, max(1, round(size / factor)))
        x = cv2.resize(cv2.resize(x, small, interpolation=cv2.INTER_AREA), (size, size), interpolation=cv2.INTER_LINEAR)
    x = x * rng.uniform(0.75, 1.25) + rng.uniform(-25, 25)            # contrast, brightness
    x = random_degradation(np.clip(x, 0, 255) / 255, rng, photometric)
    x = np.clip(x * 255 + 0.5, 0, 255).astype(np.uint8)
    return x, out_boxes


def degraded_copy(val: CanonicalSet, strength: float, seed: int = 0) -> CanonicalSet:
    """The validation crops through :func:`~hazviz.synth.photometric.random_degradation` (a fixed
    draw per seed), boxes unchanged: how a model holds up in bad light and blur."""
    rng = np.random.default_rng(seed)
    out = CanonicalSet.__new__(CanonicalSet)
    out.root, out.split, out.paths, out.boxes, out._known = val.root, val.split, val.paths, val.boxes, val._known
    out.images = [np.clip(random_degradation(img.astype(np.float32) / 255, rng, strength) * 255 + 0.5, 0, 255).astype(np.uint8)
                  for img in val.images]
    return out
