"""The classifier network, its ONNX export (softmax in the graph, checked against torch) and its
validation through :class:`hazviz.detect.classify.CropClassifier`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hazviz.detect.classify import CropClassifier
from hazviz.training.classifier.batches import make_batch
from hazviz.training.classifier.labels import NAMES, SIZE, SKULLS
from hazviz.training.classifier.samples import CropSet
from hazviz.training.export import add_metadata, torch_export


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
    torch_export(net, tmp, ["probs"], {"images": {0: "batch"}, "probs": {0: "batch"}}, size=SIZE)
    add_metadata(tmp, meta)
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
