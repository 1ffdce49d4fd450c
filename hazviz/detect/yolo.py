"""Reading the outputs and metadata of YOLO-family ONNX detectors: pure functions, no onnxruntime.

Three output layouts exist among the detectors users bring (shapes per image batch):

- end-to-end ``[B, K, 6]``: ``x0, y0, x1, y1, score, class index`` in input pixels, decoded and
  suppressed in the graph. Ultralytics writes it for ``export(nms=True)`` of any model, for
  ``export(nms=False)`` of a model with a one-to-one head (YOLO26, YOLOv10), and by default for
  YOLOv10; the shipped CenterNet model uses it too.
- YOLOv5 raw ``[B, N, 5 + nc]``: ``cx, cy, w, h, objectness, class scores`` (also the
  Ultralytics YOLOv3 and YOLOv3-tiny repositories' exports).
- YOLOv8/v11 raw ``[B, 4 + nc, N]``: ``cx, cy, w, h, class scores`` (every Ultralytics
  ``export()`` of a v5u, v8, v9, v11 or v12 model without ``nms=True``, and YOLO26's default export,
  its one-to-many head, from Ultralytics 8.4.142 on).

Ultralytics' segmentation, pose, oriented-box and classification models (metadata ``task``) and
any model with more than one output are refused by :func:`unsupported_model`, in one line that
says so, before their outputs could be misread as boxes.

Which one a model has is told by its metadata when Ultralytics wrote it (``end2end``,
``args`` with ``nms``), else by the shape against the number of class names; when a shape fits two
layouts (``nc`` = 1 or 2), by which axis has the raw heads' anchor count for the input size.
"""

from __future__ import annotations

import ast
import math
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from hazviz.safe_io import read_text_limited

LAYOUT_E2E = "xyxy_score_class"
LAYOUT_V5 = "yolov5"
LAYOUT_V8 = "yolov8"
EXPECTED_LAYOUTS = ("end-to-end [B, K, 6] (x0, y0, x1, y1, score, class; Ultralytics export(nms=True), "
                    "YOLOv10, YOLO26 with nms=False), YOLOv5 raw [B, N, 5+nc] or YOLOv8/v11/YOLO26 raw [B, 4+nc, N]")
MAX_NAMES_BYTES = 1 << 20  # a names file of class names; more is not one
MAX_CANDIDATES = 3000  # boxes entering the NMS per image, best first (raw YOLO heads emit thousands)


# --------------------------------------------------------------------------- class names


