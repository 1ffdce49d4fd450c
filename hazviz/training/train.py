"""``hazviz train``: the canonical-view CenterNet detector, trained on fronto-parallel crops only.

The model is small and fully convolutional: a plain conv backbone down to stride 32, a two-step
top-down path back to stride 8, and two heads at stride 8, a class heatmap (13 channels) and a
box regression ``(dx, dy, log w, log h)`` (4 channels). One scale suffices because rectification
fixes the sign's pixel size. The ONNX export decodes in the graph (sigmoid, 3x3 max-pool peaks,
top-K) to ``[B, K, 6]`` rows ``x0, y0, x1, y1, score, class index`` in input pixels, with dynamic
H and W (multiples of 8).

Training data are the synthetic generator's canonical 320² crops in YOLO format
(``data/canonical/yolo/``). Augmentation jitters scale and position, and degrades the pixels as
real cameras and placards do (:mod:`hazviz.data.photometric`). It never flips (placards carry
digits and text) and never warps perspective: the method's premise is that the detector never has to learn it.

torch is imported only inside the functions here (the ``[train]`` extra); nothing at run time
imports this module.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hazviz.data.dataset import CATEGORIES
from hazviz.detect.onnx import DEFAULT_MODEL
from hazviz.params import DetectorParams, ParamError
from hazviz.safe_io import write_bytes, write_text
from hazviz.data.photometric import random_degradation

NUM_CLASSES = len(CATEGORIES)
STRIDE = 8
INPUT = 320
TOP_K = 100
DEFAULT_DATA = Path("data/canonical/yolo")
DEFAULT_OUT_NAME = "best.onnx"  # in --workdir: a training run never writes into the installed package


# --------------------------------------------------------------------------- data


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

    The photometric part is :func:`hazviz.data.photometric.random_degradation` (exposure, gain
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


def make_targets(boxes: np.ndarray, size: int = INPUT, stride: int = STRIDE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets of one image at stride ``stride``.

    Returns:
        heatmap (C, h, w) float32: an elliptical Gaussian per sign, 1 at its centre cell;
        reg (4, h, w) float32: ``dx, dy, log(w / stride), log(h / stride)`` where the centre is
        ``((ix + dx) * stride, (iy + dy) * stride)``;
        weight (h, w) float32: where ``reg`` is supervised (the Gaussian > 0.3), weighted by it.
    """
    fh = fw = size // stride
    heat = np.zeros((NUM_CLASSES, fh, fw), np.float32)
    reg = np.zeros((4, fh, fw), np.float32)
    weight = np.zeros((fh, fw), np.float32)
    ys, xs = np.mgrid[0:fh, 0:fw].astype(np.float32)
    # larger boxes first, so that a small sign on top of a large one keeps its own regression target
    for cid, x0, y0, x1, y1 in sorted(boxes.tolist(), key=lambda b: -(b[3] - b[1]) * (b[4] - b[2])):
        bw, bh = x1 - x0, y1 - y0
        if bw < 2 or bh < 2:
            continue
        cx, cy = (x0 + x1) / 2 / stride, (y0 + y1) / 2 / stride
        icx, icy = min(int(cx), fw - 1), min(int(cy), fh - 1)
        sx, sy = max(0.54 * bw / 6 / stride, 0.5), max(0.54 * bh / 6 / stride, 0.5)
        g = np.exp(-((xs - icx) ** 2) / (2 * sx * sx) - ((ys - icy) ** 2) / (2 * sy * sy))
        c = int(cid) - 1
        heat[c] = np.maximum(heat[c], g)
        heat[c, icy, icx] = 1.0
        m = g > 0.3
        reg[0][m] = cx - xs[m]
        reg[1][m] = cy - ys[m]
        reg[2][m] = math.log(bw / stride)
        reg[3][m] = math.log(bh / stride)
        weight[m] = g[m]
    return heat, reg, weight


# --------------------------------------------------------------------------- model


