"""The shipped model through the full pipeline on the bundled sample's fronto-parallel frames."""

from __future__ import annotations

import numpy as np
import pytest

from hazviz.data.dataset import CATEGORIES, SAMPLE_DIR, Dataset
from hazviz.detect.onnx import DEFAULT_MODEL, box_iou, load_detector
from hazviz.params import Params
from hazviz.pipeline import Pipeline


def matched(gt_boxes, gt_classes, det, iou=0.5) -> int:
    """Ground-truth boxes found by a detection of the same class at IoU >= ``iou`` (one detection per box)."""
    if len(gt_boxes) == 0 or len(det) == 0:
        return 0
    overlap = box_iou(np.asarray(gt_boxes, np.float64), det.boxes.astype(np.float64))
    overlap[np.asarray(gt_classes)[:, None] != det.classes[None, :]] = 0
    found, used = 0, set()
    for g in np.argsort(-overlap.max(1)):
        for d in np.argsort(-overlap[g]):
            if overlap[g, d] < iou:
                break
            if d not in used:
                used.add(d)
                found += 1
                break
    return found


def test_shipped_model_loads_with_hazmat_classes():
    det = load_detector()
    assert det.path == DEFAULT_MODEL and det.layout == "xyxy_score_class" and det.dynamic
    assert det.class_names == {cid: name for cid, (name, _) in CATEGORIES.items()}
    assert DEFAULT_MODEL.stat().st_size <= 15 * 2**20


@pytest.mark.slow
def test_shipped_model_finds_the_signs_of_the_sample_fronto_parallel_frames():
    if not (SAMPLE_DIR / "annotations.json").exists():
        pytest.skip(f"no bundled sample at {SAMPLE_DIR}")
    ds = Dataset(SAMPLE_DIR)
    frames = [i for i in range(len(ds)) if ds.image_meta(i).get("angle_deg") == 0]
    assert frames, "the sample has no 0 degree frames"
    pipe = Pipeline(Params(), detector=load_detector)
    total = found = 0
    for i in frames:
        frame = ds[i]
        result = pipe.run(frame)
        total += len(frame.gt_boxes)
        found += matched(frame.gt_boxes, frame.gt_classes, result.detections)
    assert total > 0
    assert found / total >= 0.9, f"found {found} of {total} signs at IoU >= 0.5 with the right class"
