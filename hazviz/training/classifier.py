"""``python -m hazviz.training.classifier``: train the second-stage crop classifier (:mod:`hazviz.detect.classify`).

Everything it learns from is a canonical, fronto-parallel view, as for the detector:

* **signs**: the generator's canonical 320² crops (``hazviz synth --protocol canonical``, YOLO
  layout) and composites of printed placards pasted upright onto real photographs and the
  generator's textures. Each sign gives crops around its true box, jittered as the detector's
  boxes are (centre ±12 %, size ±15 %, height 0-10 % short, a few degrees of roll), and the boxes
  the shipped detector itself draws on those images, labelled with the true class whatever class
  the detector gave;
* **background**: the photographs that scikit-image ships (``skimage.data``), the generator's
  surface textures and out-of-focus rooms, and the off-sign parts of the sign images: random
  boxes, and above all the boxes the shipped detector draws where there is no sign (its false
  positives on real clutter).

The two skull placards are drawn three times as often as the other classes, and every composite
has a twin with the two swapped (:func:`paste_placards`): a crop and its twin differ only by the
class digit, which is what teaches it (without twins the digit was not learnt in the budget).
Each crop is degraded as a camera does (:func:`hazviz.synth.photometric.random_degradation`,
contrast, a one-axis smear like the warp of a grazing view), ramped in after clean crops first;
no flips, no perspective. Training is budgeted in CPU time
(one torch thread), the model is exported to ONNX with the class names, crop size and margin in
its metadata, checked against torch in onnxruntime, and validated through
:class:`hazviz.detect.classify.CropClassifier` on held-out crops: the canonical validation split
and photographs that are never trained on (:data:`HELD_OUT_PHOTOS`).

``measure`` scores detection with and without the classifier on benchmark folders (per-class
AP50 with faster-coco-eval, and the score rules of :data:`RULES`), ``sign-free`` counts detections
on sign-free frames and ``cost`` times it; none of them trains on anything.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from hazviz.data.frame import CATEGORIES, CLASS_NAMES
from hazviz.synth.photometric import random_degradation
from hazviz.detect.boxes import box_iou
from hazviz.detect.classify import BACKGROUND, DEFAULT_CLASSIFIER, CropClassifier, crop_boxes

SIZE = 96
MARGIN = 0.10
NAMES = (BACKGROUND,) + tuple(CLASS_NAMES[c] for c in sorted(CLASS_NAMES))  # output k is category k; 0 background
SKULLS = (4, 10)  # inhalation-hazard 2.3, poison 6.1
# skimage.data photographs (and one microscopy image) for the background class; HELD_OUT_PHOTOS are only measured on.
TRAIN_PHOTOS = ("astronaut", "brick", "camera", "cell", "clock", "coins", "colorwheel", "grass", "gravel", "horse",
                "hubble_deep_field", "immunohistochemistry", "logo", "moon", "page", "retina", "text",
                "stereo_motorcycle")
HELD_OUT_PHOTOS = ("chelsea", "coffee", "rocket")
DETECTOR_FLOOR = 0.1  # the detector boxes mined for training: a little below what the pipeline reads (CLASSIFY_FROM)
POSITIVE_IOU, BACKGROUND_IOU = 0.5, 0.2
SKULL_WEIGHT = 3.0  # the skull pair is drawn this many times as often as another placard


# --------------------------------------------------------------------------- source images


def load_photos(names: Sequence[str], max_side: int = 640) -> list[np.ndarray]:
    """The named ``skimage.data`` images as (H, W, 3) uint8 RGB (grey and masks repeated, alpha
    dropped), shrunk to ``max_side``."""
    try:
        import skimage.data
    except ImportError:
        raise SystemExit("the classifier's training needs scikit-image: pip install 'hazviz[train]'") from None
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


TWIN = {4: 10, 10: 4}  # the skull placards differ only in the class digit (and a hair of the inner border)


def paste_placards(background: np.ndarray, rng: np.random.Generator, size: int = 320
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A composite: up to 6 printed placards, upright within a few degrees, on a crop of
    ``background``, and its twin: the same pixels with every skull placard swapped for the other.

    A pair that differs only where the digit differs shows the classifier the one thing that
    tells the two apart; nothing else in the crop can explain the label.

    Returns:
        (size, size, 3) uint8 composite, its (size, size, 3) uint8 twin, and (M, 5)
        ``category_id, x0, y0, x1, y1`` boxes of the diamonds' tips in the composite (the twin's
        classes are :data:`TWIN` of these).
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


# --------------------------------------------------------------------------- samples


@dataclass
class CropSet:
    """Crop samples: ``boxes[i]`` in ``images[image[i]]`` with ``labels[i]`` (0 background, else the
    category id); ``jitter[i]`` says the box is a true box that still needs the detector-like jitter;
    ``twin[i]`` is the image of its skull-swapped twin (the twin's label is :data:`TWIN` of its own)."""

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
        and optionally each one's skull-swapped twin (:func:`paste_placards`)."""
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


def canonical_images(root: Path, split: str, limit: int | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The generator's canonical crops of one split and their (M, 5) boxes."""
    from hazviz.training.data import CanonicalSet

    data = CanonicalSet(root, split)
    if not len(data):
        raise SystemExit(f"{root}: no canonical {split} crops (write them with hazviz synth OUT --protocol canonical)")
    n = len(data) if limit is None else min(limit, len(data))
    return data.images[:n], data.boxes[:n]


def build_sets(canonical: Path, seed: int, composites: int, textures: int, detector: Any) -> tuple[CropSet, CropSet]:
    """The training and validation samples (see the module docstring)."""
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


# --------------------------------------------------------------------------- augmentation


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
    :data:`SKULL_WEIGHT` times as often,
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


# --------------------------------------------------------------------------- model


def build_model(widths: Sequence[int] = (16, 32, 64, 96), stem_stride: int = 2):
    """A plain CNN over the 96² crop: a 3x3 stem (stride ``stem_stride``), then per stage a
    stride-2 and a stride-1 3x3 conv, down to 6x6; the head pools to 3x3 and keeps where each
    feature is (the class digit sits at the bottom of an upright placard) before one linear layer
    to the 14 classes. About 22 MMAC a crop with a stride-2 stem."""
    from torch import nn

    def conv(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    layers, cin = [conv(3, widths[0], stem_stride)], widths[0]
    for c in widths[1:]:
        layers += [conv(cin, c, 2), conv(c, c)]
        cin = c
    return nn.Sequential(*layers, nn.AdaptiveAvgPool2d(3), nn.Flatten(), nn.Dropout(0.2), nn.Linear(cin * 9, len(NAMES)))


def export_onnx(model, path: Path, meta: dict[str, str], check: np.ndarray) -> float:
    """Export ``model`` with a softmax to ``path`` and return onnxruntime's largest probability
    difference from torch on the (N, S, S, 3) uint8 ``check`` crops (AssertionError above 1e-4)."""
    import onnx
    import onnxruntime as ort
    import torch

    from hazviz.detect.onnx import to_input

    class WithSoftmax(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, x):
            return torch.softmax(self.net(x), dim=1)

    net = WithSoftmax(model).eval()
    tmp = path.with_suffix(".tmp.onnx")
    with torch.no_grad():
        torch.onnx.export(net, (torch.zeros(1, 3, SIZE, SIZE),), str(tmp), input_names=["images"],
                          output_names=["probs"], dynamic_axes={"images": {0: "batch"}, "probs": {0: "batch"}},
                          opset_version=17, dynamo=False)
    proto = onnx.load(str(tmp))
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.save(proto, str(tmp))
    x = to_input(check)
    with torch.no_grad():
        ref = net(torch.from_numpy(x)).numpy()
    got = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"]).run(None, {"images": x})[0]
    diff = float(np.abs(ref - got).max())
    assert diff <= 1e-4, f"onnxruntime differs from torch by {diff:.2e}"
    tmp.replace(path)
    return diff


def validate(classifier: CropClassifier, data: CropSet, seed: int = 0) -> dict[str, Any]:
    """Accuracy per class on the validation samples (true boxes jittered once with ``seed``,
    detector boxes as drawn, no photometric degradation), the skull pair's confusion, and how
    often a sign is called background or background a sign."""
    rng = np.random.default_rng(seed)
    crops, _ = make_batch(data, np.arange(len(data)), rng, augment=False)
    probs = classifier.probabilities(crops)
    pred = classifier.class_ids[np.argmax(probs, 1)]
    labels = data.labels
    per_class = {NAMES[k]: round(float((pred[labels == k] == k).mean()), 4) for k in range(len(NAMES)) if (labels == k).any()}
    signs = labels > 0
    skull = np.isin(labels, SKULLS)
    return {
        "samples": int(len(data)), "accuracy": round(float((pred == labels).mean()), 4),
        "sign_accuracy": round(float((pred[signs] == labels[signs]).mean()), 4),
        "skull_pair_accuracy": round(float((pred[skull] == labels[skull]).mean()), 4),
        "skull_swapped": int(((labels == 4) & (pred == 10)).sum() + ((labels == 10) & (pred == 4)).sum()),
        "skull_samples": int(skull.sum()),
        "signs_called_background": round(float((pred[signs] == 0).mean()), 4),
        "background_called_sign": round(float((pred[~signs] > 0).mean()), 4),
        "per_class_accuracy": per_class,
        "counts": data.counts(),
    }


# --------------------------------------------------------------------------- train command


def train(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    args.workdir.mkdir(parents=True, exist_ok=True)
    cpu0, wall0 = time.process_time(), time.time()

    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams

    detector = load_detector_for(DetectorParams(), threads=args.threads)
    train_set, val_set = build_sets(args.data, args.seed, args.composites, args.textures, detector)
    print(f"samples: train {len(train_set)} {train_set.counts()}; val {len(val_set)} {val_set.counts()}; "
          f"built in {time.process_time() - cpu0:.0f} s CPU", flush=True)

    model = build_model(stem_stride=args.stem_stride).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=5e-4)
    weights = sampling_weights(train_set.labels, train_set.twin)
    budget = args.cpu_minutes * 60
    train_cpu0 = time.process_time()
    meta = {"names": repr(dict(enumerate(NAMES))), "imgsz": f"[{SIZE}, {SIZE}]", "margin": str(MARGIN),
            "task": "classify", "license": "MIT", "author": "hazviz",
            "description": "hazviz canonical-crop classifier: the 13 placards and background (canonical views only)"}
    history: list[dict[str, Any]] = []
    step, losses, next_val = 0, [], args.validate_every * 60
    check, _ = make_batch(val_set, np.arange(min(32, len(val_set))), rng, augment=False)
    out = args.out
    while True:
        used = time.process_time() - train_cpu0
        frac = min(used / budget, 1.0)
        for g in opt.param_groups:
            g["lr"] = args.lr * min(1.0, (step + 1) / 50) * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
        idx = rng.choice(len(train_set), args.batch, p=weights)
        # clean crops first, so the class digit is found before the degradations hide it half the time
        strength = args.strength * min(1.0, frac / args.ramp) if args.ramp > 0 else args.strength
        crops, labels = make_batch(train_set, idx, rng, strength=strength, twins=True)
        x = torch.from_numpy(np.ascontiguousarray(crops.transpose(0, 3, 1, 2))).float().div_(255)
        x = x.contiguous(memory_format=torch.channels_last)
        y = torch.from_numpy(labels)
        model.train()
        loss = torch.nn.functional.cross_entropy(model(x), y, label_smoothing=0.05)
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        losses.append(loss.item())
        if step % 50 == 0:
            print(f"step {step} cpu {used / 60:.1f} min wall {(time.time() - wall0) / 60:.1f} min "
                  f"lr {opt.param_groups[0]['lr']:.2e} loss {np.mean(losses):.3f}", flush=True)
            losses = []
        done = used >= budget
        if used >= next_val or done:
            next_val += args.validate_every * 60
            diff = export_onnx(model.eval(), out, meta, check)
            report = validate(CropClassifier(out), val_set)
            report.update(step=step, cpu_minutes=round(used / 60, 2), wall_minutes=round((time.time() - wall0) / 60, 1),
                          ort_vs_torch=diff)
            history.append(report)
            print("validation", json.dumps({k: v for k, v in report.items() if k != "counts"}), flush=True)
            (args.workdir / "classifier_history.json").write_text(json.dumps(history, indent=1) + "\n")
        if done:
            total = time.process_time() - cpu0
            print(f"done: {step} steps of {args.batch}, {total / 60:.1f} min CPU in all "
                  f"({(time.time() - wall0) / 60:.1f} min wall) -> {out} ({out.stat().st_size / 1e6:.2f} MB)", flush=True)
            return 0


# --------------------------------------------------------------------------- measure command


def per_class_ap50(gt: dict[str, Any], results: list[dict[str, Any]], categories: Sequence[int]) -> dict[str, float | None]:
    """AP50 of each category alone (its GT and its results only), by faster-coco-eval."""
    from hazviz.eval.coco import evaluate

    out = {}
    for cid in categories:
        gt_c = {**gt, "annotations": [a for a in gt["annotations"] if a["category_id"] == cid]}
        out[CLASS_NAMES[cid]] = evaluate(gt_c, [r for r in results if r["category_id"] == cid])["AP50"] if gt_c["annotations"] else None
    return out


# Candidate ways to combine the detector's score s with the classifier's probabilities p (measured
# by ``measure --rules``; the shipped rule is hazviz.detect.classify.rescore, "product").
RULES = {
    "product": lambda s, p, best, bg: s * best,
    "relabel": lambda s, p, best, bg: s,
    "sqrt": lambda s, p, best, bg: np.sqrt(s * best),
    "not_background": lambda s, p, best, bg: s * (1 - bg),
}


def rescore_with(dets, probs: np.ndarray, class_ids: np.ndarray, rule: str, classify_from: float):
    """:func:`hazviz.detect.classify.rescore` with another score rule and reading threshold."""
    from hazviz.detect import Detections

    if not len(dets):
        return dets
    read = ~np.isnan(probs[:, 0]) & (dets.scores >= classify_from)
    signs = np.flatnonzero(class_ids > 0)
    best = signs[np.argmax(np.nan_to_num(probs[:, signs]), axis=1)]
    p_best = np.take_along_axis(np.nan_to_num(probs), best[:, None], axis=1)[:, 0]
    p_bg = np.nan_to_num(probs[:, int(np.flatnonzero(class_ids == 0)[0])])
    scores = np.where(read, RULES[rule](dets.scores, probs, p_best, p_bg), dets.scores).astype(np.float32)
    classes = np.where(read, class_ids[best], dets.classes).astype(np.int64)
    order = np.argsort(-scores, kind="stable")
    return Detections(dets.boxes[order], scores[order], classes[order], dets.quads[order], dets.tiles[order])


def measure(args: argparse.Namespace) -> int:
    """Rectified AP50 overall and per class, without and with the classifier, on each dataset:
    the pipeline runs once per frame without it, and the classifier then reads the same raw
    detections, so every column sees the same detector output. ``--rules`` adds every score rule
    of :data:`RULES` at every reading threshold of ``--classify-from``."""
    from hazviz.data.sources import as_source
    from hazviz.detect.classify import CLASSIFY_FROM
    from hazviz.detect.merge import back_project_and_merge
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.eval.coco import detections_to_results, evaluate
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline

    params = Params().update({"detector.confidence": args.confidence, "detector.classifier": ""})
    detector = load_detector_for(DetectorParams())
    classifier = CropClassifier(args.model)
    pipe = Pipeline(params, detector, cache_size=1)
    variants = [("product", CLASSIFY_FROM)]
    if args.rules:
        variants = [(rule, t) for rule in RULES for t in args.classify_from]
    report: dict[str, Any] = {"model": str(args.model), "confidence": args.confidence}
    for folder in args.datasets:
        source = as_source(str(folder))
        gt = json.loads((Path(folder) / "annotations.json").read_text())
        results: dict[str, list] = {"off": [], **{f"{r}@{t}": [] for r, t in variants}}
        seconds, crops = [], []
        for i in range(len(source)):
            frame = source[i]
            r = pipe.run(frame, outputs=("merge",))
            raw = r.region_detections if r.region_detections is not None else r.tile_detections
            images = r.region_images if r.region_images is not None else list(r.tile_images)
            tiles = r.regions if r.regions is not None else r.tiles
            t0 = time.perf_counter()
            probs = classifier.detection_probabilities(images, raw, min(t for _, t in variants))
            seconds.append(time.perf_counter() - t0)
            crops.append(sum(int((d.scores >= CLASSIFY_FROM).sum()) for d in raw))
            results["off"] += detections_to_results(frame.image_id, r.detections)
            for rule, t in variants:
                relabelled = [rescore_with(d, p, classifier.class_ids, rule, t).above(args.confidence)
                              for d, p in zip(raw, probs)]
                merged = back_project_and_merge(relabelled, tiles, r.views, frame.size, params.merge)
                results[f"{rule}@{t}"] += detections_to_results(frame.image_id, merged)
        name = Path(folder).name
        report[name] = {}
        for mode, res in results.items():
            cats = CATEGORIES if mode in ("off", f"product@{CLASSIFY_FROM}") else SKULLS
            report[name][mode] = {"AP50": evaluate(gt, res)["AP50"], "per_class_AP50": per_class_ap50(gt, res, cats)}
        report[name]["classifier_ms_per_frame_p50"] = round(float(np.median(seconds)) * 1e3, 2)
        report[name]["detections_read_per_frame"] = round(float(np.mean(crops)), 1)
        print(name, json.dumps(report[name]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    return 0


def sign_free(args: argparse.Namespace) -> int:
    """Detections at the display threshold per sign-free frame, without and with the classifier:
    held-out photographs laid flat 1.5 m in front of a camera (depth a plane), and any RGB-D
    sources given (frames without signs)."""
    from hazviz.data.frame import Frame
    from hazviz.data.sources import as_source
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline

    detector = load_detector_for(DetectorParams())
    frames: list[tuple[str, Frame]] = []
    photos = load_photos(HELD_OUT_PHOTOS) + [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in args.photo]
    for k, photo in enumerate(photos):
        for scale in (1.0, 2.0):  # 640-1280 px wide: a 640x480 and a 1280x720 camera's view of it
            rgb = cv2.resize(photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
            h, w = rgb.shape[:2]
            f = 0.72 * w
            K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
            frames.append(("photos", Frame(index=len(frames), stem=f"photo{k}x{scale}", rgb=rgb,
                                            depth=np.full((h, w), 1.5, np.float32), K=K, source="sign-free")))
    for spec in args.source:
        src = as_source(spec)
        frames += [(Path(spec).name, src[i]) for i in range(len(src))]
    report: dict[str, Any] = {}
    for mode, model in (("off", ""), ("on", str(args.model))):
        pipe = Pipeline(Params().update({"detector.classifier": model, "detector.confidence": args.threshold}), detector)
        counts: dict[str, list[int]] = {}
        for group, frame in frames:
            counts.setdefault(group, []).append(len(pipe.run(frame, outputs=("merge",)).detections))
        report[mode] = {g: {"frames": len(c), "fp_per_frame": round(float(np.mean(c)), 3)} for g, c in counts.items()}
    report["threshold"] = args.threshold
    print(json.dumps(report, indent=1))
    return 0


def cost(args: argparse.Namespace) -> int:
    """What the classifier adds to a frame: the pipeline at the defaults with it off and on,
    cold (cache cleared), interleaved frame by frame so both see the same machine load."""
    from hazviz.data.sources import as_source
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline

    source = as_source(args.source)
    detector = load_detector_for(DetectorParams())
    configs = {"off": Params().update({"detector.classifier": ""}),
               "on": Params().update({"detector.classifier": str(args.model)})}
    pipes = {k: Pipeline(p, detector) for k, p in configs.items()}
    for k in pipes:  # load the models and warm onnxruntime up before timing
        pipes[k].run(source[0], outputs=("merge",))
    times: dict[str, dict[str, list[float]]] = {k: {"detector": [], "frame": []} for k in pipes}
    for _ in range(args.repeat):
        for i in range(len(source)):
            frame = source[i]
            for k, pipe in pipes.items():
                pipe.clear()
                r = pipe.run(frame, outputs=("merge",))
                times[k]["detector"].append(r.timings_ms["detector"])
                times[k]["frame"].append(sum(r.timings_ms.values()))
    report = {k: {stage: round(float(np.median(v)), 2) for stage, v in t.items()} for k, t in times.items()}
    report["added_ms_p50"] = round(report["on"]["detector"] - report["off"]["detector"], 2)
    report["frames"], report["repeat"] = len(source), args.repeat
    print(json.dumps(report, indent=1))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hazviz.training.classifier", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train the crop classifier")
    t.add_argument("--data", type=Path, default=Path("data/canonical/yolo"),
                   help="YOLO export of canonical crops (hazviz synth OUT --protocol canonical writes OUT/yolo)")
    t.add_argument("--out", type=Path, default=Path("data/classifier/classifier.onnx"),
                   help="the ONNX file (copy it over the shipped one by hand to ship it)")
    t.add_argument("--workdir", type=Path, default=Path("data/classifier"))
    t.add_argument("--cpu-minutes", type=float, default=12.0, help="CPU-time budget of the training loop")
    t.add_argument("--validate-every", type=float, default=3.0, help="CPU minutes between export + validation")
    t.add_argument("--composites", type=int, default=1200, help="placards-on-photos composites (each with its twin)")
    t.add_argument("--textures", type=int, default=36, help="generator textures for the background class")
    t.add_argument("--batch", type=int, default=48, help="samples drawn per step (their skull twins come along)")
    t.add_argument("--lr", type=float, default=3e-3)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--strength", type=float, default=0.8, help="strength of the crops' photometric degradation")
    t.add_argument("--ramp", type=float, default=0.35,
                   help="share of the budget over which the degradation ramps up from none to --strength")
    t.add_argument("--stem-stride", type=int, default=2, choices=(1, 2), help="stride of the first convolution")
    m = sub.add_parser("measure", help="rectified AP50 per class without and with the classifier")
    m.add_argument("datasets", type=Path, nargs="+")
    m.add_argument("--model", type=Path, default=DEFAULT_CLASSIFIER)
    m.add_argument("--confidence", type=float, default=0.01)
    m.add_argument("--json", type=Path, default=None)
    m.add_argument("--rules", action="store_true", help="also every score rule at every --classify-from")
    m.add_argument("--classify-from", type=float, nargs="+", default=[0.05, 0.1, 0.2])
    f = sub.add_parser("sign-free", help="detections per sign-free frame without and with the classifier")
    f.add_argument("--model", type=Path, default=DEFAULT_CLASSIFIER)
    f.add_argument("--threshold", type=float, default=0.45, help="the display threshold (detector.confidence)")
    f.add_argument("--photo", type=Path, nargs="*", default=[], help="more sign-free photographs")
    f.add_argument("--source", nargs="*", default=[], help="sign-free RGB-D sources")
    c = sub.add_parser("cost", help="ms per frame the classifier adds (pipeline at the defaults, off vs on)")
    c.add_argument("source", nargs="?", default=None, help="a source (default: the bundled sample)")
    c.add_argument("--model", type=Path, default=DEFAULT_CLASSIFIER)
    c.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    if args.command == "train":
        if args.out.resolve() == DEFAULT_CLASSIFIER.resolve():
            parser.error(f"--out {args.out}: that is the shipped model; train to another file and copy it by hand")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        return train(args)
    return {"measure": measure, "sign-free": sign_free, "cost": cost}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