def build_model(decode: bool = True, width: int = 48):
    """The CenterNet; ``decode`` adds the in-graph top-K decoding (for export and validation).

    About 0.5 M parameters and 0.28 GMAC per 320² image: two stride-2 convs bring the image to
    stride 4 cheaply (full-resolution layers dominate the cost on a CPU), then stride 8, 16 and 32
    stages, a top-down path back to stride 8 for the receptive field a 200 px sign needs, and a
    shared 3x3 head conv before the 1x1 heatmap and box outputs.
    """
    import torch
    from torch import nn
    import torch.nn.functional as F

    def conv(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    class CenterNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.decode = decode
            self.s4 = nn.Sequential(conv(3, 16, 2), conv(16, 24, 2))
            self.s8 = nn.Sequential(conv(24, 48, 2), conv(48, 48))
            self.s16 = nn.Sequential(conv(48, 96, 2), conv(96, 96))
            self.s32 = nn.Sequential(conv(96, 128, 2), conv(128, 128))
            self.lat32 = nn.Conv2d(128, width, 1)
            self.lat16 = nn.Conv2d(96, width, 1)
            self.lat8 = nn.Conv2d(48, width, 1)
            self.smooth16 = conv(width, width)
            self.smooth8 = conv(width, width)
            self.head = conv(width, 64)
            self.heat = nn.Conv2d(64, NUM_CLASSES, 1)
            self.box = nn.Conv2d(64, 4, 1)
            nn.init.constant_(self.heat.bias, -2.19)  # prior 0.1: the focal loss starts calm

        def heads(self, x):
            c8 = self.s8(self.s4(x))
            c16 = self.s16(c8)
            c32 = self.s32(c16)
            p16 = self.smooth16(self.lat16(c16) + F.interpolate(self.lat32(c32), size=c16.shape[2:], mode="nearest"))
            p8 = self.smooth8(self.lat8(c8) + F.interpolate(p16, size=c8.shape[2:], mode="nearest"))
            h = self.head(p8)
            return self.heat(h), self.box(h)

        def forward(self, x):
            heat, box = self.heads(x)
            if not self.decode:
                return heat, box
            return decode_topk(heat, box)

    return CenterNet()


def load_onnx_weights(model, path: Path) -> None:
    """Load an exported model's weights into ``model`` (built by :func:`build_model`).

    The export folds each BatchNorm into its conv, so the ONNX file holds one weight and bias per
    conv + BN pair, in module order, under generated names; the 1x1 convs keep their own names.
    Each BatchNorm becomes the identity (mean 0, variance 1 - eps, scale 1) with the folded bias as
    its shift, so the torch model computes what the file does while its BatchNorms stay in eval
    mode (:func:`freeze_batchnorm`).
    """
    import onnx
    import torch
    from onnx import numpy_helper
    from torch import nn

    inits = {t.name: numpy_helper.to_array(t) for t in onnx.load(str(path)).graph.initializer}
    named = {k: v for k, v in inits.items() if not k.startswith("onnx::")}
    folded = [inits[k] for k in sorted((k for k in inits if k.startswith("onnx::")), key=lambda k: int(k.rsplit("_", 1)[1]))]
    pairs = [(m[0], m[1]) for m in model.modules()
             if isinstance(m, nn.Sequential) and len(m) == 3 and isinstance(m[1], nn.BatchNorm2d)]
    if len(folded) != 2 * len(pairs):
        raise ValueError(f"{path}: {len(folded) // 2} folded conv+BatchNorm layers, the model has {len(pairs)}")
    with torch.no_grad():
        for (conv, bn), w, b in zip(pairs, folded[0::2], folded[1::2]):
            if tuple(conv.weight.shape) != w.shape:
                raise ValueError(f"{path}: a folded conv of shape {w.shape} where the model has {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(np.array(w)))
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(np.array(b)))
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
        state = model.state_dict()
        for k, v in named.items():
            if k not in state or tuple(state[k].shape) != v.shape:
                raise ValueError(f"{path}: initializer {k} {v.shape} does not match the model")
            state[k].copy_(torch.from_numpy(np.array(v)))


def freeze_batchnorm(model) -> None:
    """Put the BatchNorms in eval mode (running statistics, still a learnt scale and shift): a
    fine-tune from folded weights has no batch statistics to continue from."""
    from torch import nn

    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()


def decode_topk(heat_logits, box):
    """(B, C, h, w) heatmap logits and (B, 4, h, w) box regression -> (B, TOP_K, 6) rows
    ``x0, y0, x1, y1, score, class index`` in input pixels (the decoding the ONNX graph holds)."""
    import torch
    import torch.nn.functional as F

    heat = torch.sigmoid(heat_logits)
    peaks = heat * (F.max_pool2d(heat, 3, 1, 1) == heat).to(heat.dtype)
    b, c, h, w = heat.shape
    scores, idx = torch.topk(peaks.reshape(b, -1), TOP_K, dim=1)
    hw = h * w
    cls = torch.div(idx, hw, rounding_mode="floor")
    pos = idx - cls * hw
    iy = torch.div(pos, w, rounding_mode="floor")
    ix = pos - iy * w
    r = torch.gather(box.reshape(b, 4, -1), 2, pos.unsqueeze(1).expand(b, 4, TOP_K))
    cx = (ix.to(heat.dtype) + r[:, 0]) * STRIDE
    cy = (iy.to(heat.dtype) + r[:, 1]) * STRIDE
    bw = torch.exp(r[:, 2].clamp(max=6.0)) * STRIDE
    bh = torch.exp(r[:, 3].clamp(max=6.0)) * STRIDE
    return torch.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2, scores, cls.to(heat.dtype)], 2)


