"""int8 quantisation: the shipped int8 model reproduces the float model's detections, and the
quantisation command reproduces the shipped file's recipe."""

from __future__ import annotations

import onnx
import pytest

from hazviz.detect.loading import load_detector_for
from hazviz.detect.onnx import FLOAT_MODEL, INT8_MODEL
from hazviz.params import DetectorParams
from hazviz.detect.quantize import (CHECK_SEED, SOURCE_KEY, agreement, canonical_crops, exact_arithmetic_detector,
                                    file_sha256, quantize)

# Measured on 100 fresh crops: every box either model scores >= 0.35 is found by the other (same
# class, IoU >= 0.5, score >= 0.25); score differences median 0.004, largest 0.046. The bounds
# leave room for a retrained float model.
MIN_AGREEMENT = 0.98
MAX_MEDIAN_SCORE_DIFF = 0.02
MAX_SCORE_DIFF = 0.1
# The int8 kernels against the exact integer arithmetic: only float rounding apart (largest score
# difference 0.007 on 100 crops); kernels that saturate (int8 weights on a CPU without VNNI) miss
# 5 % of the boxes and move scores by 0.18.
MAX_KERNEL_SCORE_DIFF = 0.02


@pytest.fixture(scope="module")
def crops():
    return canonical_crops(24, CHECK_SEED)


def _metadata(path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def test_the_int8_model_was_made_from_the_shipped_float_model():
    source = _metadata(INT8_MODEL).get(SOURCE_KEY)
    assert source == file_sha256(FLOAT_MODEL), (
        f"{INT8_MODEL.name} is not the quantisation of the current {FLOAT_MODEL.name}; re-run "
        f"python -m hazviz.detect.quantize {FLOAT_MODEL} {INT8_MODEL}")


def test_int8_detections_agree_with_float_on_canonical_crops(crops):
    a = agreement(load_detector_for(DetectorParams(model=str(FLOAT_MODEL))),
                  load_detector_for(DetectorParams(model=str(INT8_MODEL))), crops)
    assert a["boxes"] >= 30  # the crops hold signs: the comparison is not vacuous
    assert a["recall"] >= MIN_AGREEMENT and a["precision"] >= MIN_AGREEMENT, a
    assert a["score_diff_median"] <= MAX_MEDIAN_SCORE_DIFF and a["score_diff_max"] <= MAX_SCORE_DIFF, a


def test_this_cpus_int8_kernels_compute_the_exact_integer_arithmetic(crops):
    """The same detections on every CPU: the fused kernels match the unfused QDQ graph."""
    a = agreement(exact_arithmetic_detector(INT8_MODEL), load_detector_for(DetectorParams(model=str(INT8_MODEL))),
                  crops)
    assert a["boxes"] >= 30 and a["recall"] == 1.0 and a["precision"] == 1.0, a
    assert a["score_diff_max"] <= MAX_KERNEL_SCORE_DIFF, a


def test_agreement_sees_a_different_model(crops):
    """The check can fail: a model's detections against the same crops shifted by half a sign disagree."""
    import numpy as np

    float_det = load_detector_for(DetectorParams(model=str(FLOAT_MODEL)))

    class Shifted:
        def detect(self, images, confidence, nms_iou):
            out = float_det.detect(images, confidence, nms_iou)
            from hazviz.detect.boxes import plain_detections

            return [plain_detections(d.boxes + np.float32(60), d.scores, d.classes) for d in out]

    a = agreement(float_det, Shifted(), crops)
    assert a["recall"] < 0.5


@pytest.mark.slow
def test_quantize_writes_a_loadable_int8_model_that_names_its_source(tmp_path, crops):
    out = quantize(FLOAT_MODEL, tmp_path / "q.onnx", crops=8)
    meta = _metadata(out)
    assert meta[SOURCE_KEY] == file_sha256(FLOAT_MODEL)
    assert meta["names"] == _metadata(FLOAT_MODEL)["names"] and "int8" in meta["description"]
    graph_ops = {n.op_type for n in onnx.load(str(out)).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= graph_ops
    det = load_detector_for(DetectorParams(model=str(out)))
    assert det.class_names == load_detector_for(DetectorParams(model=str(FLOAT_MODEL))).class_names
    # 8 calibration crops give coarser ranges than the shipped 200: a looser bound
    assert agreement(load_detector_for(DetectorParams(model=str(FLOAT_MODEL))), det, crops[:8])["recall"] >= 0.8
    assert out.parent == tmp_path and sorted(p.name for p in tmp_path.iterdir()) == ["q.onnx"]
