"""Honest evaluation: AP on the whole curve down to the score floor, precision and recall at the
display confidence, and why every false positive happened (TIDE-style kinds, their AP cost, the
confusion matrix), on scenes whose every answer is worked out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hazviz.data.frame import CLASS_NAMES
from hazviz.detect import Detections
from hazviz.detect.boxes import box_corners
from hazviz.detect.diagnose import DetectionKind, classify_detections
from hazviz.eval.coco import CocoEvaluator, evaluate, normalize_gt
from hazviz.eval.errors import ERROR_KINDS, JudgedResults, confusions, error_report
from hazviz.params import Params
from hazviz.viz import style
from hazviz.viz.outcomes import Judged

from test_eval_cli import RedBoxDetector, constant_onnx, make_red_dataset

POISON, INHALATION, FLAMMABLE, EXPLOSIVE = 10, 4, 2, 1


@pytest.fixture(scope="module")
def red(tmp_path_factory):
    return make_red_dataset(tmp_path_factory.mktemp("red"))

HAZMAT = [CLASS_NAMES[i] for i in range(1, 14)]

# three signs in a row, 100 px apart: a poison, an inhalation-hazard and a flammable placard
SIGNS = np.array([[100, 100, 200, 200], [300, 100, 400, 200], [500, 100, 600, 200]], float)
SIGN_CLASSES = np.array([POISON, INHALATION, FLAMMABLE])
# one box of every kind; the comment says why it is that kind (IoU worked out by hand)
SCENE = [  # (box, class, score, kind)
    ([300, 100, 400, 200], INHALATION, 0.95, DetectionKind.HIT),             # exactly on the inhalation sign
    ([100, 100, 200, 200], POISON, 0.90, DetectionKind.HIT),                 # exactly on the poison sign
    ([105, 100, 205, 200], POISON, 0.80, DetectionKind.DUPLICATE),           # IoU 0.90 with the found poison sign
    ([100, 105, 200, 205], INHALATION, 0.70, DetectionKind.CLASS),           # IoU 0.90 with poison, another class
    ([560, 100, 660, 200], FLAMMABLE, 0.60, DetectionKind.LOCALISATION),     # IoU 40/160 = 0.25 with flammable
    ([360, 100, 460, 200], EXPLOSIVE, 0.50, DetectionKind.BOTH),             # IoU 0.25 with inhalation only
    ([800, 400, 850, 450], POISON, 0.40, DetectionKind.BACKGROUND),          # on no sign
]


def scene_detections() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    boxes = np.array([s[0] for s in SCENE], float)
    return boxes, np.array([s[2] for s in SCENE]), np.array([s[1] for s in SCENE])


def test_each_false_positive_gets_its_kind_and_the_viewers_say_it():
    boxes, scores, classes = scene_detections()
    got = classify_detections(boxes, scores, classes, SIGNS, SIGN_CLASSES)
    assert list(got.kinds) == [s[3] for s in SCENE]
    # the sign each box is about: the one it found, or the one its error is on
    assert got.gt_of.tolist() == [1, 0, 0, 0, 2, 1, -1]
    assert got.gt_found.tolist() == [True, True, False]  # the flammable sign only has a misplaced box
    # a box on the other side of a sign of its own class is a localisation error before a class one
    near = classify_detections(np.array([[130, 100, 230, 200]]), np.array([0.5]), np.array([INHALATION]),
                               np.array([[100, 100, 200, 200], [180, 100, 280, 200]]), np.array([POISON, INHALATION]))
    assert near.kinds == (DetectionKind.LOCALISATION,) and near.gt_of.tolist() == [1]

    dets = Detections(boxes.astype(np.float32), scores.astype(np.float32), classes, box_corners(boxes),
                      np.full(len(boxes), -1, np.int64))
    judged = Judged(dets, got, SIGN_CLASSES, ran=True)
    names = style.class_names()
    assert [judged.label(i, names) for i in range(len(SCENE))] == [
        "inhalation .95", "poison .90", "poison .80 duplicate", "poison → inhalation .70",
        "flammable .60 localisation", "inhalation → explosive .50, localisation", "poison .40 background"]
    assert [judged.kind_text(i, names) for i in range(2, 7)] == [
        "duplicate", "poison → inhalation", "localisation", "inhalation → explosive, localisation", "background"]
    unjudged = Judged(dets, got, SIGN_CLASSES, ran=True, has_gt=False)  # no ground truth: no kind
    assert unjudged.label(6, names) == "poison .40"


def coco_of(images: list[tuple[np.ndarray, np.ndarray]], dets: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
            meta: list[dict] | None = None) -> tuple[dict, list[dict]]:
    """COCO ground truth and results from per-image (signs, classes) and (boxes, scores, classes)."""
    gt = {"images": [], "annotations": [], "categories": [{"id": c, "name": CLASS_NAMES[c]} for c in range(1, 14)]}
    results = []
    for i, ((g, gc), (b, s, c)) in enumerate(zip(images, dets)):
        gt["images"].append({"id": i + 1, "file_name": f"{i}.png", "width": 1000, "height": 600,
                             **(meta[i] if meta else {})})
        for box, cls in zip(g, gc):
            gt["annotations"].append({"id": len(gt["annotations"]) + 1, "image_id": i + 1, "category_id": int(cls),
                                      "bbox": [box[0], box[1], box[2] - box[0], box[3] - box[1]]})
        for box, score, cls in zip(b, s, c):
            results.append({"image_id": i + 1, "category_id": int(cls), "score": float(score),
                            "bbox": [box[0], box[1], box[2] - box[0], box[3] - box[1]]})
    return gt, results


def test_the_breakdown_counts_above_the_confidence_and_prices_each_kind_on_the_whole_curve():
    """Two flammable signs; a background box scoring above the one hit, and a poison box on the
    other sign. COCO's 101-point AP50 by hand: the flammable class (the only one with ground truth)
    reaches recall 0.5 at precision 0.5: 51 of 101 points at 0.5, AP50 = 0.2525. Without the
    background box: 51 points at 1.0, 0.5050. With the poison box relabelled flammable: recall 1.0
    at precision 2/3 everywhere, 0.6667."""
    signs = np.array([[100, 100, 200, 200], [300, 100, 400, 200]], float)
    boxes = np.array([[700, 300, 800, 400], [100, 100, 200, 200], [300, 100, 400, 200]], float)
    gt, results = coco_of([(signs, np.array([FLAMMABLE, FLAMMABLE]))],
                          [(boxes, np.array([0.9, 0.8, 0.7]), np.array([FLAMMABLE, FLAMMABLE, POISON]))],
                          meta=[{"condition": "wall"}])
    report = error_report(gt, results, confidence=0.75)
    overall = report["overall"]
    assert overall["AP50"] == pytest.approx(0.2525, abs=1e-4) == evaluate(gt, results)["AP50"]
    assert overall["dAP50"]["background"] == pytest.approx(0.5050 - 0.2525, abs=1e-4)
    assert overall["dAP50"]["class confusion"] == pytest.approx(0.6667 - 0.2525, abs=1e-4)
    assert overall["dAP50"]["missed"] == 0.0  # the one unfound sign has a class error on it
    for kind in ("localisation", "both", "duplicate"):
        assert overall["dAP50"][kind] == 0.0 == overall["AP50_share"][kind]
    # both fixed: AP50 1.0. Alone they gain 0.2525 and 0.4142, 0.6667 of the 0.7475 lost; their
    # shares average the two orders of fixing them and add up to it
    assert overall["AP50_share"]["class confusion"] == pytest.approx((0.4142 + (1.0 - 0.5050)) / 2, abs=1e-4)
    assert overall["AP50_share"]["background"] == pytest.approx((0.2525 + (1.0 - 0.6667)) / 2, abs=1e-4)
    assert sum(overall["AP50_share"].values()) == pytest.approx(1.0 - overall["AP50"], abs=1e-6)
    # counts above 0.75: the background box and one hit; the poison box (0.7) is below, so the
    # second sign is missed there
    assert overall["counts"] == {"class confusion": 0, "localisation": 0, "both": 0, "duplicate": 0,
                                 "background": 1, "missed": 1}
    assert overall["counts_at_floor"] == {**overall["counts"], "class confusion": 1}  # every box the results hold
    assert report["by"]["condition"]["wall"]["counts"] == overall["counts"]
    low_report = error_report(gt, results, confidence=0.5)
    low = low_report["overall"]
    assert low["counts"]["class confusion"] == 1 and low["counts"]["missed"] == 1
    assert low["dAP50"] == overall["dAP50"]  # the cost is on the curve, whatever the confidence
    # the confusion matrix at 0.5: rows the sign's class, columns the box's, then other FPs, and
    # the signs no box is on (the second sign has the poison box: it is in the poison column)
    matrix = np.array(low_report["confusion"]["matrix"])
    f, p = FLAMMABLE - 1, POISON - 1  # rows and columns in category order 1..13
    assert matrix[f, f] == 1 and matrix[f, p] == 1 and matrix[f, 13] == 1 and matrix[f, 14] == 0
    assert matrix.sum() == 3
    assert np.array(report["confusion"]["matrix"])[f, 14] == 1  # at 0.75 the poison box is gone: no box on it
    assert confusions(low_report["confusion"]) == [("flammable", "poison", 1)]
    # every error fixed at once leaves nothing to lose
    judged = JudgedResults(gt, results)
    assert CocoEvaluator(*judged.fixed(ERROR_KINDS)).ap50() == 1.0


def test_every_kind_fixed_gives_a_perfect_curve_on_the_scene_with_one_of_each():
    boxes, scores, classes = scene_detections()
    gt, results = coco_of([(SIGNS, SIGN_CLASSES)], [(boxes, scores, classes)])
    report = error_report(gt, results, confidence=0.45)
    # the flammable sign is missed, though a misplaced box is on it; the background box is below 0.45
    assert report["overall"]["counts"] == {"class confusion": 1, "localisation": 1, "both": 1, "duplicate": 1,
                                           "background": 0, "missed": 1}
    assert all(v >= 0 for v in report["overall"]["dAP50"].values())
    assert report["overall"]["dAP50"]["missed"] == 0.0  # fixing the localisation error finds it
    assert report["overall"]["dAP50"]["localisation"] > 0  # the flammable sign is found only when it is fixed
    assert CocoEvaluator(*JudgedResults(gt, results).fixed(ERROR_KINDS)).ap50() == 1.0
    # a class the ground truth does not annotate is never scored, as COCO ignores it
    gt["categories"] = [c for c in gt["categories"] if c["id"] != EXPLOSIVE]
    assert error_report(gt, results, confidence=0.45)["overall"]["counts"]["both"] == 0


def test_the_confusion_matrix_is_faster_coco_evals_where_each_sign_has_at_most_one_box():
    """faster-coco-eval's own matrix (class-agnostic one-to-one match) agrees wherever no sign
    has two boxes: hits, class confusions, misplaced boxes, background boxes and misses."""
    import copy
    import io
    from contextlib import redirect_stdout

    from faster_coco_eval import COCO
    from faster_coco_eval.extra import PreviewResults

    rng = np.random.default_rng(3)
    images, dets = [], []
    for _ in range(12):
        n = 5
        x = np.arange(n) * 150.0 + 20
        signs = np.stack([x, np.full(n, 100.0), x + 100, np.full(n, 200.0)], 1)
        sign_classes = rng.integers(1, 5, n)
        boxes, scores, classes = [], [], []
        for k in range(n):
            what = rng.integers(0, 5)
            if what == 4:
                continue  # missed
            shift = {0: 2.0, 1: 3.0, 2: 60.0, 3: 2.0}[int(what)]  # hit, class, misplaced (IoU 0.25), hit
            boxes.append(signs[k] + [shift, 0, shift, 0])
            classes.append(int(sign_classes[k]) if what != 1 else int(sign_classes[k]) % 4 + 1)
            scores.append(float(rng.uniform(0.2, 1.0)))
        boxes.append([900.0, 400, 950, 450])  # background
        classes.append(int(rng.integers(1, 5)))
        scores.append(float(rng.uniform(0.2, 1.0)))
        images.append((signs, sign_classes))
        dets.append((np.array(boxes), np.array(scores), np.array(classes)))
    gt, results = coco_of(images, dets)
    gt["categories"] = gt["categories"][:4]
    with redirect_stdout(io.StringIO()):
        coco_gt = COCO(normalize_gt(gt))
        coco_dt = coco_gt.loadRes(copy.deepcopy(results))
        theirs = PreviewResults(coco_gt, coco_dt, iou_tresh=0.5, min_score=0.5, useCats=False).compute_confusion_matrix()
    ours = np.array(error_report(gt, results, confidence=0.5)["confusion"]["matrix"])
    assert ours.sum() > 40 and ours[:, :4].trace() > 10 and (ours[:, :4] - np.diag(ours[:, :4].diagonal())).sum() > 0
    assert ours.tolist() == theirs.astype(int).tolist()


def test_ap50_at_its_one_threshold_is_the_summary_ap50():
    boxes, scores, classes = scene_detections()
    rng = np.random.default_rng(0)
    images = [(SIGNS + rng.uniform(-3, 3, SIGNS.shape), SIGN_CLASSES) for _ in range(6)]
    dets = [(boxes + rng.uniform(-30, 30, boxes.shape), rng.uniform(0, 1, len(boxes)), classes) for _ in range(6)]
    gt, results = coco_of(images, dets)
    ev = CocoEvaluator(gt, results)
    assert ev.ap50() == pytest.approx(ev.evaluate()["AP50"], abs=1e-6)
    assert ev.ap50([1, 2]) == pytest.approx(ev.evaluate([1, 2])["AP50"], abs=1e-6)


class RedBoxAndGhostDetector(RedBoxDetector):
    """The red boxes at 0.9, and a box on bare wall at 0.6 in every image: one known false positive."""

    def detect(self, images, confidence, nms_iou):
        out = []
        for img, d in zip(images, super().detect(images, confidence, nms_iou)):
            ghost = np.array([[2, 2, 22, 22]], np.float32)
            out.append(Detections(np.concatenate([d.boxes, ghost]), np.concatenate([d.scores, [0.6]]).astype(np.float32),
                                  np.concatenate([d.classes, [1]]), np.zeros((len(d) + 1, 4, 2), np.float32),
                                  np.full(len(d) + 1, -1, np.int64)))
        return out


def test_the_display_confidence_moves_precision_and_recall_never_the_ap_nor_the_detector(red, tmp_path):
    from hazviz.eval.sweep import parse_grid, sweep

    dataset = red
    detector = RedBoxAndGhostDetector()
    keys, points = parse_grid(["detector.confidence=0.45,0.75"], Params())
    runs = sweep(dataset, Params(), keys, points, ["baseline"], frames=range(5), progress=False, detector=detector)
    assert detector.calls == 5  # one detector run per frame for both thresholds: the cache keeps the floor
    low, high = (run["modes"]["baseline"]["overall"] for run in runs)
    assert low["AP50"] == high["AP50"] and low["AP"] == high["AP"]
    # frames 0-4: 7 signs, all found at 0.9; one ghost per frame at 0.6, seen only at 0.45
    assert low["P"] == pytest.approx(7 / 12, abs=1e-6) and low["R"] == 1.0
    assert high["P"] == 1.0 and high["R"] == 1.0 and high["F1"] == 1.0
    assert low["F1"] == pytest.approx(2 * (7 / 12) / (7 / 12 + 1), abs=1e-6)
    by_angle = runs[0]["modes"]["baseline"]["by"]["angle_deg"]
    assert by_angle["-60"]["P"] == pytest.approx(3 / 5, abs=1e-6)  # frames 0, 1: 3 signs, 2 ghosts


ULTRALYTICS_NMS_META = {  # what Ultralytics 8.3 writes for model.export(format="onnx", nms=True)
    "author": "Ultralytics", "task": "detect", "stride": "32", "batch": "1", "imgsz": "[640, 640]",
    "end2end": "False", "args": "{'batch': 1, 'half': False, 'dynamic': False, 'simplify': True, 'nms': True}",
}


@pytest.mark.parametrize("meta,floor", [(ULTRALYTICS_NMS_META, 0.25), ({"end2end": "True"}, None)],
                         ids=["nms-true", "end2end-head"])
def test_a_models_own_score_floor_is_said_once_and_recorded(red, constant_model, tmp_path, capsys, meta, floor):
    from hazviz.cli import main
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams

    out = np.zeros((1, 300, 6), np.float32)
    out[0, 0] = (100, 200, 160, 260, 0.9, 0)  # an explosive box in 640² input pixels
    model = constant_model(tmp_path / "m.onnx", out, names=dict(enumerate(HAZMAT)), extra_meta=meta)
    assert load_detector_for(DetectorParams(model=str(model))).score_floor == floor
    dataset = red
    report = tmp_path / "r.json"
    assert main(["eval", str(dataset), "--model", str(model), "--mode", "baseline,rectified", "--frames", "0:2",
                 "--workers", "1", "--quiet", "--json", str(report)]) == 0
    err = capsys.readouterr().err
    assert err.count("outputs no score below") == (1 if floor else 0)
    if floor:
        assert "below 0.25" in err and "export without nms=True" in err and "detector.score_floor 0.001" in err
    assert json.loads(report.read_text())["score_floor"] == (floor or Params().detector.score_floor)


def test_names_that_disagree_with_the_models_own_are_refused_unless_forced(red, constant_model, tmp_path, capsys):
    from hazviz.cli import main
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.errors import ModelError

    out = np.zeros((1, 300, 6), np.float32)
    out[0, 0] = (100, 200, 160, 260, 0.9, 0)
    model = constant_model(tmp_path / "m.onnx", out, names=dict(enumerate(HAZMAT)), extra_meta={"layout": "xyxy_score_class"})
    reversed_names = tmp_path / "reversed.txt"
    reversed_names.write_text("\n".join(reversed(HAZMAT)) + "\n")
    same = tmp_path / "same.yaml"
    same.write_text("names:\n" + "".join(f"  {i}: {n.replace('-', ' ').upper()}\n" for i, n in enumerate(HAZMAT)))
    with pytest.raises(ModelError) as refused:
        load_detector_for(DetectorParams(model=str(model), names=str(reversed_names)))
    message = str(refused.value)
    assert "\n" not in message and str(model) in message and "--names-override" in message
    assert str(HAZMAT) in message and str(HAZMAT[::-1]) in message  # both lists, in their orders
    assert (load_detector_for(DetectorParams(model=str(model), names=str(same))).class_names
            == load_detector_for(DetectorParams(model=str(model))).class_names)  # the same names: fine
    forced = load_detector_for(DetectorParams(model=str(model), names=str(reversed_names), names_override=True))
    assert forced.category_ids[0] == 13 and forced.class_names[13] == "corrosive"  # class 0 is now corrosive
    # the command: one line naming both lists, exit status 1; --names-override goes through
    dataset = red
    args = ["eval", str(dataset), "--model", str(model), "--names", str(reversed_names), "--mode", "baseline",
            "--frames", "0:1", "--workers", "1", "--quiet"]
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hazviz eval: error: model ") and "corrosive" in err[-1] and "explosive" in err[-1]
    assert main(args + ["--names-override"]) == 0


def test_the_diagnosis_breaks_down_every_mode_and_writes_its_plots(red, tmp_path, capsys):
    """``eval --diagnose --plot`` on a real ONNX model: every mode gets its breakdown, the report
    prints it, and the plots sit beside the AP plot (and come again from ``export --report``)."""
    from hazviz.cli import main

    dataset = red
    model = constant_onnx(tmp_path / "constant.onnx")  # one fixed box per 320² input
    out = tmp_path / "r.json"
    plot = tmp_path / "ap.png"
    assert main(["eval", str(dataset), "--model", str(model), "--workers", "1", "--quiet", "--diagnose",
                 "--json", str(out), "--plot", str(plot)]) == 0
    printed = capsys.readouterr().out
    assert "False positives by kind, and missed signs, above the display confidence 0.45" in printed
    assert "Errors by `angle_deg`" in printed and "share of 1 − AP50" in printed
    report = json.loads(out.read_text())
    for key in ("baseline", "baseline_tiled", "rectified"):
        errors = report["modes"][key]["errors"]
        assert set(errors["overall"]["counts"]) == set(ERROR_KINDS)
        # every false positive above the confidence is accounted for: it is one kind or another
        kinds = sum(errors["overall"]["counts"][k] for k in ERROR_KINDS if k != "missed")
        results = json.loads((tmp_path / f"r.{key}.results.json").read_text())
        shown = sum(r["score"] >= 0.45 and r["category_id"] == 1 for r in results)
        assert kinds == round(shown * (1 - report["modes"][key]["overall"]["P"])), key
        # and the kinds' shares account for all the AP50 lost, in every group
        for cell in [errors["overall"], *errors["by"]["angle_deg"].values()]:
            assert sum(cell["AP50_share"].values()) == pytest.approx(1.0 - cell["AP50"], abs=1e-5), key
    assert "missed_by_cause" in report["modes"]["rectified"]["errors"]["overall"]
    for suffix in ("errors", "confusion"):
        assert (tmp_path / f"ap.{suffix}.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["export", "--report", str(out), "--out", str(tmp_path / "slides"), "--plot-format", "svg"]) == 0
    assert sorted(p.name for p in (tmp_path / "slides").iterdir()) == ["r_ap50_vs_angle.svg", "r_confusion.svg",
                                                                        "r_errors.svg"]


def test_the_curves_ap50_is_cocos_for_every_subset_of_kinds_fixed():
    """The breakdown prices every subset of kinds fixed in every group from the match it already
    has; faster-coco-eval, run on the fixed results, gives the same AP50 to the last digit, with
    tied scores and more than COCO's 100 boxes of one class in an image."""
    import itertools

    from hazviz.eval.coco import metadata_groups

    rng = np.random.default_rng(7)
    boxes, scores, classes = scene_detections()
    images, dets, meta = [], [], []
    for i in range(8):
        n = 110 if i == 0 else 12
        noise = np.vstack([boxes + rng.uniform(-20, 20, boxes.shape), rng.uniform(0, 800, (n, 2)) @ [[1, 0, 1, 0],
                                                                                                    [0, 1, 0, 1]]
                           + [0, 0, 40, 40]])
        cls = np.r_[classes, np.full(n, POISON if i == 0 else rng.choice([POISON, INHALATION, FLAMMABLE]))]
        sc = np.round(rng.uniform(0, 1, len(noise)), 1)  # coarse scores: many ties
        if i == 0:  # 110 poison boxes above the hits: COCO ranks only the best 100 of a class per image
            sc[:len(boxes)], sc[len(boxes):] = 0.1, np.round(rng.uniform(0.5, 1, n), 1)
        images.append((SIGNS + rng.uniform(-3, 3, SIGNS.shape), SIGN_CLASSES))
        dets.append((noise, sc, cls))
        meta.append({"condition": "wall" if i % 2 else "corner"})
    gt, results = coco_of(images, dets, meta)
    judged = JudgedResults(gt, results)
    groups = [None] + [ids for values in metadata_groups(normalize_gt(gt)["images"]).values() for ids in values.values()]
    for r in range(len(ERROR_KINDS) + 1):
        for kinds in itertools.combinations(ERROR_KINDS, r):
            curve, coco = judged.curve(kinds), CocoEvaluator(*judged.fixed(kinds))
            for ids in groups:
                assert curve.ap50(ids) == coco.ap50(ids), (kinds, ids)
