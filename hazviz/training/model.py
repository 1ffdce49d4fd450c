"""The canonical-view CenterNet: network, training targets, in-graph decoding and loss.

The model is small and fully convolutional: a plain conv backbone down to stride 32, a two-step
top-down path back to stride 8, and two heads at stride 8, a class heatmap (13 channels) and a
box regression ``(dx, dy, log w, log h)`` (4 channels). One scale suffices because rectification
fixes the sign's pixel size. The decoding (sigmoid, 3x3 max-pool peaks, top-K) gives ``[B, K, 6]``
rows ``x0, y0, x1, y1, score, class index`` in input pixels, with dynamic H and W (multiples of 8);
:func:`make_targets` is its inverse.
"""

from __future__ import annotations

import math

import numpy as np

from hazviz.data.frame import CATEGORIES

NUM_CLASSES = len(CATEGORIES)
STRIDE = 8
INPUT = 320
TOP_K = 100


def build_model(decode: bool = True, width: int = 48):
    """The CenterNet; ``decode`` adds the in-graph top-K decoding (for export and validation).

    About 0.5 M parameters and 0.28 GMAC per 320² image: two stride-2 convs bring the image to
    stride 4 cheaply (full-resolution layers dominate the cost on a CPU), then stride 8, 16 and 32
    stages, a top-down path back to stride 8 for the receptive field a 200 px sign needs, and a
    shared 3x3 head conv before the 1x1 heatmap and box outputs.
    """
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


def freeze_batchnorm(model) -> None:
    """Put the BatchNorms in eval mode (running statistics, still a learnt scale and shift): a
    fine-tune from folded weights has no batch statistics to continue from."""
    from torch import nn

    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()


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


def box_loss(pred, target, weight):
    """Smooth-L1 loss of the (B, 4, h, w) box regression against its targets, weighted per cell
    by the (B, h, w) ``weight`` of :func:`make_targets` and normalised by the weights' sum."""
    import torch

    return (torch.nn.functional.smooth_l1_loss(pred, target, reduction="none", beta=0.1).sum(1) * weight).sum() \
        / weight.sum().clamp(min=1)