def focal_loss(logits, target):
    """CenterNet's penalty-reduced focal loss, normalised by the number of centres."""
    import torch
    import torch.nn.functional as F

    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    neg = 1 - pos
    pos_loss = -F.logsigmoid(logits) * (1 - p) ** 2 * pos
    neg_loss = -F.logsigmoid(-logits) * p ** 2 * (1 - target) ** 4 * neg
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1)


# --------------------------------------------------------------------------- export and validation


def export_onnx(model, path: Path, meta: dict[str, str], check_image: np.ndarray | None = None) -> dict[str, float]:
    """Export ``model`` (decode on) to ``path`` atomically and check onnxruntime against torch.

    The check runs at 320² and at 384x640 (dynamic H, W): heatmap-head logits and box-head
    outputs of a second, heads-only export must agree within 1e-4 (relative where |value| > 1);
    the decoded rows above 0.2
    (real detections) in score within 1e-4 and in box within 1e-3 px (exp of the size head
    amplifies float32 rounding).
    Raises AssertionError otherwise.
    """
    import onnx
    import onnxruntime as ort
    import torch

    model = model.eval()
    path = Path(path)
    tmp = path.with_suffix(".tmp.onnx")
    dummy = torch.zeros(1, 3, INPUT, INPUT)
    with torch.no_grad():
        torch.onnx.export(model, (dummy,), str(tmp), input_names=["images"], output_names=["output0"],
                          dynamic_axes={"images": {0: "batch", 2: "height", 3: "width"}, "output0": {0: "batch"}},
                          opset_version=17, dynamo=False)
    proto = onnx.load(str(tmp))
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.save(proto, str(tmp))

    diffs = {"heads": 0.0, "scores": 0.0, "boxes": 0.0}
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(str(tmp), so, providers=["CPUExecutionProvider"])
    heads_path = path.with_suffix(".heads.tmp.onnx")
    model.decode = False
    try:
        with torch.no_grad():
            torch.onnx.export(model, (dummy,), str(heads_path), input_names=["images"], output_names=["heat", "box"],
                              dynamic_axes={"images": {0: "batch", 2: "height", 3: "width"}}, opset_version=17, dynamo=False)
        heads_sess = ort.InferenceSession(str(heads_path), so, providers=["CPUExecutionProvider"])
        rng = np.random.default_rng(0)
        for h, w in ((INPUT, INPUT), (384, 640)):
            if check_image is not None:
                x = cv2.resize(check_image, (w, h)).transpose(2, 0, 1)[None].astype(np.float32) / 255
            else:
                x = rng.random((1, 3, h, w), np.float32)
            with torch.no_grad():
                t_heat, t_box = (a.numpy() for a in model(torch.from_numpy(x)))
                model.decode = True
                t_out = model(torch.from_numpy(x)).numpy()
                model.decode = False
            o_heat, o_box = heads_sess.run(None, {"images": x})
            o_out = sess.run(None, {"images": x})[0]
            # relative to the magnitude beyond 1: a trained heatmap has logits of -15, whose float32
            # rounding alone differs by more than 1e-4 between two conv implementations
            rel = lambda a, b: float((np.abs(a - b) / np.maximum(1.0, np.abs(a))).max())  # noqa: E731
            diffs["heads"] = max(diffs["heads"], rel(t_heat, o_heat), rel(t_box, o_box))
            # Peaks with nearly equal scores may leave top-K in another order, and near-flat heatmap
            # regions (an untrained model) give different peak sets: compare the sorted scores of
            # real detections (> 0.2), and each onnxruntime box with the nearest torch box of its class.
            ref = t_out[0]
            n = int((ref[:, 4] > 0.2).sum())
            top_t, top_o = np.sort(ref[:, 4])[::-1][:n], np.sort(o_out[0, :, 4])[::-1][:n]
            diffs["scores"] = max(diffs["scores"], float(np.abs(top_t - top_o).max(initial=0)))
            for row in o_out[0, o_out[0, :, 4] > 0.2]:
                same = ref[ref[:, 5] == row[5]]
                assert len(same), "classes differ"
                diffs["boxes"] = max(diffs["boxes"], float(np.abs(same[:, :4] - row[:4]).max(1).min()))
    finally:
        model.decode = True
        heads_path.unlink(missing_ok=True)
    assert diffs["heads"] <= 1e-4, f"onnxruntime differs from torch by {diffs['heads']:.2e} on the heads"
    assert diffs["scores"] <= 1e-4, f"onnxruntime scores differ from torch by {diffs['scores']:.2e}"
    assert diffs["boxes"] <= 1e-3, f"onnxruntime boxes differ from torch by {diffs['boxes']:.2e} px"
    os.replace(tmp, path)  # readers never see a half-written model
    return diffs


