"""COCO metrics against known answers, grouping by metadata, and the report tables."""

from __future__ import annotations

import io
from contextlib import redirect_stdout

import numpy as np
import pytest

from hazviz.detect import Detections
from hazviz.eval import report as rep
from hazviz.eval.coco import (METRICS, CocoEvaluator, detections_to_results, evaluate, evaluate_grouped,
                              metadata_groups, normalize_gt)

ANGLES = (-75, -60, 0, 60, 75)


def make_gt(n_per_angle: int = 2, angles=ANGLES) -> dict:
    """Images with one or two 100 x 100 px boxes each, metadata as the synth generator writes it."""
    images, anns = [], []
    for a in angles:
        for k in range(n_per_angle):
            iid = len(images) + 1
            images.append({"id": iid, "file_name": f"color/{iid:06d}.png", "width": 640, "height": 480,
                           "angle_deg": a, "distance_m": 1.25 if k % 2 == 0 else 2.0,
                           "background": "brick" if iid % 3 else "concrete", "layout": "single", "seed": 1000 + iid})
            for j in range(1 + iid % 2):
                x = 50.0 + 200 * j
                anns.append({"id": len(anns) + 1, "image_id": iid, "category_id": 1 + (iid + j) % 3,
                             "bbox": [x, 60.0, 100.0, 100.0], "area": 1e4, "iscrowd": 0})
    cats = [{"id": c, "name": f"class{c}", "supercategory": "hazmat"} for c in range(1, 14)]
    return {"images": images, "annotations": anns, "categories": cats}


def perfect_results(gt: dict, shift: float = 0.0, image_ids=None) -> list[dict]:
    return [{"image_id": a["image_id"], "category_id": a["category_id"],
             "bbox": [a["bbox"][0] + shift, a["bbox"][1], a["bbox"][2], a["bbox"][3]], "score": 0.9}
            for a in gt["annotations"] if image_ids is None or a["image_id"] in image_ids]


def box_iou_1d_shift(shift: float, side: float = 100.0) -> float:
    """IoU of two equal squares offset horizontally by ``shift``."""
    return (side - shift) / (side + shift)


def test_perfect_detections_give_one():
    gt = make_gt()
    m = evaluate(gt, perfect_results(gt))
    assert set(m) == set(METRICS)
    for k in METRICS:
        assert m[k] == pytest.approx(1.0), k


def test_no_detections_give_zero():
    gt = make_gt()
    m = evaluate(gt, [])
    assert m["AP"] == 0.0 and m["AP50"] == 0.0 and m["AR"] == 0.0 and m["R30"] == 0.0


def test_wrong_class_is_a_miss():
    gt = make_gt()
    res = perfect_results(gt)
    for r in res:
        r["category_id"] = 13  # no GT of class 13 anywhere
    m = evaluate(gt, res)
    assert m["AP50"] == 0.0 and m["R30"] == 0.0


def test_iou_062_counts_at_05_and_06_but_not_at_075():
    gt = make_gt()
    shift = 23.5
    iou = box_iou_1d_shift(shift)
    assert 0.6 < iou < 0.65
    m = evaluate(gt, perfect_results(gt, shift))
    assert m["AP50"] == pytest.approx(1.0)
    assert m["AP75"] == pytest.approx(0.0)
    # matched at 0.50, 0.55, 0.60 of the ten thresholds 0.50:0.95
    assert m["AP"] == pytest.approx(0.3)
    assert m["AR"] == pytest.approx(0.3)
    assert m["R50"] == pytest.approx(1.0) and m["R30"] == pytest.approx(1.0)


def test_iou_043_counts_only_at_the_loose_threshold():
    gt = make_gt()
    shift = 40.0
    assert 0.3 < box_iou_1d_shift(shift) < 0.5
    m = evaluate(gt, perfect_results(gt, shift))
    assert m["AP50"] == 0.0 and m["R50"] == 0.0 and m["AP"] == 0.0
    assert m["R30"] == pytest.approx(1.0)


def test_agrees_with_pycocotools_on_noisy_detections():
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gt = make_gt(4)
    rng = np.random.default_rng(0)
    res = []
    for a in gt["annotations"]:
        for _ in range(2):
            x, y, w, h = a["bbox"]
            jit = rng.normal(0, 12, 4)
            res.append({"image_id": a["image_id"], "category_id": a["category_id"] if rng.random() > 0.2 else 5,
                        "bbox": [x + jit[0], y + jit[1], w + jit[2], h + jit[3]], "score": float(rng.random())})
    ours = evaluate(gt, res)
    out = io.StringIO()
    with redirect_stdout(out):
        g = COCO()
        g.dataset = normalize_gt(gt)
        g.createIndex()
        e = COCOeval(g, g.loadRes(res), "bbox")
        e.evaluate(); e.accumulate(); e.summarize()
    assert 0.05 < ours["AP"] < 0.95  # a non-trivial case
    assert ours["AP"] == pytest.approx(e.stats[0], abs=1e-6)
    assert ours["AP50"] == pytest.approx(e.stats[1], abs=1e-6)
    assert ours["AP75"] == pytest.approx(e.stats[2], abs=1e-6)
    assert ours["AR"] == pytest.approx(e.stats[8], abs=1e-6)


def test_evaluation_prints_nothing(capsys):
    gt = make_gt()
    evaluate_grouped(gt, perfect_results(gt))
    assert capsys.readouterr().out == ""


