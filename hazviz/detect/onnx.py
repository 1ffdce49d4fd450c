"""The onnxruntime detector: the project's own CenterNet model and YOLO exports users bring.

The output layouts, their metadata and their decoding live in :mod:`hazviz.detect.yolo`; this
module runs the session, letterboxes the images and maps class indices to dataset category ids.

Class names come from the ONNX metadata ``names`` (Ultralytics writes ``"{0: 'explosive', 1:
'flammable', ...}"``), or from ``names`` given to the loader (a ``--names`` file) for a model that
stores none. Given names that differ from the model's own (another order, other names) are refused
in one line showing both lists, unless ``names_override`` forces them: a wrong order silently swaps
classes. They map to the dataset's categories by name; a hazmat class the dataset does not
annotate gets an id of its own (shown, never scored), and any other name is an error. A model
without names gets class i = category i + 1 (the order of the dataset's YOLO export), with a warning.

A model with dynamic height and width (the shipped one) runs every image at its own scale,
padded up to a multiple of the stride: rectification has already fixed the sign's pixel size,
and resizing would undo it. A model with a fixed input size gets each image letterboxed to it.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from hazviz.data.frame import CLASS_NAMES
from hazviz.detect import Detections, yolo
from hazviz.detect.boxes import letterbox, nms, plain_detections
from hazviz.errors import ModelError

MODEL_DIR = Path(__file__).resolve().parent / "models"
FLOAT_MODEL = MODEL_DIR / "hazmat_centernet.onnx"  # the trained model, as exported
# FLOAT_MODEL quantised to 8 bits (uint8 weights) by ``python -m hazviz.detect.quantize``: a quarter
# of the file, the same detections.
INT8_MODEL = MODEL_DIR / "hazmat_centernet_int8.onnx"
# The shipped default. uint8 weights are exact on every x86 CPU because onnxruntime widens them to
# 16 bits before multiplying, and that is slower than its float kernels: on an AVX2 EPYC the int8
# file took 205 ns of CPU per pixel of the sample's dense regions, the float one 169 (interleaved).
DEFAULT_MODEL = FLOAT_MODEL
MAX_MODEL_BYTES = 2 << 30  # protobuf's limit: an ONNX file (without external data) is never larger
THREADS = 2  # default intra-op threads: the target machine has two cores
# detector.provider -> onnxruntime execution providers, in order of preference
PROVIDERS = {"cpu": ["CPUExecutionProvider"], "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"]}

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- detector


class OnnxDetector:
    """An ONNX detection model run by onnxruntime on 2 threads (see the module docstring).

    Attributes:
        path: the model file.
        input_size: (width, height) the model was trained at (metadata ``imgsz``, else the input shape).
        fixed_input: the (width, height) every image is letterboxed to; None for a dynamic model.
        class_names: dataset category id -> the model's name for it.
        layout: which output layout the model has (see :mod:`hazviz.detect.yolo`).
        score_floor: the lowest score its graph can output (an Ultralytics ``export(nms=True)``
            keeps 0.25 and up); None when it outputs every score (see :func:`yolo.built_in_floor`).
        dynamic: True when the model takes any H, W (multiples of ``stride``).
        stride: the H, W multiple a dynamic model needs.
        batch_size: most images per ``run`` (1 for fixed-batch exports).
    """

    def __init__(self, path: str | Path, batch_size: int = 8, threads: int = THREADS,
                 names: Sequence[str] | None = None, categories: Mapping[int, str] | None = None,
                 provider: str = "cpu", names_override: bool = False):
        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"model {self.path}: no such file (expected an ONNX detector with output "
                             f"{yolo.EXPECTED_LAYOUTS})")
        if self.path.stat().st_size > MAX_MODEL_BYTES:
            raise ModelError(f"model {self.path}: {self.path.stat().st_size / 2**30:.1f} GB, larger than an ONNX "
                             f"file can be (2 GB); is it the right file?")
        with open(self.path, "rb") as f:
            hint = yolo.pytorch_checkpoint_hint(self.path, f.read(4))
        if hint:
            raise ModelError(hint)
        self.session = _open_session(self.path, threads, provider)
        self.provider = provider
        meta = self.session.get_modelmeta().custom_metadata_map
        why = yolo.unsupported_model(meta, [(o.name, o.shape) for o in self.session.get_outputs()])
        if why:
            raise ModelError(f"model {self.path}: {why}")
        self._read_input(meta, batch_size)
        names = self._class_names(meta, names, names_override)
        self.score_floor = yolo.built_in_floor(meta)
        self.layout, nc = self._warm_up(meta, len(names))
        if names and len(names) < nc:
            raise ModelError(f"model {self.path}: {len(names)} class names but class index {nc - 1} in its output")
        self.category_ids, names = self._category_ids(names, nc, dict(CLASS_NAMES if categories is None else categories))
        self.class_names = {int(cid): name for cid, name in zip(self.category_ids, names)}

    def __repr__(self) -> str:
        """``OnnxDetector('best.onnx', yolov8, fixed 640x640, 13 classes, cpu)``."""
        size = "dynamic input" if self.dynamic else "fixed {}x{}".format(*self.input_size)
        return f"OnnxDetector({self.path.name!r}, {self.layout}, {size}, {len(self.class_names)} classes, {self.provider})"

    def _read_input(self, meta: Mapping[str, str], batch_size: int) -> None:
        """The input tensor's name, its fixed or dynamic size and batch (see the class attributes)."""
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
        self.fixed_batch = isinstance(shape[0], int) and shape[0] > 0
        self.batch_size = int(shape[0]) if self.fixed_batch else batch_size

    def _class_names(self, meta: Mapping[str, str], given: Sequence[str] | None, override: bool) -> list[str]:
        """The model's class names: its own (Ultralytics' ``names`` metadata), or ``given`` where it
        stores none (or ``override``); [] when neither has any."""
        try:
            own = yolo.parse_names(meta["names"]) if "names" in meta else []
        except ValueError as exc:
            if given is None:
                raise ModelError(f"model {self.path}: {exc}; give the names with --names FILE") from None
            own = []  # unreadable metadata: the given names are all there is
        if given is None:
            return own
        if own and not override:
            if [yolo.normalise_name(n) for n in given] != [yolo.normalise_name(n) for n in own]:
                raise ModelError(f"model {self.path} stores the class names {own} but detector.names (--names) "
                                 f"gives {list(given)}; drop --names, or add --names-override to use them")
            return own
        return list(given)

    def _category_ids(self, names: list[str], nc: int, categories: dict[int, str]) -> tuple[np.ndarray, list[str]]:
        """(nc,) int64 dataset category id of each class index, and the class names: the model's,
        matched to ``categories`` by name, or without names the categories 1..nc in order."""
        if names:
            try:
                return yolo.map_names_to_categories(names, categories, CLASS_NAMES.values()), names
            except ValueError as exc:
                raise ModelError(f"model {self.path}: {exc}") from None
        log.warning("model %s has no class names; class i is taken as category i + 1 "
                    "(give the names with --names FILE)", self.path)
        category_ids = np.arange(1, nc + 1, dtype=np.int64)
        if any(int(c) not in categories for c in category_ids):
            raise ModelError(f"model {self.path}: {nc} classes but the dataset has {len(categories)} "
                             f"categories; give the model's names with --names FILE")
        return category_ids, [categories[int(c)] for c in category_ids]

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
            classes = yolo.class_count(out, unnamed, 0)
            raise ModelError(f"model {self.path}: {n_names} class names but {classes} classes in its {unnamed} "
                             f"output {list(out.shape)}" + yolo.extra_channels_hint(classes, n_names))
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
                x = to_input([b[0] for b in boxes_lb], self.batch_size if self.fixed_batch else len(chunk))
                out = self.session.run(None, {self.input_name: x})[0]
                for k, i in enumerate(chunk):
                    boxes, scores, cls = yolo.decode(out[k], self.layout, confidence)
                    if len(cls) and not 0 <= cls.min() <= cls.max() < len(self.category_ids):
                        raise ModelError(f"model {self.path}: class index {int(cls.max())} in its output, but "
                                         f"{len(self.category_ids)} class names")
                    keep = nms(boxes, scores, cls, nms_iou)
                    lb = boxes_lb[k][1]
                    boxes = lb.to_image(boxes[keep], (images[i].shape[1], images[i].shape[0]))
                    results[i] = plain_detections(boxes, scores[keep], self.category_ids[cls[keep]],
                                                  names=self.class_names)
        return results  # type: ignore[return-value]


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


def _open_session(path: Path, threads: int, provider: str):
    """An onnxruntime session for the model at ``path`` on ``threads`` intra-op threads and the
    execution providers of ``provider`` (:data:`PROVIDERS`); raises ModelError."""
    import onnxruntime as ort

    if provider not in PROVIDERS:
        raise ModelError(f"detector.provider {provider!r}: choose from {', '.join(PROVIDERS)}")
    if PROVIDERS[provider][0] not in ort.get_available_providers():
        raise ModelError(f"detector.provider {provider!r}: this onnxruntime has no {PROVIDERS[provider][0]} "
                         f"(install the gpu extra, pip install -e \".[gpu]\", on a machine with CUDA)")
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Spinning threads would burn the other core between tiles, which the UI thread needs.
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=so, providers=PROVIDERS[provider])
    except Exception as exc:  # onnxruntime raises its own untyped errors for corrupt files
        raise ModelError(f"model {path}: onnxruntime cannot load it ({str(exc).splitlines()[0][:200]})") from None
