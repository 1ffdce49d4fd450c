"""The second stage: a small CNN that reads each detection's canonical crop and names its class.

The detector sees a whole tile at the scale rectification fixed; at that scale the two white
skull placards, inhalation-hazard 2.3 and poison 6.1, differ only by a digit a few pixels tall,
and its class heatmaps split their score between them. The classifier looks at one sign at a
time: the detection's box, squared and widened by the model's ``margin`` on every side, resampled
to ``imgsz`` (96 px: the placard fills 80 of them and its class digit is 5-6 px tall, about what a
sign 115 px wide in the rectified view shows). Its 14 outputs are the 13 placards and
``background``, which it learnt on real photographs and on the generator's own textures, so the
same pass also rejects what only looks like a sign.

How a detection changes (:func:`rescore`): its class becomes the classifier's best placard, and
its score the geometric mean of the detector's score and that placard's probability, so a
background crop (probability near 0) sinks below every threshold and a confident sign keeps the
detector's score. The geometric mean rather than the product: on signs pasted into real frames the
classifier is less sure than on renders, and the product sank true signs the detector was sure of
(docs/classifier.md gives the measurement). Only detections
scoring at least :data:`CLASSIFY_FROM` are read, and of those scoring :data:`SURE_FROM` or more only
the skull placards (:data:`ALWAYS_READ`): a detection the classifier does not read keeps the
detector's class and score. Boxes of one image that overlap by more than :data:`SHARED_CROP_IOU`
share one crop (the detector often puts both skull classes on one sign).

``detector.classifier`` is ``auto`` by default: this classifier behind the shipped detectors, none
behind a model of one's own (name a file, or ``shipped``, to read its boxes too); empty is off.

The model is an ONNX file run by onnxruntime: input ``[B, 3, S, S]`` float32 RGB in [0, 1],
output ``[B, K]`` class probabilities; metadata ``names`` (Ultralytics dict style, index 0 is
``background``), ``imgsz`` and ``margin``.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from hazviz.data.frame import CLASS_NAMES
from hazviz.detect import Detections, yolo
from hazviz.detect.boxes import box_iou
from hazviz.detect.onnx import FLOAT_MODEL, INT8_MODEL, MODEL_DIR, THREADS, to_input
from hazviz.errors import ModelError

DEFAULT_CLASSIFIER = MODEL_DIR / "hazmat_classifier.onnx"
SHIPPED = "shipped"  # the ``detector.classifier`` value that names DEFAULT_CLASSIFIER
# The default ``detector.classifier``: DEFAULT_CLASSIFIER behind the shipped detectors, off behind
# any other model. It learnt the shipped detector's boxes and false positives; another model's
# boxes (their margins, their mistakes) would be read by a classifier that never saw them.
AUTO = "auto"
SHIPPED_DETECTORS = (FLOAT_MODEL, INT8_MODEL)
BACKGROUND = "background"
# Detections scoring less pass unread: at a 0.05 floor a 13-sign frame has about 90 boxes, at 0.15
# about 20 (12 crops once overlapping boxes share one). Reading from 0.1 costs twice the time for
# the same paper-protocol AP50 and +0.004 on the wild protocol.
CLASSIFY_FROM = 0.15
# The detector splits a skull placard's score between its two classes, so it is never this sure of
# one; above it, on 1044 read crops of 60 paper-protocol frames and 938 of the 60 wild frames, the
# classifier changed no class and called nothing background (its probability: median 0.97, lowest
# 0.73), yet these were 40 % of the crops. The skull classes are read at any score all the same.
SURE_FROM = 0.7
ALWAYS_READ = ("inhalation-hazard", "poison")
SHARED_CROP_IOU = 0.7
BATCH = 64


def crop_boxes(image: np.ndarray, boxes: np.ndarray, size: int, margin: float) -> np.ndarray:
    """The classifier's input crops: each box squared on its longer side, widened by ``margin`` of
    that side on every side, and resampled to ``size`` px.

    Pixels outside the image repeat its border, so a sign at a tile edge keeps its own colours.

    Args:
        image: (H, W, 3) uint8 RGB.
        boxes: (N, 4) ``x0, y0, x1, y1`` in ``image`` pixels.

    Returns:
        (N, size, size, 3) uint8.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    out = np.empty((len(boxes), size, size, 3), np.uint8)
    h, w = image.shape[:2]
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        side = max(x1 - x0, y1 - y0, 4.0) * (1 + 2 * margin)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        left, top = int(round(cx - side / 2)), int(round(cy - side / 2))
        n = max(int(round(side)), 2)
        l0, t0, r0, b0 = max(left, 0), max(top, 0), min(left + n, w), min(top + n, h)
        if r0 <= l0 or b0 <= t0:  # wholly outside: the nearest border pixel
            l0, t0 = min(max(left, 0), w - 1), min(max(top, 0), h - 1)
            r0, b0 = l0 + 1, t0 + 1
        window = image[t0:b0, l0:r0]
        pad = (t0 - top, top + n - b0, l0 - left, left + n - r0)
        if any(p > 0 for p in pad):
            window = cv2.copyMakeBorder(window, *(max(p, 0) for p in pad), cv2.BORDER_REPLICATE)
        interp = cv2.INTER_AREA if n > size else cv2.INTER_LINEAR
        out[i] = cv2.resize(window, (size, size), interpolation=interp)
    return out