def val_ground_truth(val: "CanonicalSet") -> dict[str, Any]:
    """The validation crops' boxes as a COCO ground-truth dict (image ids 1..N)."""
    from hazviz.data.synth.writer import coco_categories

    images, anns = [], []
    for i, (img, gt) in enumerate(zip(val.images, val.boxes)):
        images.append({"id": i + 1, "width": img.shape[1], "height": img.shape[0], "file_name": val.paths[i].name})
        for c, x0, y0, x1, y1 in gt.tolist():
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": int(c),
                         "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0), "iscrowd": 0})
    return {"images": images, "annotations": anns, "categories": coco_categories()}


def validate_onnx(path: Path, val: "CanonicalSet", confidence: float = 0.05) -> tuple[float, dict[int, float]]:
    """mAP50 (and AP50 per category) of the exported model on the validation crops, run by
    :class:`hazviz.detect.onnx.OnnxDetector` and scored by :mod:`hazviz.eval.coco` (faster-coco-eval)."""
    from hazviz.detect.loading import load_detector_for
    from hazviz.eval.coco import detections_to_results, evaluate

    det = load_detector_for(DetectorParams(model=str(path)))
    results = [r for i, d in enumerate(det.detect(val.images, confidence, 0.5)) for r in detections_to_results(i + 1, d)]
    gt = val_ground_truth(val)
    overall = evaluate(gt, results)["AP50"] or 0.0
    per_class = {}
    for cid in CATEGORIES:  # one class's GT and results at a time: COCO's mean is then that class's AP
        gt_c = {**gt, "annotations": [a for a in gt["annotations"] if a["category_id"] == cid]}
        if gt_c["annotations"]:
            per_class[cid] = evaluate(gt_c, [r for r in results if r["category_id"] == cid])["AP50"] or 0.0
    return float(overall), per_class


# --------------------------------------------------------------------------- the command


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="YOLO export of canonical crops (images/{train,val})")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"ONNX file written with the best validation mAP50 (default: WORKDIR/{DEFAULT_OUT_NAME}); "
                             "never the shipped model")
    parser.add_argument("--minutes", type=float, default=40.0, help="wall-clock budget; the learning rate anneals over it")
    parser.add_argument("--export-every", type=float, default=5.0, help="minutes between checkpoint + ONNX export + validation")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--crop", type=int, default=256,
                        help="training crop side (px, multiple of 8) cut from the jittered image; the scale is unchanged")
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--smear-max", type=float, default=6.0,
                        help="largest one-axis resolution loss of the blur jitter (1 = off; 75 deg yaw needs ~5)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the CPU is shared)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", type=Path, default=None, help="checkpoint (.pt) to continue from")
    parser.add_argument("--init-onnx", type=Path, default=None,
                        help="fine-tune from this exported model's weights (BatchNorms frozen)")
    parser.add_argument("--photometric", type=float, default=1.0,
                        help="strength of the photometric degradations (0 = off, 1 = the default mix)")
    parser.add_argument("--workdir", type=Path, default=Path("data/train"), help="checkpoints and the history")
    parser.add_argument("--evaluate", type=Path, nargs="+", default=None, metavar="MODEL",
                        help="only validate these ONNX models on the clean and the photometrically degraded "
                             "validation crops (seed 0, strength --photometric), and exit")


