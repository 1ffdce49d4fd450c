"""The onnxruntime detector: the project's own CenterNet model and Ultralytics YOLO exports.

Three output layouts are read, told apart by the output's shape and the model's metadata:

- ``xyxy_score_class`` ``[B, K, 6]``: ``x0, y0, x1, y1, score, class index`` in input pixels, already
  decoded in the graph (the shipped ``hazmat_centernet.onnx``; Ultralytics end-to-end exports
  such as YOLOv10 use the same layout);
- Ultralytics YOLOv5 ``[B, N, 5 + nc]``: ``cx, cy, w, h, objectness, class scores``;
- Ultralytics YOLOv8/v11 ``[B, 4 + nc, N]``: ``cx, cy, w, h, class scores``.

Class names come from the ONNX metadata ``names`` (Ultralytics writes a python-dict string,
``"{0: 'explosive', 1: 'flammable', ...}"``). They map to dataset category ids by name
(:data:`hazviz.data.dataset.CATEGORIES`) when every name is a hazmat class, else index + 1.

A model with dynamic height and width (the shipped one) runs every image at its own scale,
padded up to a multiple of the stride: rectification has already fixed the sign's pixel size,
and resizing would undo it. A model with a fixed input size gets each image letterboxed to it.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from hazviz.data.dataset import CATEGORIES
from hazviz.detect import Detections
from hazviz.detect.boxes import letterbox, nms, plain_detections
from hazviz.errors import ModelError

MODEL_DIR = Path(__file__).resolve().parent / "models"
FLOAT_MODEL = MODEL_DIR / "hazmat_centernet.onnx"  # the trained model, as exported
# The shipped default: FLOAT_MODEL quantised to int8 by ``python -m hazviz.detect.quantize``
DEFAULT_MODEL = MODEL_DIR / "hazmat_centernet_int8.onnx"
LAYOUT_E2E = "xyxy_score_class"
LAYOUT_V5 = "yolov5"
LAYOUT_V8 = "yolov8"
EXPECTED_LAYOUTS = ("[B, K, 6] (x0, y0, x1, y1, score, class), Ultralytics YOLOv5 [B, N, 5+nc] "
                    "or YOLOv8/v11 [B, 4+nc, N]")
MAX_CANDIDATES = 3000  # boxes entering the NMS per image, best first (raw YOLO heads emit thousands)
THREADS = 2  # default intra-op threads: the target machine has two cores
# detector.provider -> onnxruntime execution providers, in order of preference
PROVIDERS = {"cpu": ["CPUExecutionProvider"], "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"]}


# --------------------------------------------------------------------------- metadata


def parse_names(text: str) -> list[str]:
    """Class names from an Ultralytics ``names`` string (dict or list literal) or JSON."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        raise ValueError(f"names metadata {text[:80]!r} is not a dict or list literal") from None
    if isinstance(value, dict):
        return [str(value[k]) for k in sorted(value, key=int)]
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    raise ValueError(f"names metadata {text[:80]!r} is not a dict or list literal")


def _normalise(name: str) -> str:
    return name.strip().lower().replace("_", "-").replace(" ", "-")


def category_ids(names: Sequence[str]) -> np.ndarray:
    """Model class index -> dataset category id: by name when all are hazmat classes, else index + 1."""
    by_name = {_normalise(n): cid for cid, (n, _) in CATEGORIES.items()}
    if names and all(_normalise(n) in by_name for n in names):
        return np.array([by_name[_normalise(n)] for n in names], np.int64)
    return np.arange(1, len(names) + 1, dtype=np.int64)


# --------------------------------------------------------------------------- detector


