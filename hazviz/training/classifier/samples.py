"""The classifier's crop samples: true sign boxes, the boxes the shipped detector draws (on signs,
labelled with the true class, and off them, labelled background) and random background boxes,
gathered from the images of :mod:`.sources`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from hazviz.detect.boxes import box_iou
from hazviz.synth.photos import HELD_OUT_PHOTOS, TRAIN_PHOTOS, load_photos
from hazviz.training.classifier.labels import NAMES, TWIN
from hazviz.training.classifier.sources import canonical_images, paste_placards, texture_images

DETECTOR_FLOOR = 0.1  # the detector boxes mined for training: a little below what the pipeline reads (CLASSIFY_FROM)
POSITIVE_IOU, BACKGROUND_IOU = 0.5, 0.2


@dataclass
class CropSet:
    """Crop samples: ``boxes[i]`` in ``images[image[i]]`` with ``labels[i]`` (0 background, else the
    category id); ``jitter[i]`` says the box is a true box that still needs the detector-like jitter;
    ``twin[i]`` is the image of its skull-swapped twin (the twin's label is :data:`.labels.TWIN` of its own)."""

    images: list[np.ndarray]
    image: np.ndarray   # (N,) int64
    boxes: np.ndarray   # (N, 4) float32 x0, y0, x1, y1
    labels: np.ndarray  # (N,) int64
    jitter: np.ndarray  # (N,) bool
    twin: np.ndarray    # (N,) int64 the image whose pixels differ only by the swapped skull placards, -1 if none

    def __len__(self) -> int:
        return len(self.labels)

    def counts(self) -> dict[str, int]:
        return {NAMES[k]: int((self.labels == k).sum()) for k in range(len(NAMES))}


class SampleBuilder:
    """Collects samples from images with known sign boxes (or none)."""

    def __init__(self, detector: Any, rng: np.random.Generator):
        self.detector, self.rng = detector, rng
        self.images: list[np.ndarray] = []
        self.rows: list[tuple[int, np.ndarray, int, bool, int]] = []

    def add_images(self, images: Sequence[np.ndarray], gts: Sequence[np.ndarray], random_boxes: int = 1,
                   twins: Sequence[np.ndarray] | None = None) -> None:
        """Images with their (M, 5) ``category_id, x0, y0, x1, y1`` sign boxes (M = 0 for photos),
        and optionally each one's skull-swapped twin (:func:`.sources.paste_placards`)."""
        found = self.detector.detect(list(images), DETECTOR_FLOOR, 0.5) if self.detector is not None else [None] * len(images)
        for n, (img, gt, det) in enumerate(zip(images, gts, found)):
            k = len(self.images)
            self.images.append(img)
            t = -1
            if twins is not None:
                t = len(self.images)
                self.images.append(twins[n])
            gt = np.asarray(gt, np.float32).reshape(-1, 5)
            for row in gt:
                if min(row[3] - row[1], row[4] - row[2]) >= 12:
                    self.rows.append((k, row[1:], int(row[0]), True, t if int(row[0]) in TWIN else -1))
            if det is not None and len(det):
                iou = box_iou(det.boxes, gt[:, 1:]) if len(gt) else np.zeros((len(det), 0))
                best = iou.max(1) if iou.shape[1] else np.zeros(len(det))
                for box, b, j in zip(det.boxes, best, iou.argmax(1) if iou.shape[1] else np.zeros(len(det), int)):
                    if b >= POSITIVE_IOU:
                        self.rows.append((k, box, int(gt[j, 0]), False, t if int(gt[j, 0]) in TWIN else -1))
                    elif b < BACKGROUND_IOU:
                        self.rows.append((k, box, 0, False, -1))
            h, w = img.shape[:2]
            for _ in range(random_boxes):
                side = math.exp(self.rng.uniform(math.log(30), math.log(min(h, w, 220))))
                x0, y0 = self.rng.uniform(0, w - side), self.rng.uniform(0, h - side)
                box = np.array([x0, y0, x0 + side, y0 + side], np.float32)
                if not len(gt) or box_iou(box[None], gt[:, 1:]).max() < BACKGROUND_IOU:
                    self.rows.append((k, box, 0, False, -1))

    def build(self) -> CropSet:
        image, boxes, labels, jitter, twin = zip(*self.rows)
        return CropSet(self.images, np.asarray(image, np.int64), np.asarray(boxes, np.float32),
                       np.asarray(labels, np.int64), np.asarray(jitter, bool), np.asarray(twin, np.int64))



def build_sets(canonical: Path, seed: int, composites: int, textures: int, detector: Any) -> tuple[CropSet, CropSet]:
    """The training and validation samples (see :mod:`hazviz.training.classifier`)."""
    rng = np.random.default_rng(seed)
    photos, held_out = load_photos(TRAIN_PHOTOS), load_photos(HELD_OUT_PHOTOS)
    tex_train, tex_val = texture_images(rng, textures), texture_images(rng, max(textures // 4, 6))

    train = SampleBuilder(detector, rng)
    images, gts = canonical_images(canonical, "train")
    train.add_images(images, gts)
    backgrounds = photos + tex_train
    scenes = [paste_placards(backgrounds[int(rng.integers(len(backgrounds)))], rng) for _ in range(composites)]
    train.add_images([s[0] for s in scenes], [s[2] for s in scenes], twins=[s[1] for s in scenes])
    for scale in (0.5, 1.0, 1.6):  # the detector's false positives on clutter at several scales
        scaled = [cv2.resize(p, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
                  for p in backgrounds]
        train.add_images(scaled, [np.zeros((0, 5))] * len(scaled), random_boxes=60)

    val = SampleBuilder(detector, np.random.default_rng(seed + 1))
    images, gts = canonical_images(canonical, "val")
    val.add_images(images, gts)
    for scale in (0.5, 1.0, 1.6):
        scaled = [cv2.resize(p, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
                  for p in held_out + tex_val]
        val.add_images(scaled, [np.zeros((0, 5))] * len(scaled), random_boxes=60)
    return train.build(), val.build()