def degraded_copy(val: CanonicalSet, strength: float, seed: int = 0) -> CanonicalSet:
    """The validation crops through :func:`~hazviz.data.photometric.random_degradation` (a fixed
    draw per seed), boxes unchanged: how a model holds up in bad light and blur."""
    rng = np.random.default_rng(seed)
    out = CanonicalSet.__new__(CanonicalSet)
    out.root, out.split, out.paths, out.boxes, out._known = val.root, val.split, val.paths, val.boxes, val._known
    out.images = [np.clip(random_degradation(img.astype(np.float32) / 255, rng, strength) * 255 + 0.5, 0, 255).astype(np.uint8)
                  for img in val.images]
    return out


def evaluate_models(models: list[Path], data: Path, strength: float) -> int:
    """Print each model's validation mAP50 on the clean and the degraded crops."""
    val = CanonicalSet(data, "val")
    if not len(val):
        raise FileNotFoundError(f"{data}: no YOLO validation crops (images/val)")
    degraded = degraded_copy(val, strength)
    for model in models:
        clean, _ = validate_onnx(model, val)
        bad, _ = validate_onnx(model, degraded)
        print(f"{model}: val mAP50 {clean:.4f} clean, {bad:.4f} degraded (strength {strength}, {len(val)} crops)", flush=True)
    return 0


def output_path(out: Path | None, workdir: Path) -> Path:
    """Where ``hazviz train`` writes its best model: ``out``, or ``workdir/best.onnx``.

    Raises ParamError for the shipped model's own file: a run would replace it in the installed
    package, and with it every result that names it.
    """
    path = Path(out) if out is not None else Path(workdir) / DEFAULT_OUT_NAME
    if path.resolve() == DEFAULT_MODEL.resolve():
        raise ParamError(f"--out {path}: that is the shipped model inside the package; train to another file "
                         f"(default {Path(workdir) / DEFAULT_OUT_NAME}), try it with --model, and copy it over "
                         f"the shipped one by hand to ship it")
    return path