def rescore(dets: Detections, probs: np.ndarray, class_ids: np.ndarray) -> Detections:
    """Detections relabelled by the classifier (the rule is in the module docstring).

    Args:
        dets: D detections.
        probs: (D, K) class probabilities per detection; NaN rows leave that detection unchanged.
        class_ids: (K,) the category id of each output, 0 for background.

    Returns:
        The D detections, best score first, with the classifier's placard as class and
        sqrt(detector score x its probability) as score.
    """
    if not len(dets):
        return dets
    read = ~np.isnan(probs[:, 0])
    signs = np.flatnonzero(class_ids > 0)
    best = signs[np.argmax(probs[:, signs], axis=1)]
    classes = np.where(read, class_ids[best], dets.classes).astype(np.int64)
    p_best = np.take_along_axis(probs, best[:, None], axis=1)[:, 0]
    scores = np.where(read, np.sqrt(dets.scores * p_best), dets.scores).astype(np.float32)
    order = np.argsort(-scores, kind="stable")
    return Detections(dets.boxes[order], scores[order], classes[order], dets.quads[order], dets.tiles[order])


def shared_crops(boxes: np.ndarray, scores: np.ndarray, iou: float = SHARED_CROP_IOU) -> np.ndarray:
    """(D,) the index of the box whose crop each of the (D, 4) boxes uses: greedily, best score
    first, a box overlapping an earlier leader by more than ``iou`` (any class) takes its crop."""
    leader = np.arange(len(boxes))
    if len(boxes) < 2:
        return leader
    overlap = box_iou(boxes, boxes)
    free = np.ones(len(boxes), bool)
    for i in np.argsort(-scores, kind="stable"):
        if free[i]:
            members = free & (overlap[i] > iou)
            leader[members] = i
            free &= ~members
    return leader


