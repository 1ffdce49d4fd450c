"""The onnxruntime detector: the project's own CenterNet model and YOLO exports users bring.

The output layouts, their metadata and their decoding live in :mod:`hazviz.detect.yolo`; this
module runs the session, letterboxes the images and maps class indices to dataset category ids.

Class names come from ``names`` given to the loader (a ``--names`` file), else from the ONNX
metadata ``names`` (Ultralytics writes ``"{0: 'explosive', 1: 'flammable', ...}"``). They map to
the dataset's categories by name, and a name that is no category is an error. A model without
names gets class i = category i + 1 (the order of the dataset's YOLO export), with a warning.

A model with dynamic height and width (the shipped one) runs every image at its own scale,
padded up to a multiple of the stride: rectification has already fixed the sign's pixel size,
and resizing would undo it. A model with a fixed input size gets each image letterboxed to it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from hazviz.data.dataset import CLASS_NAMES
from hazviz.detect import Detections, yolo
from hazviz.errors import ModelError

MODEL_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = MODEL_DIR / "hazmat_centernet.onnx"
PAD_VALUE = 114  # Ultralytics' letterbox grey
THREADS = 2  # default intra-op threads: the target machine has two cores

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- NMS


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of (N, 4) and (M, 4) ``x0, y0, x1, y1`` boxes -> (N, M)."""
    inter = _intersection(a, b)
    area_a = _area(a)
    area_b = _area(b)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def _area(b: np.ndarray) -> np.ndarray:
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def _intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    np.clip(iw, 0, None, out=iw)
    np.clip(ih, 0, None, out=ih)
    return np.multiply(iw, ih, out=iw)


def nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou_threshold: float,
        order: np.ndarray | None = None, containment: np.ndarray | None = None) -> np.ndarray:
    """Greedy class-aware NMS; returns the kept indices in processing order.

    Args:
        boxes: (D, 4) ``x0, y0, x1, y1``.
        scores: (D,) used for the order when ``order`` is None (best first).
        classes: (D,) a box only suppresses boxes of its own class.
        iou_threshold: a box is suppressed by an earlier kept box whose overlap exceeds this.
        order: (D,) processing order (a priority other than the score, e.g. inner boxes first).
        containment: (D,) bool; for these boxes the overlap is ``max(IoU, intersection / own area)``,
            so a box that is mostly inside an earlier kept box is suppressed even when the IoU is
            small (a sign cut by a tile edge inside the whole sign from the neighbouring tile).
    """
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    n = len(boxes)
    if n == 0:
        return np.zeros((0,), np.int64)
    if order is None:
        order = np.argsort(-np.asarray(scores), kind="stable")
    order = np.asarray(order, np.int64)
    cls = np.asarray(classes)[order]
    contained = None if containment is None else np.asarray(containment, bool)[order]
    keep = np.zeros(n, bool)
    # class-aware: classes never interact, so each class is its own (smaller) problem
    for c in np.unique(cls):
        members = np.flatnonzero(cls == c)  # positions in processing order
        b = boxes[order[members]]
        inter = _intersection(b, b)
        area = _area(b)
        overlap = inter / np.maximum(area[:, None] + area[None, :] - inter, 1e-9)
        if contained is not None:
            own = inter / np.maximum(area[:, None], 1e-9)  # row = the box that may be suppressed
            overlap = np.where(contained[members][:, None], np.maximum(overlap, own), overlap)
        suppressed = overlap > iou_threshold  # [i, j]: j would suppress i
        alive = np.ones(len(members), bool)
        for j in range(len(members)):  # one vector operation per kept box
            if alive[j]:
                alive[j + 1:] &= ~suppressed[j + 1:, j]
        keep[members[alive]] = True
    return order[keep]


# --------------------------------------------------------------------------- letterbox


