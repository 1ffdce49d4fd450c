"""Dense inference through the pipeline: the same signs and boxes as the tiles, from fewer pixels."""

from __future__ import annotations

import numpy as np
import pytest

from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.detect.boxes import box_iou, match_to_ground_truth
from hazviz.detect.loading import load_detector_for
from hazviz.geometry.dense import pixels
from hazviz.params import DetectorParams, Params
from hazviz.frame_runs import run_overlapped
from hazviz.pipeline import Pipeline

CONFIDENT = 0.7  # boxes both modes are sure of; below it the tiles add low-score duplicates at tile edges


def _matched(a, b, iou: float = 0.7) -> int:
    """Boxes of ``a`` with a box of ``b`` of the same class at IoU >= ``iou``."""
    if not len(a) or not len(b):
        return 0
    overlap = box_iou(a.boxes, b.boxes) * (a.classes[:, None] == b.classes[None, :])
    return int((overlap.max(1) >= iou).sum())


@pytest.fixture(scope="module")
def runs():
    if not (SAMPLE_DIR / "annotations.json").exists():
        pytest.skip(f"no bundled sample at {SAMPLE_DIR}")
    ds = Dataset(SAMPLE_DIR)
    det = load_detector_for(DetectorParams())
    # both at the detection threshold these comparisons were set for (the display default is stricter),
    # on the same tiles: the pixel budget counts a tile's pixels once per tile without dense regions
    base = Params().update({"detector.baseline": False, "detector.confidence": 0.3, "tiles.max_pixels": 0})
    tiled = Pipeline(base.update({"tiles.dense": False}), detector=det)
    dense = Pipeline(base, detector=det)
    return [(ds[i], tiled.run(ds[i]), dense.run(ds[i])) for i in range(0, len(ds), 2)]


@pytest.mark.slow
def test_dense_and_tiled_give_matching_boxes(runs):
    counts = np.zeros(4, np.int64)  # tiled matched, tiled, dense matched, dense
    found = np.zeros(2, np.int64)
    gt = 0
    for frame, tiled, dense in runs:
        assert dense.regions is not None and tiled.regions is None
        assert pixels(dense.regions) < pixels(tiled.tiles)
        a, b = tiled.detections, dense.detections
        a, b = a.select(a.scores >= CONFIDENT), b.select(b.scores >= CONFIDENT)
        counts += [_matched(a, b), len(a), _matched(b, a), len(b)]
        for k, r in enumerate((tiled, dense)):
            d = r.detections
            found[k] += int(match_to_ground_truth(d.boxes, d.scores, d.classes, frame.gt_boxes,
                                                  frame.gt_classes).gt_matched.sum())
        gt += len(frame.gt_boxes)
    assert counts[1] >= 30 and counts[3] >= 30
    assert counts[0] >= 0.9 * counts[1], f"{counts[0]} of {counts[1]} confident tiled boxes found by dense"
    assert counts[2] >= 0.9 * counts[3], f"{counts[2]} of {counts[3]} confident dense boxes found by the tiles"
    assert abs(int(found[0]) - int(found[1])) <= 0.02 * gt and found[1] >= 0.9 * gt


def test_dense_tile_view_shows_each_region_detection_in_a_tile_that_holds_it(runs):
    _, _, dense = runs[len(runs) // 2]
    assert len(dense.region_detections) == len(dense.regions) and len(dense.tile_detections) == len(dense.tiles)
    assert dense.tile_images.shape == (len(dense.tiles), 320, 320, 3) and dense.tile_images.any()
    shown = sum(len(d) for d in dense.tile_detections)
    assert shown >= sum(len(d) for d in dense.region_detections) > 0
    for t, d in zip(dense.tiles.tiles, dense.tile_detections):
        assert np.all(d.tiles == t.id)
        assert np.all(d.boxes >= 0) and np.all(d.boxes[:, 2] <= t.size[0]) and np.all(d.boxes[:, 3] <= t.size[1])


def test_overlapped_runs_give_the_serial_results_in_order(runs):
    frames = [frame for frame, _, _ in runs[:4]]
    pipe = Pipeline(Params().update({"detector.baseline": False}), detector=load_detector_for(DetectorParams()))
    serial = [Pipeline(pipe.params, detector=load_detector_for(DetectorParams())).run(f) for f in frames]
    overlapped = list(run_overlapped(pipe, frames))
    assert [r.frame.index for r in overlapped] == [f.index for f in frames]
    for a, b in zip(serial, overlapped):
        assert np.allclose(a.detections.boxes, b.detections.boxes) and np.array_equal(a.detections.classes, b.detections.classes)
        # the geometry's own times, not the cache hits of the second call
        assert b.timings_ms["planes"] > 0 and "planes" not in b.cached


def test_cuda_provider_without_cuda_is_one_clear_error():
    import onnxruntime as ort

    from hazviz.errors import ModelError

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime has CUDA")
    with pytest.raises(ModelError, match=r"detector.provider 'cuda'.*CUDAExecutionProvider.*gpu"):
        load_detector_for(DetectorParams(provider="cuda"))
