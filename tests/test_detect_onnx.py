"""The onnxruntime detector on tiny ONNX models built here with known outputs."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from hazviz.data.frame import CATEGORIES
from hazviz.detect import boxes as box_maths
from hazviz.detect.boxes import nms
from hazviz.detect.loading import load_detector_for
from hazviz.params import DetectorParams
from hazviz.detect.yolo import map_names_to_categories, parse_names
from hazviz.errors import ModelError

# Three predictions in 640² input pixels: (cx, cy, w, h, class index, score).
PREDICTIONS = [
    (200.0, 300.0, 80.0, 120.0, 1, 0.9),   # flammable
    (202.0, 301.0, 80.0, 118.0, 1, 0.8),   # its duplicate: the NMS removes it
    (500.0, 320.0, 60.0, 60.0, 9, 0.7),    # poison
    (400.0, 400.0, 50.0, 50.0, 4, 0.1),    # below the confidence threshold
]
# A 1280x720 image letterboxes into 640² at scale 0.5 with 140 px of padding at the top.
EXPECTED = {  # category id -> box in image pixels
    2: [(200 - 40) * 2, (300 - 60 - 140) * 2, (200 + 40) * 2, (300 + 60 - 140) * 2],
    10: [(500 - 30) * 2, (320 - 30 - 140) * 2, (500 + 30) * 2, (320 + 30 - 140) * 2],
}


def v8_output(nc=13, n=32):
    return scenes.v8_output(PREDICTIONS, nc, n, background=0.01)


def v5_output(nc=13, n=32):
    return scenes.v5_output(PREDICTIONS, nc, n, split_score=True)


def check_expected(det):
    assert sorted(det.classes.tolist()) == [2, 10]
    for cid, box in EXPECTED.items():
        got = det.boxes[det.classes == cid]
        assert len(got) == 1
        np.testing.assert_allclose(got[0], box, atol=1e-3)
    assert det.scores.tolist() == pytest.approx([0.9, 0.7], abs=1e-6)
    # quads are the boxes' corners, TL TR BR BL
    np.testing.assert_allclose(det.quads[:, 0], det.boxes[:, :2])
    np.testing.assert_allclose(det.quads[:, 2], det.boxes[:, 2:])


@pytest.mark.parametrize("make_output,layout", [(v8_output, "yolov8"), (v5_output, "yolov5")])
def test_ultralytics_layouts_decode_to_image_boxes(constant_model, tmp_path, make_output, layout):
    path = constant_model(tmp_path / f"{layout}.onnx", make_output())
    det = load_detector_for(DetectorParams(model=str(path)))
    assert det.layout == layout
    assert det.input_size == (640, 640) and not det.dynamic
    assert det.class_names[1] == "explosive" and det.class_names[13] == "corrosive"
    image = np.zeros((720, 1280, 3), np.uint8)
    results = det.detect([image, image], confidence=0.3, nms_iou=0.5)
    assert len(results) == 2
    for r in results:
        check_expected(r)


def test_end_to_end_layout_with_dynamic_input(constant_model, tmp_path):
    out = np.zeros((1, 5, 6), np.float32)
    out[0, 0] = (10, 20, 50, 80, 0.95, 12)   # corrosive, in input pixels
    out[0, 1] = (11, 21, 50, 80, 0.5, 12)    # duplicate
    out[0, 2] = (100, 100, 150, 150, 0.6, 0)  # explosive
    path = constant_model(tmp_path / "e2e.onnx", out, input_shape=(1, 3, "height", "width"),
                          extra_meta={"layout": "xyxy_score_class", "imgsz": "[320, 320]", "stride": "8"})
    det = load_detector_for(DetectorParams(model=str(path)))
    assert det.layout == "xyxy_score_class" and det.dynamic and det.input_size == (320, 320)
    # a 320x200 image runs at its own scale, padded to 320x200 (a multiple of 8): boxes are unchanged
    r = det.detect([np.zeros((200, 320, 3), np.uint8)], confidence=0.3, nms_iou=0.5)[0]
    assert r.classes.tolist() == [13, 1]
    np.testing.assert_allclose(r.boxes[0], (10, 20, 50, 80))
    # an odd-sized image is padded centred: 196 -> 200 shifts y by 2
    r = det.detect([np.zeros((196, 320, 3), np.uint8)], confidence=0.3, nms_iou=0.5)[0]
    np.testing.assert_allclose(r.boxes[0], (10, 18, 50, 78))


def test_names_map_to_category_ids_by_name():
    assert parse_names("{0: 'poison', 1: 'explosive'}") == ["poison", "explosive"]
    hazmat = {cid: name for cid, (name, _) in CATEGORIES.items()}
    assert map_names_to_categories(["poison", "Explosive", "non_flammable gas"], hazmat).tolist() == [10, 1, 3]
    with pytest.raises(ValueError, match="'person' match no dataset category"):
        map_names_to_categories(["person", "poison"], hazmat)


def test_class_names_from_metadata_reorder_classes(constant_model, tmp_path):
    out = np.zeros((1, 6, 8), np.float32)
    out[0, :4, 0] = (100, 100, 50, 50)
    out[0, 4 + 1, 0] = 0.9  # class index 1 = 'explosive' -> category 1
    path = constant_model(tmp_path / "two.onnx", out, names={0: "poison", 1: "explosive"})
    det = load_detector_for(DetectorParams(model=str(path)))
    assert det.class_names == {10: "poison", 1: "explosive"}
    r = det.detect([np.zeros((640, 640, 3), np.uint8)], 0.3, 0.5)[0]
    assert r.classes.tolist() == [1]


def test_missing_model_names_the_file(tmp_path):
    with pytest.raises(ModelError, match=r"nothere\.onnx.*no such file"):
        load_detector_for(DetectorParams(model=str(tmp_path / "nothere.onnx")))


def test_unreadable_model_names_the_file(tmp_path):
    path = tmp_path / "garbage.onnx"
    path.write_bytes(b"not a model")
    with pytest.raises(ModelError, match=r"garbage\.onnx"):
        load_detector_for(DetectorParams(model=str(path)))


@pytest.mark.parametrize("shape,message", [
    ((1, 17, 8, 8), r"output shape.*\[B, K, 6\].*\[B, N, 5\+nc\].*\[B, 4\+nc, N\]"),
    ((1, 9, 40), r"13 class names but 5 classes in its yolov8 output \[1, 9, 40\]"),
    ((1, 40, 9), r"13 class names but 4 classes in its yolov5 output \[1, 40, 9\]"),
])
def test_wrong_output_shape_names_file_and_what_was_expected(constant_model, tmp_path, shape, message):
    path = constant_model(tmp_path / "wrong.onnx", np.zeros(shape, np.float32))
    with pytest.raises(ModelError, match=r"wrong\.onnx.*" + message):
        load_detector_for(DetectorParams(model=str(path)))


def test_wrong_input_shape_names_the_file(constant_model, tmp_path):
    path = constant_model(tmp_path / "gray.onnx", v8_output(), input_shape=(1, 1, 640, 640))
    with pytest.raises(ModelError, match=r"gray\.onnx.*\[B, 3, H, W\]"):
        load_detector_for(DetectorParams(model=str(path)))


def test_nms_is_class_aware_and_greedy():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [0, 0, 10, 10], [20, 20, 30, 30], [2, 0, 12, 10]], float)
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.95])
    classes = np.array([1, 1, 2, 1, 1])
    keep = nms(boxes, scores, classes, 0.5)
    # box 4 (best) suppresses 0 and 1 of its class; box 2 has another class; box 3 overlaps nothing
    assert keep.tolist() == [4, 2, 3]


def _reference_nms(boxes, scores, classes, iou_threshold, order=None, containment=None):
    """Greedy NMS one pair at a time, in plain Python."""
    order = list(np.argsort(-scores, kind="stable")) if order is None else list(order)
    kept = []
    for i in order:
        x0, y0, x1, y1 = boxes[i]
        area = max(x1 - x0, 0) * max(y1 - y0, 0)
        for k in kept:
            if classes[k] != classes[i]:
                continue
            a0, b0, a1, b1 = boxes[k]
            inter = max(min(x1, a1) - max(x0, a0), 0) * max(min(y1, b1) - max(y0, b0), 0)
            other = max(a1 - a0, 0) * max(b1 - b0, 0)
            overlap = inter / max(area + other - inter, 1e-9)
            if containment is not None and containment[i]:
                overlap = max(overlap, inter / max(area, 1e-9))
            if overlap > iou_threshold:
                break
        else:
            kept.append(i)
    return kept


@pytest.mark.parametrize("one_matrix", [512, 0], ids=["one-matrix", "class-by-class"])
def test_nms_matches_greedy_one_pair_at_a_time(one_matrix, monkeypatch):
    monkeypatch.setattr(box_maths, "ONE_MATRIX_NMS", one_matrix)
    rng = np.random.default_rng(4)
    for trial in range(60):
        n = int(rng.integers(1, 90))
        xy = rng.integers(0, 120, (n, 2))
        boxes = np.concatenate([xy, xy + rng.integers(8, 50, (n, 2))], 1).astype(np.float32)
        scores = rng.uniform(0, 1, n).astype(np.float32)
        classes = rng.integers(0, 3, n)
        order = rng.permutation(n) if trial % 2 else None
        containment = rng.uniform(size=n) < 0.3 if trial % 3 else None
        got = nms(boxes, scores, classes, 0.4, order=order, containment=containment)
        assert got.tolist() == _reference_nms(boxes, scores, classes, 0.4, order, containment), trial
    # a chain: 0 suppresses 1, so 1 (dead) does not suppress 2
    chain = np.array([[0, 0, 10, 10], [4, 0, 14, 10], [8, 0, 18, 10]], np.float32)
    assert nms(chain, np.array([0.9, 0.8, 0.7]), [1, 1, 1], 0.4).tolist() == [0, 2]


def test_nms_containment_suppresses_a_part_inside_a_kept_box():
    boxes = np.array([[0, 0, 100, 100], [50, 0, 100, 100]], float)  # IoU 0.5, the second lies inside
    scores = np.array([0.5, 0.9])
    order = np.array([0, 1])
    assert nms(boxes, scores, [1, 1], 0.6, order=order).tolist() == [0, 1]
    assert nms(boxes, scores, [1, 1], 0.6, order=order, containment=np.array([False, True])).tolist() == [0]