class CropClassifier:
    """The ONNX crop classifier run by onnxruntime (see the module docstring).

    Attributes:
        path: the model file.
        size: the crop side in px (metadata ``imgsz``).
        margin: the context margin of each crop (metadata ``margin``).
        class_ids: (K,) category id per output, 0 for background.
    """

    def __init__(self, path: str | Path, threads: int = THREADS):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"detector.classifier {self.path}: no such file (expected an ONNX crop classifier)")
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors for corrupt files
            raise ModelError(f"detector.classifier {self.path}: onnxruntime cannot load it "
                             f"({str(exc).splitlines()[0][:200]})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        try:
            names = yolo.parse_names(meta["names"])
            size = yolo.parse_imgsz(meta["imgsz"])
            self.margin = float(meta["margin"])
        except (KeyError, ValueError) as exc:
            raise ModelError(f"detector.classifier {self.path}: its metadata needs names, imgsz and margin "
                             f"({exc})") from None
        if size is None or size[0] != size[1]:
            raise ModelError(f"detector.classifier {self.path}: imgsz {meta['imgsz']!r} is not one square size")
        self.size = int(size[0])
        by_name = {name: cid for cid, name in CLASS_NAMES.items()}
        unknown = [n for n in names if n != BACKGROUND and n not in by_name]
        if unknown or BACKGROUND not in names:
            raise ModelError(f"detector.classifier {self.path}: its classes must be hazmat names and "
                             f"{BACKGROUND!r}; got {names}")
        self.class_ids = np.array([by_name.get(n, 0) for n in names], np.int64)
        self.input_name = self.session.get_inputs()[0].name
        out = self.session.run(None, {self.input_name: np.zeros((1, 3, self.size, self.size), np.float32)})[0]
        if out.shape != (1, len(names)):
            raise ModelError(f"detector.classifier {self.path}: output {list(out.shape)} for {len(names)} names")

    def probabilities(self, crops: np.ndarray) -> np.ndarray:
        """(N, S, S, 3) uint8 crops -> (N, K) float32 class probabilities."""
        if not len(crops):
            return np.zeros((0, len(self.class_ids)), np.float32)
        parts = [self.session.run(None, {self.input_name: to_input(crops[i:i + BATCH])})[0]
                 for i in range(0, len(crops), BATCH)]
        return np.concatenate(parts).astype(np.float32)

    def detection_probabilities(self, images: Sequence[np.ndarray], detections: Sequence[Detections],
                                classify_from: float = CLASSIFY_FROM, sure_from: float = SURE_FROM) -> list[np.ndarray]:
        """(D, K) class probabilities per image's detections, the crops of every image in one batch;
        rows of detections not read are NaN: those scoring below ``classify_from``, and those scoring
        ``sure_from`` or more unless of a class in :data:`ALWAYS_READ`.

        Args:
            images: (H, W, 3) uint8 RGB images the detections are in (tiles or dense regions).
            detections: one :class:`Detections` per image, in its pixels.
        """
        if len(images) != len(detections):
            raise ValueError(f"{len(detections)} detection sets for {len(images)} images")
        crops, owners = [], []
        always = np.array([cid for cid, name in CLASS_NAMES.items() if name in ALWAYS_READ], np.int64)
        for img, det in zip(images, detections):
            read = np.flatnonzero((det.scores >= classify_from)
                                  & ((det.scores < sure_from) | np.isin(det.classes, always)))
            if not len(read):
                owners.append((read, read, read))
                continue
            leader = shared_crops(det.boxes[read], det.scores[read])
            leaders, slot = np.unique(leader, return_inverse=True)
            owners.append((read, slot, leaders))
            crops.append(crop_boxes(img, det.boxes[read][leaders], self.size, self.margin))
        probs = self.probabilities(np.concatenate(crops)) if crops else None
        out, start = [], 0
        for det, (read, slot, leaders) in zip(detections, owners):
            p = np.full((len(det), len(self.class_ids)), np.nan, np.float32)
            if len(read):
                p[read] = probs[start:start + len(leaders)][slot]
                start += len(leaders)
            out.append(p)
        return out

    def reclassify(self, images: Sequence[np.ndarray], detections: Sequence[Detections],
                   classify_from: float = CLASSIFY_FROM, sure_from: float = SURE_FROM) -> list[Detections]:
        """:func:`rescore` for each image's detections (see :meth:`detection_probabilities`)."""
        probs = self.detection_probabilities(images, detections, classify_from, sure_from)
        return [rescore(det, p, self.class_ids) for det, p in zip(detections, probs)]


def is_shipped_detector(path: str | Path) -> bool:
    """Whether the model file at ``path`` holds one of the shipped detectors' bytes, wherever it lies
    (a Ray worker runs its own copy of the file the driver named)."""
    path = Path(path)
    try:
        stat = path.stat()
    except OSError:
        return False
    return _file_digest(str(path.resolve()), stat.st_size, stat.st_mtime_ns) in _shipped_digests()


@functools.lru_cache(maxsize=16)
def _file_digest(path: str, size: int, mtime_ns: int) -> str:  # size and mtime: a rewritten file is read again
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _shipped_digests() -> set[str]:
    digests = set()
    for p in SHIPPED_DETECTORS:
        if p.is_file():
            stat = p.stat()
            digests.add(_file_digest(str(p.resolve()), stat.st_size, stat.st_mtime_ns))
    return digests


@functools.lru_cache(maxsize=2)
def load_classifier(model: str = SHIPPED) -> CropClassifier:
    """The classifier ``detector.classifier`` names (``shipped`` = DEFAULT_CLASSIFIER), loaded once per process."""
    return CropClassifier(DEFAULT_CLASSIFIER if model == SHIPPED else Path(model))


def reclassify(images: Sequence[np.ndarray], detections: list[Detections], model: str,
               detector_path: str | Path | None = None) -> list[Detections]:
    """The pipeline's second stage: ``detections`` (one set per image, in its pixels) relabelled and
    rescored by the classifier ``model`` names (``detector.classifier``); unchanged (the same list)
    when ``model`` is empty, or ``auto`` behind a detector other than the shipped ones
    (``detector_path``: the detector's model file)."""
    if model == AUTO:
        model = SHIPPED if detector_path is not None and is_shipped_detector(detector_path) else ""
    if not model:
        return detections
    return load_classifier(model).reclassify(images, detections)