def parse_names(text: str) -> list[str]:
    """Class names from an Ultralytics ``names`` string: a dict ``{0: 'a', ...}`` or list literal."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        raise ValueError(f"names metadata {text[:80]!r} is not a dict or list literal") from None
    names = _names_from_value(value)
    if names is None:
        raise ValueError(f"names metadata {text[:80]!r} is not a dict or list literal")
    return names


def _names_from_value(value: object) -> list[str] | None:
    if isinstance(value, dict):
        try:
            keys = sorted(value, key=int)
        except (TypeError, ValueError):
            return None
        if [int(k) for k in keys] != list(range(len(keys))):
            return None
        return [str(value[k]) for k in keys]
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    return None


def read_names_file(path: str | Path) -> list[str]:
    """Class names, in class-index order, from an Ultralytics ``data.yaml`` (its ``names:`` as a
    mapping or list) or a text file with one name per line (Darknet ``obj.names``, ``classes.txt``).

    Raises ValueError naming the file when it cannot be read or holds no names.
    """
    path = Path(path)
    try:
        text = read_text_limited(path, MAX_NAMES_BYTES, "names file", ValueError)
    except OSError as exc:
        raise ValueError(f"names file {path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ValueError(f"names file {path}: not UTF-8 text") from None
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"names file {path}: not valid YAML ({str(exc).splitlines()[0]})") from None
        names = _names_from_value(data.get("names")) if isinstance(data, dict) else None
        if not names:
            raise ValueError(f"names file {path}: no 'names:' list or 0..n-1 mapping in it")
        return names
    names = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    if not names:
        raise ValueError(f"names file {path}: no class names in it (expected one per line)")
    return names


def normalise_name(name: str) -> str:
    """The form names are matched in: case, spaces, dashes and underscores do not matter."""
    return re.sub(r"[\s_\-]+", "-", name.strip().lower())


def map_names_to_categories(names: Sequence[str], categories: Mapping[int, str],
                            also_known: Sequence[str] = ()) -> np.ndarray:
    """Model class index -> category id, matching ``names`` to ``categories`` (id -> name) by name.

    A name in ``also_known`` (the hazmat classes) that this dataset does not annotate gets an id
    above every category's, so its boxes are shown and never scored. Raises ValueError listing the
    names that match neither (and the categories there are).
    """
    by_name = {normalise_name(n): cid for cid, n in categories.items()}
    known = {normalise_name(n) for n in also_known}
    missing = [n for n in names if normalise_name(n) not in by_name and normalise_name(n) not in known]
    if missing:
        shown = ", ".join(repr(n) for n in missing[:8]) + (f" and {len(missing) - 8} more" if len(missing) > 8 else "")
        raise ValueError(f"class names {shown} match no dataset category "
                         f"({', '.join(categories.values())}); give the model's names with --names FILE "
                         f"or rename them")
    next_id = max(categories, default=0) + 1
    ids = []
    for n in names:
        key = normalise_name(n)
        if key not in by_name:
            by_name[key], next_id = next_id, next_id + 1
        ids.append(by_name[key])
    return np.array(ids, np.int64)


# --------------------------------------------------------------------------- what is not a detector

# Ultralytics' metadata ``task`` -> the words for what such a model is
UNSUPPORTED_TASKS = {"segment": "segmentation", "pose": "pose", "obb": "oriented-box (OBB)",
                     "classify": "classification"}
# Channels an Ultralytics head adds per box beyond the class scores: mask coefficients, 17 keypoints x 3
EXTRA_CHANNELS = {32: "segmentation", 51: "pose"}
PYTORCH_SUFFIXES = (".pt", ".pth", ".ckpt")
# torch.save writes a zip archive; before PyTorch 1.6, a pickle (protocol 2)
PYTORCH_MAGIC = (b"PK\x03\x04", b"\x80\x02")


def pytorch_checkpoint_hint(path: Path, head: bytes) -> str | None:
    """The one-line refusal for a PyTorch checkpoint (by its suffix or its first bytes ``head``), else None."""
    if path.suffix.lower() not in PYTORCH_SUFFIXES and not head.startswith(PYTORCH_MAGIC):
        return None
    return (f"model {path} is a PyTorch checkpoint, not an ONNX model: export it to ONNX first: "
            f"yolo export model={path} format=onnx")


def unsupported_model(meta: Mapping[str, str], outputs: Sequence[tuple[str, Sequence[object]]]) -> str | None:
    """Why a model is no detector hazviz reads (``"segmentation models are not supported ..."``), or None.

    Args:
        meta: the model's metadata; Ultralytics writes ``task``.
        outputs: (name, shape) of each graph output; a detector has exactly one.
    """
    task = str(meta.get("task", "detect")).strip().lower()
    if task in UNSUPPORTED_TASKS:
        return (f"it is an Ultralytics {UNSUPPORTED_TASKS[task]} model (task={task}): {UNSUPPORTED_TASKS[task]} "
                f"models are not supported; hazviz reads detection models (task=detect)")
    if len(outputs) == 1:
        return None
    shown = ", ".join(f"{name} {list(shape)}" for name, shape in outputs)
    if len(outputs) == 2 and len(outputs[1][1]) == 4:  # Ultralytics' segmentation: boxes + mask prototypes
        return (f"it has 2 outputs ({shown}), the second one mask prototypes: segmentation models are not "
                f"supported; hazviz reads detection models with one output")
    return (f"it has {len(outputs)} outputs ({shown}); hazviz reads detection models with one output in one of "
            f"the layouts {EXPECTED_LAYOUTS} (boxes and scores in separate outputs are not read)")


def extra_channels_hint(classes: int, n_names: int) -> str:
    """``"; ... segmentation models are not supported"`` when a raw head has as many channels beyond
    ``n_names`` classes as a segmentation or pose head adds, else ``""``."""
    kind = EXTRA_CHANNELS.get(classes - n_names) if n_names else None
    if kind is None:
        return ""
    return (f"; {classes - n_names} channels more than classes is what a {kind} head adds: "
            f"{kind} models are not supported")


# --------------------------------------------------------------------------- metadata


def parse_imgsz(text: str | None) -> tuple[int, int] | None:
    """Ultralytics ``imgsz`` metadata (``640`` or ``[h, w]``) -> (width, height), None if absent."""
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


def declares_end_to_end(meta: Mapping[str, str]) -> bool:
    """True when the metadata says the graph already decodes and suppresses its boxes."""
    if meta.get("layout") == LAYOUT_E2E or str(meta.get("end2end", "")).strip().lower() == "true":
        return True
    try:
        args = ast.literal_eval(meta.get("args", "") or "{}")
    except (ValueError, SyntaxError):
        return False
    return isinstance(args, dict) and bool(args.get("nms"))


ULTRALYTICS_NMS_CONF = 0.25  # the score Ultralytics' export(nms=True) keeps in the graph unless given conf=


def built_in_floor(meta: Mapping[str, str]) -> float | None:
    """The lowest score a model can output, where its graph drops boxes below one; None when not known.

    A model may say so in a ``score_floor`` metadata entry. Ultralytics' ``export(nms=True)``
    suppresses in the graph at the export's ``conf``, which its metadata does not record: the
    export default is assumed unless ``args`` holds a ``conf``. An end-to-end head (YOLOv10,
    YOLO26) keeps its top boxes whatever their score: no floor.
    """
    try:
        if "score_floor" in meta:
            return float(meta["score_floor"])
        args = ast.literal_eval(meta.get("args", "") or "{}")
    except (ValueError, SyntaxError):
        return None
    if isinstance(args, dict) and args.get("nms"):
        conf = args.get("conf")
        return float(conf) if isinstance(conf, (int, float)) and conf > 0 else ULTRALYTICS_NMS_CONF
    return None


def raw_anchor_counts(input_hw: tuple[int, int]) -> tuple[int, set[int]]:
    """Boxes a raw head emits for an (H, W) input: (YOLOv8-style, {YOLOv5-style P3-P5, v3-tiny P4-P5})."""
    h, w = input_hw

    def cells(strides: Sequence[int]) -> int:
        return sum(math.ceil(h / s) * math.ceil(w / s) for s in strides)

    return cells((8, 16, 32)), {3 * cells((8, 16, 32)), 3 * cells((16, 32))}


def output_layout(shape: Sequence[int], meta: Mapping[str, str], n_names: int,
                  input_hw: tuple[int, int]) -> str | None:
    """Which layout a ``[B, a, b]`` output has (None: none fits).

    Args:
        shape: the output's shape from a run on an (H, W) = ``input_hw`` input.
        meta: the model's metadata (Ultralytics keys ``end2end``, ``args``).
        n_names: number of class names known (0: unknown).
    """
    if len(shape) != 3:
        return None
    _, a, b = (int(d) for d in shape)
    if declares_end_to_end(meta):
        return LAYOUT_E2E if b == 6 else None
    candidates = []
    if b == 6:
        candidates.append(LAYOUT_E2E)
    if b > 5 and (not n_names or b == 5 + n_names):
        candidates.append(LAYOUT_V5)
    if a > 4 and (not n_names or a == 4 + n_names):
        candidates.append(LAYOUT_V8)
    if len(candidates) <= 1:
        return candidates[0] if candidates else None
    v8_count, v5_counts = raw_anchor_counts(input_hw)
    if LAYOUT_V8 in candidates and b == v8_count:
        return LAYOUT_V8
    if LAYOUT_V5 in candidates and a in v5_counts:
        return LAYOUT_V5
    if LAYOUT_E2E in candidates:
        return LAYOUT_E2E
    return LAYOUT_V8 if a < b else LAYOUT_V5  # the box axis is the long one


def class_count(output: np.ndarray, layout: str, n_names: int) -> int:
    """Number of classes a ``[B, a, b]`` output of ``layout`` holds (end-to-end: from the names)."""
    if layout == LAYOUT_E2E:
        return n_names or int(output[..., 5].max()) + 1
    if layout == LAYOUT_V5:
        return output.shape[2] - 5
    return output.shape[1] - 4


# --------------------------------------------------------------------------- decoding


def decode(output: np.ndarray, layout: str, confidence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One image's output (the batch axis removed) -> boxes, scores, class indices, best first.

    Returns:
        (D, 4) float32 ``x0, y0, x1, y1`` in input pixels, (D,) float32 scores at least
        ``confidence``, (D,) int64 class indices; at most :data:`MAX_CANDIDATES` boxes.
    """
    if layout == LAYOUT_E2E:
        boxes, scores, cls = output[:, :4], output[:, 4], output[:, 5].astype(np.int64)
    else:
        pred = output if layout == LAYOUT_V5 else output.T  # -> (N, 4 + [obj] + nc)
        cls_scores = pred[:, 5:] * pred[:, 4:5] if layout == LAYOUT_V5 else pred[:, 4:]
        cls = cls_scores.argmax(1)
        scores = cls_scores[np.arange(len(cls)), cls]
        cxcy, wh = pred[:, :2], pred[:, 2:4]
        boxes = np.concatenate([cxcy - wh / 2, cxcy + wh / 2], 1)
    sel = np.flatnonzero(scores >= confidence)
    sel = sel[np.argsort(-scores[sel], kind="stable")[:MAX_CANDIDATES]]
    return boxes[sel].astype(np.float32), scores[sel].astype(np.float32), cls[sel].astype(np.int64)