@dataclass(frozen=True)
class Letterbox:
    """How an image was placed on the model input: ``input = image * scale + pad``."""

    scale: float
    pad: tuple[float, float]  # (x, y)
    size: tuple[int, int]     # input (width, height)

    def to_image(self, boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
        """(D, 4) input-pixel boxes -> image pixels, clipped to the (width, height) image."""
        out = (boxes - np.array(self.pad * 2, np.float32)) / self.scale
        w, h = image_size
        return np.clip(out, 0, [w, h, w, h]).astype(np.float32)


def letterbox(image: np.ndarray, size: tuple[int, int], scale: float | None = None) -> tuple[np.ndarray, Letterbox]:
    """Place ``image`` (H, W, 3) centred on a ``size`` = (width, height) grey canvas.

    ``scale`` defaults to the largest that fits; the image is resized only when it differs from 1.
    """
    h, w = image.shape[:2]
    tw, th = size
    if scale is None:
        scale = min(tw / w, th / h)
    nw, nh = min(tw, round(w * scale)), min(th, round(h * scale))
    if (nw, nh) != (w, h):
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        image = cv2.resize(image, (nw, nh), interpolation=interp)
    px, py = (tw - nw) // 2, (th - nh) // 2
    if (nw, nh) == (tw, th):
        return image, Letterbox(scale, (0.0, 0.0), size)
    canvas = np.full((th, tw, 3), PAD_VALUE, np.uint8)
    canvas[py:py + nh, px:px + nw] = image
    return canvas, Letterbox(scale, (float(px), float(py)), size)


# --------------------------------------------------------------------------- detector


class OnnxDetector:
    """An ONNX detection model run by onnxruntime on 2 threads (see the module docstring).

    Attributes:
        path: the model file.
        input_size: (width, height) the model was trained at (metadata ``imgsz``, else the input shape).
        fixed_input: the (width, height) every image is letterboxed to; None for a dynamic model.
        class_names: dataset category id -> the model's name for it.
        layout: which output layout the model has (see :mod:`hazviz.detect.yolo`).
        dynamic: True when the model takes any H, W (multiples of ``stride``).
        stride: the H, W multiple a dynamic model needs.
        batch_size: most images per ``run`` (1 for fixed-batch exports).
    """

    def __init__(self, path: str | Path, batch_size: int = 8, threads: int = THREADS,
                 names: Sequence[str] | None = None, categories: Mapping[int, str] | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"model {self.path}: no such file (expected an ONNX detector with output "
                             f"{yolo.EXPECTED_LAYOUTS})")
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # Spinning threads would burn the other core between tiles, which the UI thread needs.
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.add_session_config_entry("session.inter_op.allow_spinning", "0")
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors for corrupt files
            raise ModelError(f"model {self.path}: onnxruntime cannot load it ({str(exc).splitlines()[0][:200]})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4 or inputs[0].shape[1] not in (3, "3"):
            raise ModelError(f"model {self.path}: input {[(i.name, i.shape) for i in inputs]} is not one "
                             f"[B, 3, H, W] image tensor")
        self.input_name = inputs[0].name
        shape = inputs[0].shape
        fixed_hw = [d if isinstance(d, int) and d > 0 else None for d in shape[2:]]
        self.dynamic = None in fixed_hw
        self.stride = int(meta.get("stride", 32))
        imgsz = yolo.parse_imgsz(meta.get("imgsz"))
        if not self.dynamic:
            self.input_size = (int(fixed_hw[1]), int(fixed_hw[0]))
        else:
            self.input_size = imgsz or (640, 640)
        self.fixed_input = None if self.dynamic else self.input_size
        self.batch_size = batch_size if not (isinstance(shape[0], int) and shape[0] > 0) else int(shape[0])
        self.fixed_batch = isinstance(shape[0], int) and shape[0] > 0
        if names is None:
            try:
                names = yolo.parse_names(meta["names"]) if "names" in meta else []
            except ValueError as exc:
                raise ModelError(f"model {self.path}: {exc}; give the names with --names FILE") from None
        names = list(names)
        self.layout, nc = self._warm_up(meta, len(names))
        if names and len(names) < nc:
            raise ModelError(f"model {self.path}: {len(names)} class names but class index {nc - 1} in its output")
        categories = dict(CLASS_NAMES if categories is None else categories)
        if names:
            try:
                self.category_ids = yolo.map_names_to_categories(names, categories)
            except ValueError as exc:
                raise ModelError(f"model {self.path}: {exc}") from None
        else:
            log.warning("model %s has no class names; class i is taken as category i + 1 "
                        "(give the names with --names FILE)", self.path)
            self.category_ids = np.arange(1, nc + 1, dtype=np.int64)
            unknown = [int(c) for c in self.category_ids if int(c) not in categories]
            if unknown:
                raise ModelError(f"model {self.path}: {nc} classes but the dataset has {len(categories)} "
                                 f"categories; give the model's names with --names FILE")
            names = [categories[int(c)] for c in self.category_ids]
        self.class_names = {int(cid): name for cid, name in zip(self.category_ids, names)}

    # The warm-up run also tells the layout: with dynamic axes the output shape is known only then.
    def _warm_up(self, meta: Mapping[str, str], n_names: int) -> tuple[str, int]:
        w, h = self.input_size
        x = np.zeros((self.batch_size if self.fixed_batch else 1, 3, h, w), np.float32)
        try:
            outputs = self.session.run(None, {self.input_name: x})
        except Exception as exc:
            raise ModelError(f"model {self.path}: a test run on a {list(x.shape)} input failed "
                             f"({str(exc).splitlines()[0][:200]})") from None
        out = outputs[0]
        layout = yolo.output_layout(out.shape, meta, n_names, (h, w))
        unnamed = yolo.output_layout(out.shape, meta, 0, (h, w)) if layout is None and n_names else None
        if unnamed is not None:
            raise ModelError(f"model {self.path}: {n_names} class names but {yolo.class_count(out, unnamed, 0)} "
                             f"classes in its {unnamed} output {list(out.shape)}")
        if layout is None:
            raise ModelError(f"model {self.path}: output shape {list(out.shape)} matches none of the expected "
                             f"layouts {yolo.EXPECTED_LAYOUTS}" + (f" with nc={n_names} from its names" if n_names else ""))
        return layout, yolo.class_count(out, layout, n_names)

    def input_shape_for(self, image_size: tuple[int, int]) -> tuple[int, int]:
        """The (width, height) an image of ``image_size`` runs at: itself padded to the stride, or the fixed input."""
        if not self.dynamic:
            return self.input_size
        s = self.stride
        return (max(s, math.ceil(image_size[0] / s) * s), max(s, math.ceil(image_size[1] / s) * s))

    def detect(self, images: Sequence[np.ndarray], confidence: float, nms_iou: float) -> list[Detections]:
        """Detect in each (H, W, 3) uint8 RGB image -> one :class:`Detections` per image in its pixels.

        Images that share an input shape are batched into one ``run`` (up to ``batch_size``).
        """
        results: list[Detections | None] = [None] * len(images)
        groups: dict[tuple[int, int], list[int]] = {}
        for i, img in enumerate(images):
            if img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(f"image {i}: expected (H, W, 3) RGB, got {img.shape}")
            groups.setdefault(self.input_shape_for((img.shape[1], img.shape[0])), []).append(i)
        for size, idx in groups.items():
            for start in range(0, len(idx), self.batch_size):
                chunk = idx[start:start + self.batch_size]
                boxes_lb = [letterbox(images[i], size, None if not self.dynamic else 1.0) for i in chunk]
                batch = np.stack([b[0] for b in boxes_lb])
                if self.fixed_batch and len(chunk) < self.batch_size:
                    batch = np.concatenate([batch, np.repeat(batch[:1], self.batch_size - len(chunk), 0)])
                x = np.ascontiguousarray(batch.transpose(0, 3, 1, 2), np.float32) * (1 / 255.0)
                out = self.session.run(None, {self.input_name: x})[0]
                for k, i in enumerate(chunk):
                    boxes, scores, cls = yolo.decode(out[k], self.layout, confidence)
                    if len(cls) and not 0 <= cls.min() <= cls.max() < len(self.category_ids):
                        raise ModelError(f"model {self.path}: class index {int(cls.max())} in its output, but "
                                         f"{len(self.category_ids)} class names")
                    keep = nms(boxes, scores, cls, nms_iou)
                    lb = boxes_lb[k][1]
                    boxes = lb.to_image(boxes[keep], (images[i].shape[1], images[i].shape[0]))
                    results[i] = plain_detections(boxes, scores[keep], self.category_ids[cls[keep]])
        return results  # type: ignore[return-value]


def plain_detections(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, tiles: np.ndarray | None = None) -> Detections:
    """:class:`Detections` of axis-aligned (D, 4) boxes, whose quads are the boxes' corners (TL, TR, BR, BL)."""
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    return Detections(boxes=boxes, scores=np.asarray(scores, np.float32).reshape(-1),
                      classes=np.asarray(classes, np.int64).reshape(-1), quads=box_corners(boxes),
                      tiles=np.full(len(boxes), -1, np.int64) if tiles is None else np.asarray(tiles, np.int64))


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(D, 4) ``x0, y0, x1, y1`` -> (D, 4, 2) corners TL, TR, BR, BL."""
    x0, y0, x1, y1 = (boxes[:, i] for i in range(4))
    return np.stack([np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x1, y1], 1), np.stack([x0, y1], 1)],
                    1).astype(np.float32)


def load_detector(model: str | Path = "", threads: int = THREADS, names: str | Path | Sequence[str] = "",
                  categories: Mapping[int, str] | None = None) -> OnnxDetector:
    """The detector for ``model`` ("" = the shipped ``hazmat_centernet.onnx``); raises ModelError.

    Args:
        threads: onnxruntime intra-op threads (1 per worker when several processes share the cores).
        names: a names file (Ultralytics ``data.yaml`` or one name per line) or the names
            themselves, for a model whose metadata has none; "" = the model's metadata.
        categories: dataset category id -> name the classes are matched to (default: the hazmat set).
    """
    if isinstance(names, (str, Path)):
        try:
            names = yolo.read_names_file(names) if str(names) else None
        except ValueError as exc:
            raise ModelError(str(exc)) from None
    return OnnxDetector(Path(model) if str(model) else DEFAULT_MODEL, threads=threads, names=names,
                        categories=categories)