class OnnxDetector:
    """An ONNX detection model run by onnxruntime on 2 threads (see the module docstring).

    Attributes:
        path: the model file.
        input_size: (width, height) the model was trained at (metadata ``imgsz``, else the input shape).
        class_names: dataset category id -> name.
        layout: which output layout the model has (``xyxy_score_class``, ``yolov5``, ``yolov8``).
        dynamic: True when the model takes any H, W (multiples of ``stride``).
        stride: the H, W multiple a dynamic model needs.
        batch_size: most images per ``run`` (1 for fixed-batch exports).
    """

    def __init__(self, path: str | Path, batch_size: int = 8, threads: int = THREADS, provider: str = "cpu"):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"model {self.path}: no such file (expected an ONNX detector with output "
                             f"{EXPECTED_LAYOUTS})")
        if provider not in PROVIDERS:
            raise ModelError(f"detector.provider {provider!r}: choose from {', '.join(PROVIDERS)}")
        if PROVIDERS[provider][0] not in ort.get_available_providers():
            raise ModelError(f"detector.provider {provider!r}: this onnxruntime has no {PROVIDERS[provider][0]} "
                             f"(install the gpu extra, pip install -e \".[gpu]\", on a machine with CUDA)")
        self.provider = provider
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # Spinning threads would burn the other core between tiles, which the UI thread needs.
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        so.add_session_config_entry("session.inter_op.allow_spinning", "0")
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=so, providers=PROVIDERS[provider])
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
        imgsz = _parse_imgsz(meta.get("imgsz"))
        if not self.dynamic:
            self.input_size = (int(fixed_hw[1]), int(fixed_hw[0]))
        else:
            self.input_size = imgsz or (640, 640)
        self.batch_size = batch_size if not (isinstance(shape[0], int) and shape[0] > 0) else int(shape[0])
        self.fixed_batch = isinstance(shape[0], int) and shape[0] > 0
        try:
            names = parse_names(meta["names"]) if "names" in meta else []
        except ValueError as exc:
            raise ModelError(f"model {self.path}: {exc}") from None
        self.layout, nc = self._warm_up(meta, len(names))
        if not names:
            names = [f"class{i}" for i in range(nc)]
        if len(names) != nc:
            raise ModelError(f"model {self.path}: {len(names)} class names in its metadata but {nc} classes in its output")
        self.category_ids = category_ids(names)
        self.class_names = {int(cid): name for cid, name in zip(self.category_ids, names)}

    # The warm-up run also tells the layout: with dynamic axes the output shape is known only then.
    def _warm_up(self, meta: dict[str, str], n_names: int) -> tuple[str, int]:
        w, h = self.input_size
        x = np.zeros((self.batch_size if self.fixed_batch else 1, 3, h, w), np.float32)
        try:
            outputs = self.session.run(None, {self.input_name: x})
        except Exception as exc:
            raise ModelError(f"model {self.path}: a test run on a {list(x.shape)} input failed "
                             f"({str(exc).splitlines()[0][:200]})") from None
        out = outputs[0]
        layout = _layout(out.shape, meta, n_names)
        if layout is None:
            raise ModelError(f"model {self.path}: output shape {list(out.shape)} matches none of the expected "
                             f"layouts {EXPECTED_LAYOUTS}" + (f" with nc={n_names} from its names" if n_names else ""))
        if layout == LAYOUT_E2E:
            nc = n_names or int(out[..., 5].max()) + 1
        elif layout == LAYOUT_V5:
            nc = out.shape[2] - 5
        else:
            nc = out.shape[1] - 4
        return layout, nc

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
                x = to_input([b[0] for b in boxes_lb], self.batch_size if self.fixed_batch else len(chunk))
                out = self.session.run(None, {self.input_name: x})[0]
                for k, i in enumerate(chunk):
                    boxes, scores, cls = self.decode(out[k], confidence)
                    keep = nms(boxes, scores, cls, nms_iou)
                    lb = boxes_lb[k][1]
                    boxes = lb.to_image(boxes[keep], (images[i].shape[1], images[i].shape[0]))
                    results[i] = plain_detections(boxes, scores[keep], self.category_ids[cls[keep]])
        return results  # type: ignore[return-value]

    def decode(self, out: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One image's raw output -> (D, 4) input-pixel boxes, (D,) scores, (D,) class indices, best first."""
        if self.layout == LAYOUT_E2E:
            boxes, scores, cls = out[:, :4], out[:, 4], out[:, 5].astype(np.int64)
        else:
            pred = out if self.layout == LAYOUT_V5 else out.T  # -> (N, 4 + [obj] + nc)
            cls_scores = pred[:, 5:] * pred[:, 4:5] if self.layout == LAYOUT_V5 else pred[:, 4:]
            cls = cls_scores.argmax(1)
            scores = cls_scores[np.arange(len(cls)), cls]
            cxcy, wh = pred[:, :2], pred[:, 2:4]
            boxes = np.concatenate([cxcy - wh / 2, cxcy + wh / 2], 1)
        sel = np.flatnonzero(scores >= confidence)
        sel = sel[np.argsort(-scores[sel], kind="stable")[:MAX_CANDIDATES]]
        return boxes[sel].astype(np.float32), scores[sel].astype(np.float32), cls[sel]


def to_input(images: Sequence[np.ndarray], batch: int | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB images of one size -> the (batch, 3, H, W) float32 input in [0, 1].

    One pass per channel straight into the input tensor (no stacked copy, no transposed copy):
    on a 1280x640 region that is a third of the time of stack, transpose and scale. Slots past
    the images (a fixed-batch model's padding) repeat the first image.
    """
    n = len(images)
    batch = n if batch is None else batch
    h, w = images[0].shape[:2]
    x = np.empty((batch, 3, h, w), np.float32)
    scale = np.float32(1 / 255.0)
    for k in range(batch):
        img = images[k] if k < n else images[0]
        for c in range(3):
            np.multiply(img[:, :, c], scale, out=x[k, c], casting="unsafe")
    return x


def _parse_imgsz(text: str | None) -> tuple[int, int] | None:
    if not text:
        return None
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return None
    if isinstance(value, int):
        return (value, value)
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return (int(value[1]), int(value[0]))  # Ultralytics stores [h, w]
    return None


def _layout(shape: tuple[int, ...], meta: dict[str, str], nc: int) -> str | None:
    if len(shape) != 3:
        return None
    _, a, b = shape
    if meta.get("layout") == LAYOUT_E2E or str(meta.get("end2end", "")).lower() == "true":
        return LAYOUT_E2E if b == 6 else None
    if nc:
        if b == 5 + nc:
            return LAYOUT_V5
        if a == 4 + nc:
            return LAYOUT_V8
        return None
    if b == 6:
        return LAYOUT_E2E
    if a > 4 and a < b:
        return LAYOUT_V8
    if b > 5:
        return LAYOUT_V5
    return None


def load_detector(model: str | Path = "", threads: int = THREADS, provider: str = "cpu") -> OnnxDetector:
    """The detector for ``model`` ("" = the shipped ``hazmat_centernet_int8.onnx``) on ``threads``
    intra-op threads (1 per worker when several processes share the cores) with the execution
    provider ``provider`` (``cpu`` or ``cuda``, :data:`PROVIDERS`); raises ModelError."""
    return OnnxDetector(Path(model) if str(model) else DEFAULT_MODEL, threads=threads, provider=provider)