def main(args: argparse.Namespace) -> int:
    args.out = output_path(args.out, args.workdir)
    if args.evaluate:
        return evaluate_models(args.evaluate, args.data, args.photometric)
    try:
        import torch
    except ImportError:
        raise SystemExit("hazviz train needs torch: pip install 'hazviz[train]'") from None

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    args.workdir.mkdir(parents=True, exist_ok=True)
    t_load = time.time()
    train = CanonicalSet(args.data, "train")
    val = CanonicalSet(args.data, "val")
    if not len(train):
        raise FileNotFoundError(f"{args.data}: no YOLO training crops (expected {args.data}/images/train/*.jpg "
                                f"with labels/train/*.txt; write them with hazviz synth --protocol canonical)")
    n_boxes = sum(len(b) for b in train.boxes)
    print(f"data {args.data}: {len(train)} train images ({n_boxes} signs), {len(val)} val images, "
          f"loaded in {time.time() - t_load:.0f} s", flush=True)

    model = build_model(decode=False).to(memory_format=torch.channels_last)  # oneDNN trains faster this way
    n_params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    elapsed0, step, best = 0.0, 0, -1.0
    history: list[dict[str, Any]] = []
    frozen_bn = args.init_onnx is not None
    if args.init_onnx is not None:
        load_onnx_weights(model, args.init_onnx)
        print(f"fine-tuning from {args.init_onnx}", flush=True)
    if args.resume:
        ck = torch.load(args.resume, map_location="cpu")
        frozen_bn = ck.get("frozen_bn", False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        elapsed0, step, best, history = ck["elapsed_s"], ck["step"], ck["best"], ck["history"]
    print(f"model: {n_params / 1e6:.3f} M parameters, {args.minutes:.0f} min budget, torch threads {args.threads}", flush=True)

    budget = args.minutes * 60
    start = time.time() - elapsed0
    next_export = elapsed0 + args.export_every * 60
    meta = {"names": repr({cid - 1: name for cid, (name, _) in CATEGORIES.items()}), "imgsz": f"[{INPUT}, {INPUT}]",
            "stride": str(STRIDE), "layout": "xyxy_score_class", "task": "detect",
            "description": "hazviz canonical-view CenterNet (trained on fronto-parallel synthetic crops only)",
            "license": "MIT", "author": "hazviz"}
    losses = []
    epoch = 0
    while True:
        if epoch:
            added = train.refresh()  # the export may still be writing crops
            if added:
                print(f"epoch {epoch}: {added} new training crops, {len(train)} in all", flush=True)
        order = rng.permutation(len(train))
        for b0 in range(0, len(order) - args.batch + 1, args.batch):
            elapsed = time.time() - start
            frac = min(elapsed / budget, 1.0)
            warm = min(1.0, (step + 1) / 30)
            for g in opt.param_groups:
                g["lr"] = args.lr * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
            imgs, heats, regs, weights = [], [], [], []
            for i in order[b0:b0 + args.batch]:
                img, boxes = augment(train.images[i], train.boxes[i], rng, size=args.crop, smear_max=args.smear_max,
                                     photometric=args.photometric)
                heat, reg, weight = make_targets(boxes, size=args.crop)
                imgs.append(img)
                heats.append(heat)
                regs.append(reg)
                weights.append(weight)
            x = torch.from_numpy(np.stack(imgs).transpose(0, 3, 1, 2).astype(np.float32) / 255)
            x = x.contiguous(memory_format=torch.channels_last)
            heat_t, reg_t, w_t = (torch.from_numpy(np.stack(a)) for a in (heats, regs, weights))
            model.train()
            if frozen_bn:
                freeze_batchnorm(model)
            heat_p, reg_p = model(x)
            l_heat = focal_loss(heat_p, heat_t)
            l_box = (torch.nn.functional.smooth_l1_loss(reg_p, reg_t, reduction="none", beta=0.1).sum(1) * w_t).sum() \
                / w_t.sum().clamp(min=1)
            loss = l_heat + 2.0 * l_box
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            step += 1
            losses.append((l_heat.item(), l_box.item()))
            if step % 25 == 0:
                lh, lb = np.mean(losses, 0)
                losses = []
                print(f"step {step} epoch {epoch} {elapsed / 60:.1f} min lr {opt.param_groups[0]['lr']:.2e} "
                      f"heat {lh:.3f} box {lb:.3f}", flush=True)
            done = elapsed >= budget
            if elapsed >= next_export or done:
                next_export += args.export_every * 60
                best = checkpoint_and_export(model, opt, args, val, meta, elapsed, step, best, history, n_params,
                                             frozen_bn)
            if done:
                print(f"done: {step} steps, {elapsed / 60:.1f} min, best val mAP50 {best:.4f} -> {args.out}", flush=True)
                return 0
        epoch += 1


def checkpoint_and_export(model, opt, args, val: CanonicalSet, meta: dict[str, str], elapsed: float, step: int,
                          best: float, history: list[dict[str, Any]], n_params: int, frozen_bn: bool = False) -> float:
    """Save a checkpoint, export ONNX, validate it; keep it at ``args.out`` when it is the best so far."""
    import torch

    if val.refresh():
        print(f"{len(val)} validation crops", flush=True)
    latest = args.workdir / "latest.onnx"
    try:
        diffs = export_onnx(build_decoding_copy(model), latest, meta, check_image=val.images[0] if len(val) else None)
    except AssertionError as exc:  # keep training; this export is not shipped
        print(f"export at {elapsed / 60:.1f} min failed its onnxruntime check: {exc}", flush=True)
        return best
    t0 = time.time()
    map50, per_class = validate_onnx(latest, val) if len(val) else (0.0, {})
    record = {"step": step, "minutes": round(elapsed / 60, 2), "val_map50": round(map50, 4),
              "per_class_ap50": {CATEGORIES[c][0]: round(v, 4) for c, v in per_class.items()},
              "ort_vs_torch": diffs, "val_seconds": round(time.time() - t0, 1), "params": n_params}
    history.append(record)
    if map50 > best:
        best = map50
        write_bytes(args.out, latest.read_bytes())
        record["shipped"] = True
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "elapsed_s": elapsed, "step": step,
                "best": best, "history": history, "frozen_bn": frozen_bn}, args.workdir / "checkpoint.pt")
    from hazviz.eval.provenance import provenance

    doc = {**provenance(None, args.out if args.out.is_file() else None), "data": str(args.data),
           "arguments": {k: str(v) for k, v in vars(args).items() if k not in ("command",)}, "history": history}
    write_text(args.workdir / "history.json", json.dumps(doc, indent=1) + "\n")
    print(f"export at {elapsed / 60:.1f} min: val mAP50 {map50:.4f} (best {best:.4f}); ort-torch {diffs}; "
          f"per class {record['per_class_ap50']}", flush=True)
    return best


def build_decoding_copy(model):
    """A copy of the training model with in-graph decoding on, in eval mode."""
    copy = build_model(decode=True)
    copy.load_state_dict(model.state_dict())
    return copy.eval()
