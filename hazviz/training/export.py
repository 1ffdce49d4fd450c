"""The trained model as an ONNX file: export with the decoding in the graph, checked against torch;
its weights read back for a fine-tune; its validation mAP50 through the detector hazviz runs."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hazviz.data.frame import CATEGORIES
from hazviz.errors import ModelError
from hazviz.params import DetectorParams
from hazviz.training.data import CanonicalSet
from hazviz.training.model import INPUT, STRIDE, build_model

# The metadata every exported model carries: what hazviz.detect.onnx reads its layout and names from.
METADATA: dict[str, str] = {
    "names": repr({cid - 1: name for cid, (name, _) in CATEGORIES.items()}), "imgsz": f"[{INPUT}, {INPUT}]",
    "stride": str(STRIDE), "layout": "xyxy_score_class", "task": "detect",
    "description": "hazviz canonical-view CenterNet (trained on fronto-parallel synthetic crops only)",
    "license": "MIT", "author": "hazviz"}
IMAGES_AXES = {0: "batch", 2: "height", 3: "width"}  # the exported input's dynamic axes


def export_onnx(model, path: Path, meta: dict[str, str], check_image: np.ndarray | None = None) -> dict[str, float]:
    """Export ``model`` (decode on) to ``path`` atomically and check onnxruntime against torch.

    The check runs at 320² and at 384x640 (dynamic H, W): heatmap-head logits and box-head
    outputs of a second, heads-only export must agree within 1e-4 (relative where |value| > 1);
    the decoded rows above 0.2
    (real detections) in score within 1e-4 and in box within 1e-3 px (exp of the size head
    amplifies float32 rounding).
    Raises AssertionError otherwise.
    """
    model = model.eval()
    path = Path(path)
    tmp = path.with_suffix(".tmp.onnx")
    torch_export(model, tmp, ["output0"], {"images": IMAGES_AXES, "output0": {0: "batch"}})
    add_metadata(tmp, meta)

    heads_path = path.with_suffix(".heads.tmp.onnx")
    model.decode = False
    try:
        torch_export(model, heads_path, ["heat", "box"], {"images": IMAGES_AXES})
        diffs = _differences(model, tmp, heads_path, check_image)
    finally:
        model.decode = True
        heads_path.unlink(missing_ok=True)
    assert diffs["heads"] <= 1e-4, f"onnxruntime differs from torch by {diffs['heads']:.2e} on the heads"
    assert diffs["scores"] <= 1e-4, f"onnxruntime scores differ from torch by {diffs['scores']:.2e}"
    assert diffs["boxes"] <= 1e-3, f"onnxruntime boxes differ from torch by {diffs['boxes']:.2e} px"
    os.replace(tmp, path)  # readers never see a half-written model
    return diffs


def torch_export(model, path: Path, output_names: list[str], dynamic_axes: dict[str, dict[int, str]],
                 size: int = INPUT) -> None:
    """``model`` to ONNX (opset 17, TorchScript exporter) with an ``images`` input traced at (1, 3, size, size)."""
    import torch

    dummy = torch.zeros(1, 3, size, size)
    with torch.no_grad():
        torch.onnx.export(model, (dummy,), str(path), input_names=["images"], output_names=output_names,
                          dynamic_axes=dynamic_axes, opset_version=17, dynamo=False)


def add_metadata(path: Path, meta: dict[str, str]) -> None:
    """Write ``meta`` into the ONNX file ``path`` as metadata properties (what hazviz's loaders read)."""
    import onnx

    proto = onnx.load(str(path))
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.save(proto, str(path))


def _differences(model, decoded_path: Path, heads_path: Path, check_image: np.ndarray | None) -> dict[str, float]:
    """The largest differences between onnxruntime and torch (``model``, decode off) on the heads,
    the decoded scores and the decoded boxes, at 320² and at 384x640."""
    import onnxruntime as ort
    import torch

    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(str(decoded_path), so, providers=["CPUExecutionProvider"])
    heads_sess = ort.InferenceSession(str(heads_path), so, providers=["CPUExecutionProvider"])
    diffs = {"heads": 0.0, "scores": 0.0, "boxes": 0.0}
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
        diffs["heads"] = max(diffs["heads"], _relative(t_heat, o_heat), _relative(t_box, o_box))
        scores, boxes = _detection_differences(t_out[0], o_out[0])
        diffs["scores"], diffs["boxes"] = max(diffs["scores"], scores), max(diffs["boxes"], boxes)
    return diffs


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    # relative to the magnitude beyond 1: a trained heatmap has logits of -15, whose float32
    # rounding alone differs by more than 1e-4 between two conv implementations
    return float((np.abs(a - b) / np.maximum(1.0, np.abs(a))).max())


def _detection_differences(ref: np.ndarray, out: np.ndarray) -> tuple[float, float]:
    """(score, box) differences of onnxruntime's (K, 6) decoded rows ``out`` from torch's ``ref``.

    Peaks with nearly equal scores may leave top-K in another order, and near-flat heatmap
    regions (an untrained model) give different peak sets: compare the sorted scores of real
    detections (> 0.2), and each onnxruntime box with the nearest torch box of its class.
    """
    n = int((ref[:, 4] > 0.2).sum())
    top_t, top_o = np.sort(ref[:, 4])[::-1][:n], np.sort(out[:, 4])[::-1][:n]
    scores = float(np.abs(top_t - top_o).max(initial=0))
    boxes = 0.0
    for row in out[out[:, 4] > 0.2]:
        same = ref[ref[:, 5] == row[5]]
        assert len(same), "classes differ"
        boxes = max(boxes, float(np.abs(same[:, :4] - row[:4]).max(1).min()))
    return scores, boxes


def build_decoding_copy(model):
    """A copy of the training model with in-graph decoding on, in eval mode."""
    copy = build_model(decode=True)
    copy.load_state_dict(model.state_dict())
    return copy.eval()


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
        raise ModelError(f"{path}: {len(folded) // 2} folded conv+BatchNorm layers, the model has {len(pairs)}")
    with torch.no_grad():
        for (conv, bn), w, b in zip(pairs, folded[0::2], folded[1::2]):
            if tuple(conv.weight.shape) != w.shape:
                raise ModelError(f"{path}: a folded conv of shape {w.shape} where the model has {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(np.array(w)))
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(np.array(b)))
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
        state = model.state_dict()
        for k, v in named.items():
            if k not in state or tuple(state[k].shape) != v.shape:
                raise ModelError(f"{path}: initializer {k} {v.shape} does not match the model")
            state[k].copy_(torch.from_numpy(np.array(v)))


def val_ground_truth(val: CanonicalSet) -> dict[str, Any]:
    """The validation crops' boxes as a COCO ground-truth dict (image ids 1..N)."""
    from hazviz.synth.writer import coco_categories

    images, anns = [], []
    for i, (img, gt) in enumerate(zip(val.images, val.boxes)):
        images.append({"id": i + 1, "width": img.shape[1], "height": img.shape[0], "file_name": val.paths[i].name})
        for c, x0, y0, x1, y1 in gt.tolist():
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": int(c),
                         "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0), "iscrowd": 0})
    return {"images": images, "annotations": anns, "categories": coco_categories()}


def validate_onnx(path: Path, val: CanonicalSet, confidence: float = 0.05) -> tuple[float, dict[int, float]]:
    """mAP50 (and AP50 per category) of the exported model on the validation crops, run by
    :class:`hazviz.detect.onnx.OnnxDetector` and scored by :mod:`hazviz.eval.coco` (faster-coco-eval)."""
    from hazviz.detect.loading import load_detector_for
    from hazviz.eval.coco import detections_to_results, evaluate, per_category_ap50

    det = load_detector_for(DetectorParams(model=str(path)))
    results = [r for i, d in enumerate(det.detect(val.images, confidence, 0.5)) for r in detections_to_results(i + 1, d)]
    gt = val_ground_truth(val)
    overall = evaluate(gt, results)["AP50"] or 0.0
    per_class = {cid: ap or 0.0 for cid, ap in per_category_ap50(gt, results, CATEGORIES).items()}
    return float(overall), per_class
