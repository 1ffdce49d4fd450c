"""The shipped models (the float default and its int8 quantisation) through the
full pipeline on the bundled sample's fronto-parallel frames, tiled and dense."""

from __future__ import annotations

import pytest

from hazviz.data.frame import CATEGORIES
from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.detect.boxes import match_to_ground_truth
from hazviz.detect.loading import load_detector_for
from hazviz.detect.onnx import DEFAULT_MODEL, FLOAT_MODEL, INT8_MODEL
from hazviz.params import DetectorParams, Params
from hazviz.pipeline import Pipeline


SHIPPED = pytest.mark.parametrize("model", [INT8_MODEL, FLOAT_MODEL], ids=["int8", "float"])


def test_the_default_is_the_float_model():
    assert DEFAULT_MODEL == FLOAT_MODEL and load_detector_for(DetectorParams()).path == FLOAT_MODEL


@SHIPPED
def test_shipped_model_loads_with_hazmat_classes(model):
    det = load_detector_for(DetectorParams(model=str(model)))
    assert det.path == model and det.layout == "xyxy_score_class" and det.dynamic
    assert det.class_names == {cid: name for cid, (name, _) in CATEGORIES.items()}
    assert model.stat().st_size <= 15 * 2**20


@pytest.mark.slow
@SHIPPED
@pytest.mark.parametrize("dense", [True, False], ids=["dense", "tiles"])
def test_shipped_model_finds_the_signs_of_the_sample_fronto_parallel_frames(model, dense):
    if not (SAMPLE_DIR / "annotations.json").exists():
        pytest.skip(f"no bundled sample at {SAMPLE_DIR}")
    ds = Dataset(SAMPLE_DIR)
    frames = [i for i in range(len(ds)) if ds.image_meta(i).get("angle_deg") == 0]
    assert frames, "the sample has no 0 degree frames"
    # at the detection threshold this check was set for; the display default (F1-tuned) is stricter
    pipe = Pipeline(Params().update({"detector.model": str(model), "tiles.dense": dense, "detector.confidence": 0.3}),
                    detector=load_detector_for)
    total = found = 0
    for i in frames:
        frame = ds[i]
        result = pipe.run(frame)
        total += len(frame.gt_boxes)
        dets = result.detections
        found += int(match_to_ground_truth(dets.boxes, dets.scores, dets.classes, frame.gt_boxes,
                                           frame.gt_classes).gt_matched.sum())
    assert total > 0
    assert found / total >= 0.9, f"found {found} of {total} signs at IoU >= 0.5 with the right class"
