"""Batches of crops: detector-like box jitter, a camera's degradation, skull twins drawn alike,
and the per-sample draw probabilities."""

from __future__ import annotations

import math

import cv2
import numpy as np

from hazviz.data.frame import CATEGORIES
from hazviz.detect.classify import crop_boxes
from hazviz.synth.photometric import random_degradation
from hazviz.training.classifier.labels import MARGIN, SIZE, SKULL_WEIGHT, SKULLS, TWIN
from hazviz.training.classifier.samples import CropSet


def jittered_box(box: np.ndarray, rng: np.random.Generator, true_box: bool) -> np.ndarray:
    """A detector-like box around ``box``: a true box moves ±12 % of its size and scales ±15 %
    (its height 0-10 % short, as the detector's are); a detector box only ±3 %."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    shift, scale = (0.12, 0.15) if true_box else (0.03, 0.03)
    cx = (x0 + x1) / 2 + rng.uniform(-shift, shift) * w
    cy = (y0 + y1) / 2 + rng.uniform(-shift, shift) * h
    s = math.exp(rng.uniform(math.log(1 - scale), math.log(1 + scale)))
    w, h = w * s, h * s * (rng.uniform(0.9, 1.0) if true_box else 1.0)
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], np.float32)


def degrade(crop: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """A camera's and a warp's effects on one (S, S, 3) uint8 crop: roll, a one-axis smear,
    contrast and brightness, and :func:`random_degradation`."""
    s = crop.shape[0]
    x = crop
    if rng.random() < 0.5:
        M = cv2.getRotationMatrix2D((s / 2, s / 2), rng.uniform(-4, 4), 1.0)
        x = cv2.warpAffine(x, M, (s, s), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    x = x.astype(np.float32)
    if rng.random() < 0.25 * strength:  # a grazing view rectified: resolution lost along one axis
        f = math.exp(rng.uniform(math.log(1.5), math.log(5.0)))
        small = (max(1, round(s / f)), s) if rng.random() < 0.8 else (s, max(1, round(s / f)))
        x = cv2.resize(cv2.resize(x, small, interpolation=cv2.INTER_AREA), (s, s), interpolation=cv2.INTER_LINEAR)
    x = x * rng.uniform(0.75, 1.25) + rng.uniform(-25, 25)
    x = random_degradation(np.clip(x, 0, 255) / 255, rng, strength)
    return np.clip(x * 255 + 0.5, 0, 255).astype(np.uint8)


def make_batch(data: CropSet, index: np.ndarray, rng: np.random.Generator, augment: bool = True,
               strength: float = 1.0, twins: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(B, S, S, 3) uint8 crops of the samples at ``index`` (degraded at ``strength`` when
    ``augment``) and their (B,) labels. With ``twins`` every sample that has a skull-swapped twin
    brings it along, cropped and degraded exactly alike, so B can reach twice ``len(index)``."""
    jobs = [(data.image[i], data.labels[i], i) for i in index]
    if twins:
        jobs += [(data.twin[i], TWIN.get(int(data.labels[i]), int(data.labels[i])), i) for i in index if data.twin[i] >= 0]
        jobs.sort(key=lambda j: j[2])  # each twin beside its sample, for the reader of a batch
    seeds = {int(i): int(rng.integers(2**63)) for i in index}
    out = np.empty((len(jobs), SIZE, SIZE, 3), np.uint8)
    labels = np.empty(len(jobs), np.int64)
    for k, (image, label, i) in enumerate(jobs):
        r = np.random.default_rng(seeds[int(i)])  # a sample and its twin draw the same jitter and noise
        box = jittered_box(data.boxes[i], r, bool(data.jitter[i])) if augment or data.jitter[i] else data.boxes[i]
        crop = crop_boxes(data.images[image], box[None], SIZE, MARGIN)[0]
        out[k] = degrade(crop, r, strength) if augment else crop
        labels[k] = label
    return out, labels


def sampling_weights(labels: np.ndarray, twin: np.ndarray | None = None, background_share: float = 0.35) -> np.ndarray:
    """Per-sample draw probabilities: each placard class equally likely, the skull pair
    :data:`.labels.SKULL_WEIGHT` times as often,
    background ``background_share`` of the draws."""
    w = np.zeros(len(labels))
    cls_weight = {c: (SKULL_WEIGHT if c in SKULLS else 1.0) for c in CATEGORIES}
    total = sum(cls_weight.values())
    for c, cw in cls_weight.items():
        m = labels == c
        if m.any():
            # within a class, samples with a twin twice as often: each draw teaches the digit twice
            each = np.where(twin[m] >= 0, 2.0, 1.0) if twin is not None else np.ones(int(m.sum()))
            w[m] = (1 - background_share) * cw / total * each / each.sum()
    m = labels == 0
    w[m] = background_share / max(m.sum(), 1)
    return w / w.sum()