def test_metadata_groups_subsets_and_formats():
    gt = make_gt()
    groups = metadata_groups(gt["images"])
    assert list(groups) == ["angle_deg", "distance_m", "background", "layout"]  # seed is per image
    assert list(groups["angle_deg"]) == ["-75", "-60", "0", "60", "75"]  # numeric order, str(int)
    assert list(groups["distance_m"]) == ["1.25", "2.0"]  # str(float)
    for value, ids in groups["angle_deg"].items():
        assert ids == sorted(i["id"] for i in gt["images"] if str(i["angle_deg"]) == value)
    assert sorted(i for ids in groups["background"].values() for i in ids) == [i["id"] for i in gt["images"]]
    extra = [dict(i, lighting="dim") for i in gt["images"]]
    assert list(metadata_groups(extra)) == ["angle_deg", "distance_m", "background", "layout", "lighting"]


def test_grouped_metrics_are_the_subset_evaluations():
    gt = make_gt(3)
    good = {i["id"] for i in gt["images"] if i["angle_deg"] == 0}
    shifted = {i["id"] for i in gt["images"] if i["angle_deg"] == 60}
    res = perfect_results(gt, image_ids=good) + perfect_results(gt, 23.5, image_ids=shifted)
    out = evaluate_grouped(gt, res)
    assert set(out) == {"overall", "by"}
    by_angle = out["by"]["angle_deg"]
    assert by_angle["0"]["AP"] == pytest.approx(1.0)
    assert by_angle["60"]["AP50"] == pytest.approx(1.0) and by_angle["60"]["AP75"] == 0.0
    assert by_angle["75"]["AP50"] == 0.0
    ev = CocoEvaluator(gt, res)
    for value, ids in metadata_groups(gt["images"])["distance_m"].items():
        assert out["by"]["distance_m"][value] == ev.evaluate(ids)
    assert 0.0 < out["overall"]["AP50"] < 1.0


def test_restricting_images_ignores_unevaluated_frames():
    gt = make_gt()
    first = [i["id"] for i in gt["images"][:4]]
    out = evaluate_grouped(gt, perfect_results(gt, image_ids=set(first)), image_ids=first)
    assert out["overall"]["AP"] == pytest.approx(1.0)
    assert set(out["by"]["angle_deg"]) == {str(i["angle_deg"]) for i in gt["images"][:4]}


def test_subset_without_ground_truth_is_none():
    gt = make_gt()
    gt["annotations"] = [a for a in gt["annotations"] if a["image_id"] != 1]
    assert evaluate(gt, [], image_ids=[1])["AP"] is None
    assert evaluate(gt, [], image_ids=[])["AP"] is None


def test_detections_to_results_converts_boxes():
    dets = Detections(boxes=np.array([[10, 20, 40, 80]], np.float32), scores=np.array([0.5], np.float32),
                      classes=np.array([3]), quads=np.zeros((1, 4, 2), np.float32), tiles=np.array([-1]))
    assert detections_to_results(7, dets) == [{"image_id": 7, "category_id": 3, "bbox": [10.0, 20.0, 30.0, 60.0], "score": 0.5}]


# ----------------------------------------------------------------------------- report

def fake_report(values: dict[str, dict[str, float]]) -> dict:
    """A report whose AP50 per angle is ``values[mode][angle]`` (other metrics copy it)."""
    modes = {}
    for mode, per_angle in values.items():
        by = {a: {m: v for m in METRICS} for a, v in per_angle.items()}
        modes[mode] = {"overall": {m: 0.5 for m in METRICS}, "by": {"angle_deg": by}, "ms_per_frame": 12.0}
    return {"dataset": "data/x", "frames": 10, "model": "m.onnx", "params": {}, "modes": modes}


def test_table2_layout_rows_per_angle():
    r = fake_report({"baseline": {"-75": 0.1, "0": 0.5}, "baseline_tiled": {"-75": 0.2, "0": 0.6},
                     "rectified": {"-75": 0.7, "0": 0.65}})
    lines = rep.grouped_table(r).splitlines()
    assert lines[0].split("|")[3:7] == [" AP50 ", " AP75 ", " AP ", " AR "]
    body = [[c.strip() for c in ln.split("|")[1:4]] for ln in lines[2:]]
    assert body[:3] == [["-75", "baseline", "0.100"], ["-75", "baseline-tiled", "0.200"], ["-75", "ours (rectified)", "0.700"]]
    assert body[3][0] == "0" and body[-1][0] == "all"


def test_targets_pass_and_fail():
    good = fake_report({"baseline": {"-75": 0.1, "-60": 0.1, "0": 0.5}, "baseline_tiled": {"-75": 0.3, "-60": 0.3, "0": 0.6},
                        "rectified": {"-75": 0.7, "-60": 0.65, "0": 0.6}})
    assert all(ok for _, ok, _ in rep.check_targets(good))
    bad = fake_report({"baseline": {"-75": 0.3, "0": 0.5}, "baseline_tiled": {"-75": 0.5, "0": 0.6},
                       "rectified": {"-75": 0.55, "0": 0.4}})
    results = {name: ok for name, ok, _ in rep.check_targets(bad)}
    assert results == {"rectified AP50 ≥ baseline at every angle": False, "|angle| ≥ 60°: rectified ≥ 3 × baseline": False,
                       "|angle| ≥ 60°: rectified > baseline-tiled": True, "rectified AP50 ≥ 0.6 at ±75°": False}


def test_csv_and_plot(tmp_path):
    r = fake_report({"baseline": {"-75": 0.1, "0": 0.5}, "rectified": {"-75": 0.7, "0": 0.65}})
    text = rep.write_csv(rep.csv_rows(r), tmp_path / "t.csv")
    lines = text.splitlines()
    assert lines[0].startswith("mode,group,value,AP,AP50,AP75,AR")
    assert len(lines) == 1 + 2 * 3  # per mode: overall + two angles
    png = rep.plot_report(r, tmp_path / "p.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
