"""Training targets, the in-graph decoding and the ONNX export of the canonical CenterNet (needs torch)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hazviz.data.frame import CATEGORIES  # noqa: E402
from hazviz.detect.loading import load_detector_for  # noqa: E402
from hazviz.params import DetectorParams  # noqa: E402
from hazviz.training.data import CanonicalSet, augment  # noqa: E402
from hazviz.training.export import export_onnx, load_onnx_weights  # noqa: E402
from hazviz.training.model import INPUT, build_model, decode_topk, focal_loss, freeze_batchnorm, make_targets  # noqa: E402

BOXES = np.array([[4, 40, 60, 130, 150], [10, 200, 180, 300, 290], [7, 230, 30, 290, 90]], np.float32)


def perfect_outputs(boxes, size=INPUT):
    heat, reg, _ = make_targets(boxes, size)
    logits = np.log(np.clip(heat, 1e-6, 1 - 1e-6) / np.clip(1 - heat, 1e-6, 1))
    return torch.from_numpy(logits[None]), torch.from_numpy(reg[None])


def test_targets_decode_back_to_the_boxes():
    out = decode_topk(*perfect_outputs(BOXES))[0].numpy()
    found = out[out[:, 4] > 0.5]
    assert len(found) == len(BOXES)
    for cid, x0, y0, x1, y1 in BOXES:
        row = found[found[:, 5] == cid - 1]
        assert len(row) == 1
        np.testing.assert_allclose(row[0, :4], [x0, y0, x1, y1], atol=1e-3)


def test_augment_keeps_boxes_on_the_signs_and_never_flips():
    rng = np.random.default_rng(1)
    img = np.zeros((320, 320, 3), np.uint8)
    img[130:150, 40:60] = 255  # a bright block in the left half of the first box
    box = np.array([[1, 40, 130, 80, 150]], np.float32)
    for _ in range(20):
        out, boxes = augment(img, box, rng, size=256)
        assert out.shape == (256, 256, 3)
        if len(boxes):
            _, x0, y0, x1, y1 = boxes[0]
            xm = int((x0 + x1) / 2)
            inner = out[int(y0) + 2:int(y1) - 2]
            # the bright half stays left of the box centre: no horizontal flip (a dim, noisy,
            # faded draw of the photometric degradations still keeps most of the contrast)
            assert inner[:, int(x0) + 1:xm - 1].mean() > inner[:, xm + 1:int(x1) - 1].mean() + 25


def test_weights_recovered_from_an_export_compute_what_the_file_does(tmp_path):
    torch.manual_seed(1)
    trained = build_model(decode=True)
    with torch.no_grad():  # BatchNorm statistics that are not the identity, as after training
        for m in trained.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
    trained.eval()
    path = tmp_path / "m.onnx"
    export_onnx(trained, path, {"names": "{}"})
    copy = build_model(decode=False)
    load_onnx_weights(copy, path)
    copy.train()
    freeze_batchnorm(copy)  # fine-tuning mode: the folded statistics stay
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        trained.decode = False
        for a, b in zip(trained(x), copy(x)):
            np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="folded"):
        load_onnx_weights(build_model(decode=False, width=32), path)


def test_export_matches_torch_and_loads_in_the_detector(tmp_path):
    torch.manual_seed(0)
    model = build_model(decode=True).eval()
    meta = {"names": repr({c - 1: n for c, (n, _) in CATEGORIES.items()}), "imgsz": "[320, 320]",
            "stride": "8", "layout": "xyxy_score_class"}
    diffs = export_onnx(model, tmp_path / "m.onnx", meta)
    assert diffs["heads"] <= 1e-4
    det = load_detector_for(DetectorParams(model=str(tmp_path / "m.onnx")))
    assert det.layout == "xyxy_score_class" and det.dynamic and det.input_size == (320, 320) and det.stride == 8
    assert det.class_names[4] == "inhalation-hazard"
    # dynamic H, W: a 640x360 image runs at 640x360 (padded to 640x368), boxes in its pixels
    r = det.detect([np.zeros((360, 640, 3), np.uint8)], 0.0, 0.5)[0]
    assert len(r) > 0 and (r.boxes[:, 2] <= 640).all() and (r.boxes[:, 3] <= 360).all()


def test_training_smoke_learns_and_exports(tmp_path):
    """A short real ``hazviz train`` on a few crops: the loss on a fixed batch falls, and the
    command's ONNX export loads in the detector with its metadata (CI installs torch for this)."""
    import subprocess
    import sys
    from pathlib import Path

    from hazviz.synth.yolo import write_yolo

    data = tmp_path / "yolo"
    write_yolo(data, 12, 4, seed=0, workers=1)
    torch.manual_seed(0)
    train = CanonicalSet(data, "train")
    rng = np.random.default_rng(0)
    batch = [augment(train.images[i], train.boxes[i], rng, size=128) for i in range(4)]
    x = torch.from_numpy(np.stack([b[0] for b in batch]).transpose(0, 3, 1, 2).astype(np.float32) / 255)
    heat = torch.from_numpy(np.stack([make_targets(b[1], size=128)[0] for b in batch]))
    model = build_model(decode=False)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss = focal_loss(model(x)[0], heat)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses  # the whole backward path learns

    out = tmp_path / "m.onnx"
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.run([sys.executable, "-m", "hazviz.cli", "train", "--data", str(data), "--out", str(out),
                           "--minutes", "0.1", "--batch", "4", "--crop", "128", "--workdir", str(tmp_path / "work")],
                          cwd=root, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "val mAP50" in proc.stdout
    det = load_detector_for(DetectorParams(model=str(out)))
    assert det.layout == "xyxy_score_class" and det.class_names[1] == "explosive" and det.input_size == (320, 320)
    assert len(det.detect([np.zeros((320, 320, 3), np.uint8)], 0.0, 0.5)) == 1
