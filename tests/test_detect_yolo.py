"""Bring-your-own YOLO: ONNX graphs in every output layout users export, built here and run by onnxruntime."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

import scenes
from hazviz.data.frame import CLASS_NAMES
from hazviz.detect import yolo
from hazviz.detect.loading import fit_tiles, load_detector_for
from hazviz.errors import ModelError
from hazviz.params import DetectorParams, Params
from hazviz.pipeline import Pipeline

HAZMAT = [CLASS_NAMES[i] for i in range(1, 14)]
ULTRALYTICS_NMS_META = {  # what Ultralytics 8.3 writes for model.export(format="onnx", nms=True)
    "author": "Ultralytics", "task": "detect", "stride": "32", "batch": "1", "imgsz": "[640, 640]",
    "end2end": "False", "args": "{'batch': 1, 'half': False, 'dynamic': False, 'simplify': True, 'nms': True}",
}


def save_model(path, nodes, inputs, output_shape, initializers=(), meta: dict | None = None):
    graph = helper.make_graph(nodes, "detector", inputs,
                              [helper.make_tensor_value_info("output0", TensorProto.FLOAT, output_shape)],
                              list(initializers))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    for k, v in (meta or {}).items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


@pytest.fixture
def model_file(constant_model):
    """``model_file(path, output, input_shape=..., meta=...)``: conftest's constant-output model with
    exactly ``meta`` as its metadata names (none when ``meta`` has no ``names``)."""
    def make(path, output: np.ndarray, input_shape=(1, 3, 640, 640), meta: dict | None = None):
        meta = dict(meta or {})
        names = ast.literal_eval(meta.pop("names")) if "names" in meta else {}
        return constant_model(path, output, input_shape, names=names, extra_meta=meta)

    return make


def names_meta(names) -> dict:
    return {"names": repr(dict(enumerate(names)))}


def e2e_output(rows, k=300):
    """[1, K, 6] with ``rows`` of (x0, y0, x1, y1, score, class) first, zero padding after (as Ultralytics pads)."""
    out = np.zeros((1, k, 6), np.float32)
    if rows:
        out[0, :len(rows)] = rows
    return out


# A 1280x720 image letterboxes into 640² at scale 0.5 with 140 px of padding at the top.
def to_image(box):
    x0, y0, x1, y1 = box
    return [x0 * 2, (y0 - 140) * 2, x1 * 2, (y1 - 140) * 2]


WIDE = np.zeros((720, 1280, 3), np.uint8)


@pytest.mark.parametrize("meta", [
    {**ULTRALYTICS_NMS_META, **names_meta(HAZMAT)},                  # YOLOv8/v11 export(nms=True)
    {"end2end": "True", "imgsz": "[640, 640]", **names_meta(HAZMAT)},  # YOLOv10 / YOLO26 end-to-end head
    names_meta(HAZMAT),                                                # names only: told by the shape
], ids=["nms-true", "end2end-head", "names-only"])
def test_ultralytics_end_to_end_export_is_read(model_file, tmp_path, meta):
    rows = [(100, 200, 180, 320, 0.9, 1), (300, 250, 360, 310, 0.6, 9), (10, 150, 20, 160, 0.1, 4)]
    det = load_detector_for(DetectorParams(model=str(model_file(tmp_path / "e2e.onnx", e2e_output(rows), meta=meta))))
    assert det.layout == yolo.LAYOUT_E2E and det.fixed_input == (640, 640)
    assert det.class_names[2] == "flammable" and len(det.class_names) == 13
    r = det.detect([WIDE], confidence=0.3, nms_iou=0.5)[0]
    assert r.classes.tolist() == [2, 10]
    np.testing.assert_allclose(r.boxes[0], to_image(rows[0][:4]), atol=1e-3)
    np.testing.assert_allclose(r.boxes[1], to_image(rows[1][:4]), atol=1e-3)


def raw_rows():
    """(cx, cy, w, h, class index, score) of three boxes in 640² input pixels."""
    return [(140, 260, 80, 120, 1, 0.9), (330, 280, 60, 60, 9, 0.7), (400, 400, 50, 50, 4, 0.1)]


def v8_output(nc, n):
    return scenes.v8_output(raw_rows(), nc, n)


def v5_output(nc, n):
    return scenes.v5_output(raw_rows(), nc, n)


@pytest.mark.parametrize("make,nc,n,layout", [
    (v8_output, 13, 8400, yolo.LAYOUT_V8),    # v8/v11 raw head at 640
    (v8_output, 2, 8400, yolo.LAYOUT_V8),     # [1, 6, 8400]: 6 columns, yet not end-to-end
    (v5_output, 13, 25200, yolo.LAYOUT_V5),   # v5 raw head at 640
    (v5_output, 1, 25200, yolo.LAYOUT_V5),    # [1, 25200, 6]: the anchor count tells it from [1, 300, 6]
    (v5_output, 13, 6000, yolo.LAYOUT_V5),    # YOLOv3-tiny: two scales, strides 16 and 32
], ids=["v8", "v8-nc2", "v5", "v5-nc1", "v3-tiny"])
@pytest.mark.parametrize("with_names", [True, False], ids=["names", "no-names"])
def test_raw_heads_are_told_apart_and_decoded(model_file, tmp_path, make, nc, n, layout, with_names, caplog):
    names = HAZMAT[:nc] if nc < 13 else HAZMAT
    path = model_file(tmp_path / "raw.onnx", make(nc, n), meta=names_meta(names) if with_names else {})
    with caplog.at_level(logging.WARNING):
        det = load_detector_for(DetectorParams(model=str(path)))
    assert det.layout == layout
    assert ("no class names" in caplog.text) is not with_names
    r = det.detect([WIDE], confidence=0.3, nms_iou=0.5)[0]
    rows = [row for row in raw_rows() if row[5] >= 0.3]
    assert sorted(r.classes.tolist()) == sorted(row[4] % nc + 1 for row in rows)
    first = rows[0]
    np.testing.assert_allclose(r.boxes[0], to_image((first[0] - first[2] / 2, first[1] - first[3] / 2,
                                                     first[0] + first[2] / 2, first[1] + first[3] / 2)), atol=1e-3)


def dynamic_v8_model(path, nc, box, class_index, score):
    """A real dynamic-input raw head: one anchor per 32 px cell, each predicting ``box`` (cx, cy, w, h)."""
    bias = np.zeros(4 + nc, np.float32)
    bias[:4] = box
    bias[4 + class_index] = score
    nodes = [helper.make_node("AveragePool", ["images"], ["pooled"], kernel_shape=[32, 32], strides=[32, 32]),
             helper.make_node("Conv", ["pooled", "w", "b"], ["head"], kernel_shape=[1, 1]),
             helper.make_node("Reshape", ["head", "shape"], ["output0"])]
    inits = [numpy_helper.from_array(np.zeros((4 + nc, 3, 1, 1), np.float32), "w"),
             numpy_helper.from_array(bias, "b"), numpy_helper.from_array(np.array([1, 4 + nc, -1], np.int64), "shape")]
    return save_model(path, nodes, [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, "height", "width"])],
                      [1, 4 + nc, "anchors"], inits, {"stride": "32", "imgsz": "[320, 320]", **names_meta(HAZMAT[:nc])})


def test_dynamic_input_raw_head_runs_each_image_at_its_own_size(tmp_path):
    det = load_detector_for(DetectorParams(model=str(dynamic_v8_model(tmp_path / "dyn.onnx", 3, (100, 80, 40, 40),
                                                                      2, 0.8))))
    assert det.dynamic and det.fixed_input is None and det.layout == yolo.LAYOUT_V8
    for h, w in ((192, 320), (320, 640)):  # different anchor counts; no resize, no padding
        r = det.detect([np.zeros((h, w, 3), np.uint8)], 0.3, 0.5)[0]
        assert r.classes.tolist() == [3]  # every anchor predicts the same box: the NMS leaves one
        np.testing.assert_allclose(r.boxes[0], (80, 60, 120, 100), atol=1e-4)
    assert fit_tiles(Params(), det) == (Params(), None)


@pytest.mark.parametrize("filename,text", [
    ("data.yaml", "path: ../datasets/hazmat\ntrain: images/train\nnames:\n  0: poison\n  1: Explosive\n  2: non_flammable gas\n"),
    ("data.yml", "nc: 3\nnames: ['poison', 'explosive', 'non-flammable-gas']\n"),
    ("obj.names", "poison\nexplosive\n\nnon-flammable gas\n"),
])
def test_names_file_supplies_names_and_maps_them_by_name(model_file, tmp_path, filename, text):
    (tmp_path / filename).write_text(text)
    assert [yolo.normalise_name(n) for n in yolo.read_names_file(tmp_path / filename)] == \
        ["poison", "explosive", "non-flammable-gas"]
    rows = [(10, 10, 50, 50, 0.9, 1), (100, 100, 150, 150, 0.8, 2)]
    path = model_file(tmp_path / "nometa.onnx", e2e_output(rows), input_shape=(1, 3, "h", "w"))
    det = load_detector_for(DetectorParams(model=str(path), names=str(tmp_path / filename)))
    assert {cid: yolo.normalise_name(n) for cid, n in det.class_names.items()} == \
        {10: "poison", 1: "explosive", 3: "non-flammable-gas"}
    r = det.detect([np.zeros((256, 256, 3), np.uint8)], 0.3, 0.5)[0]
    assert r.classes.tolist() == [1, 3]


def test_names_that_are_no_dataset_category_are_a_clear_error(model_file, tmp_path):
    path = model_file(tmp_path / "coco.onnx", v8_output(2, 8400), meta=names_meta(["person", "poison"]))
    with pytest.raises(ModelError, match=r"coco\.onnx.*'person' match no dataset category.*--names"):
        load_detector_for(DetectorParams(model=str(path)))
    # the same model with names that are categories, forced over its own: fine; a file with the
    # wrong count: named
    (tmp_path / "ok.txt").write_text("radioactive\npoison\n")
    ok = load_detector_for(DetectorParams(model=str(path), names=str(tmp_path / "ok.txt"), names_override=True))
    assert ok.class_names == {12: "radioactive", 10: "poison"}
    (tmp_path / "three.txt").write_text("radioactive\npoison\ncorrosive\n")
    with pytest.raises(ModelError, match=r"coco\.onnx: 3 class names but 2 classes in its yolov8 output"):
        load_detector_for(DetectorParams(model=str(path), names=str(tmp_path / "three.txt"), names_override=True))
    with pytest.raises(ModelError, match=r"names file .*missing\.yaml: cannot read"):
        load_detector_for(DetectorParams(model=str(path), names=str(tmp_path / "missing.yaml")))


def test_classes_map_to_a_datasets_own_category_ids(model_file, tmp_path):
    path = model_file(tmp_path / "m.onnx", e2e_output([(10, 10, 50, 50, 0.9, 0)]),
                          meta=names_meta(["poison", "explosive"]))
    det = load_detector_for(DetectorParams(model=str(path)), {7: "Explosive", 5: "poison"})
    assert det.class_names == {5: "poison", 7: "explosive"}
    # a hazmat class the dataset does not annotate gets an id of its own, above the dataset's
    assert load_detector_for(DetectorParams(model=str(path)), {5: "poison"}).class_names == {5: "poison", 6: "explosive"}
    other = model_file(tmp_path / "o.onnx", e2e_output([(10, 10, 50, 50, 0.9, 0)]), meta=names_meta(["poison", "car"]))
    with pytest.raises(ModelError, match=r"'car' match no dataset category \(poison\)"):
        load_detector_for(DetectorParams(model=str(other)), {5: "poison"})


def test_fixed_input_sets_the_tile_size_or_warns_once_per_pipeline(model_file, tmp_path, caplog):
    det = load_detector_for(DetectorParams(model=str(model_file(tmp_path / "fixed.onnx", e2e_output([]),
                                                                meta=names_meta(HAZMAT)))))
    fitted, fit = fit_tiles(Params(), det)
    assert fitted.tiles.tile_size == 640 and fit.fitted and (fit.requested, fit.tile_size) == (320, 640)
    chosen = Params().update({"tiles.tile_size": 416})
    kept, fit = fit_tiles(chosen, det)
    assert kept is chosen and not fit.fitted and "tiles.tile_size=640" in fit.message()
    specs = scenes.board_wall_floor(60, distance=1.5, side=0.5, camera_height=0.5)
    K = scenes.intrinsics(640, 360, f=460.0)
    rgb, depth, _ = scenes.render(specs, K, (640, 360), noise=0.0025, dropout=0.05)
    frame = scenes.frame(rgb, depth, K)

    def warnings() -> int:
        return sum(r.levelno == logging.WARNING and "fixed 640x640 input" in r.getMessage() for r in caplog.records)

    with caplog.at_level(logging.WARNING):
        pipe = Pipeline(chosen, detector=det)
        pipe.run(frame)
        pipe.run(frame)
        assert warnings() == 1  # once per pipeline and model, not per frame
        Pipeline(chosen, detector=det).run(frame)
        assert warnings() == 2  # the notice is the pipeline's own, not the process's
    # at the default size the pipeline runs its tiles at the model's input, and its result says so
    result = Pipeline(detector=det).run(frame)
    assert result.params.tiles.tile_size == 640 and result.tile_fit == fit_tiles(Params(), det)[1]
    assert len(result.tile_images) and all(img.shape[:2] == (640, 640) for img in result.tile_images)


@pytest.mark.parametrize("shape", [(1, 3, 5), (1, 17, 8, 8)])
def test_an_unknown_layout_names_what_was_found_and_what_is_read(model_file, tmp_path, shape):
    path = model_file(tmp_path / "odd.onnx", np.zeros(shape, np.float32), meta=names_meta(HAZMAT))
    with pytest.raises(ModelError, match=r"odd\.onnx: output shape \[" + ", ".join(map(str, shape)) +
                       r"\] matches none.*end-to-end \[B, K, 6\].*nms=True"):
        load_detector_for(DetectorParams(model=str(path)))


@pytest.mark.parametrize("layout", ["nms", "v8", "v5"])
def test_a_real_detector_in_each_ultralytics_layout_finds_what_the_shipped_one_finds(tmp_path, layout):
    """examples/export_like_ultralytics.py re-encodes the shipped model as a fixed-640 export without names."""
    import runpy
    import sys

    from hazviz.data.sources.folder import Dataset

    script = Path(__file__).resolve().parents[1] / "examples" / "export_like_ultralytics.py"
    argv, sys.argv = sys.argv, [str(script), str(tmp_path / "best.onnx"), "--layout", layout, "--no-names"]
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = argv
    frame = Dataset()[0]
    det = load_detector_for(DetectorParams(model=str(tmp_path / "best.onnx"), names=str(tmp_path / "data.yaml")))
    assert det.fixed_input == (640, 640) and det.layout == {"nms": yolo.LAYOUT_E2E, "v8": yolo.LAYOUT_V8,
                                                            "v5": yolo.LAYOUT_V5}[layout]
    ours = Pipeline(detector=det).run(frame)
    shipped = Pipeline(detector=load_detector_for(DetectorParams())).run(frame)
    assert ours.params.tiles.tile_size == 640
    assert len(shipped.detections) >= 1 and ours.detections.classes.tolist() == shipped.detections.classes.tolist()
    np.testing.assert_allclose(ours.detections.boxes, shipped.detections.boxes, atol=3.0)


@pytest.mark.parametrize("meta,floor", [
    (ULTRALYTICS_NMS_META, yolo.ULTRALYTICS_NMS_CONF),                                   # export(nms=True)
    ({**ULTRALYTICS_NMS_META, "args": "{'nms': True, 'conf': 0.1}"}, 0.1),                # with its own conf=
    ({"end2end": "True"}, None),                                                           # top-K head: every score
    ({"args": "{'nms': False}"}, None),
    ({"score_floor": "0.05"}, 0.05),                                                       # said by the model
    ({"args": "not a literal"}, None),
])
def test_the_models_own_score_floor_is_read_from_its_metadata(meta, floor):
    assert yolo.built_in_floor(meta) == floor
