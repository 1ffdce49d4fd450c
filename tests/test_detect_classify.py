"""The second-stage crop classifier: the shipped ONNX model run by onnxruntime on canonical renders,
its relabelling rule, and the pipeline with it off and on."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hazviz.data.sources.folder import Dataset
from hazviz.synth.placards import placard_level, printed_look
from hazviz.synth.textures import far_scene, surface
from hazviz.detect import Detections
from hazviz.detect.boxes import plain_detections
from hazviz.detect.classify import (AUTO, DEFAULT_CLASSIFIER, SHIPPED, CropClassifier, crop_boxes, is_shipped_detector, load_classifier,
                                    reclassify, rescore, shared_crops)
from hazviz.errors import ModelError
from hazviz.params import Params
from hazviz.pipeline import Pipeline

INHALATION, POISON = 4, 10


def canonical_render(category_id: int, sign_px: int, background: str, rng: np.random.Generator,
                     canvas: int = 320) -> tuple[np.ndarray, np.ndarray]:
    """A fronto-parallel placard of ``sign_px`` printed on a ``background`` board, as the rectified
    view shows it: (canvas, canvas, 3) uint8 and its (4,) tip box."""
    board = surface(background, rng, (canvas / (sign_px / 0.15),) * 2, sign_px / 0.15)
    board = cv2.resize(board, (canvas, canvas), interpolation=cv2.INTER_AREA)
    art = cv2.resize(placard_level(category_id, sign_px), (sign_px, sign_px), interpolation=cv2.INTER_AREA)
    art = art.astype(np.float32) / 255
    rgb, alpha = printed_look(art[..., :3], rng), art[..., 3:]
    x0 = y0 = (canvas - sign_px) // 2
    region = board[y0:y0 + sign_px, x0:x0 + sign_px]
    board[y0:y0 + sign_px, x0:x0 + sign_px] = alpha * rgb + (1 - alpha) * region
    image = np.clip(board * 255 + 0.5, 0, 255).astype(np.uint8)
    return image, np.array([x0, y0, x0 + sign_px, y0 + sign_px], np.float32)


@pytest.fixture(scope="module")
def classifier() -> CropClassifier:
    return load_classifier(SHIPPED)


def test_shipped_classifier_loads_with_background_and_the_13_placards(classifier):
    assert classifier.path == DEFAULT_CLASSIFIER and DEFAULT_CLASSIFIER.stat().st_size < 2 * 2**20
    assert sorted(classifier.class_ids.tolist()) == list(range(14))
    assert classifier.size >= 64 and 0 < classifier.margin < 0.5


def test_shipped_classifier_tells_poison_from_inhalation_hazard(classifier):
    rng = np.random.default_rng(3)
    crops, truth = [], []
    for cid in (INHALATION, POISON):
        for sign_px, background, shift in ((70, "plain", 0.0), (95, "plywood", 0.08), (115, "painted", -0.08),
                                           (140, "concrete", 0.05), (170, "cardboard", -0.05)):
            image, box = canonical_render(cid, sign_px, background, rng)
            box = box + np.float32(shift * sign_px)  # a detector's box is a little off the sign
            crops.append(crop_boxes(image, box[None], classifier.size, classifier.margin)[0])
            truth.append(cid)
    probs = classifier.probabilities(np.stack(crops))
    predicted = classifier.class_ids[np.argmax(probs, 1)]
    np.testing.assert_array_equal(predicted, truth)
    # confident, not a coin toss between the two skulls
    assert probs[np.arange(len(truth)), np.searchsorted(classifier.class_ids, truth)].min() > 0.8


def test_a_background_crop_is_rejected(classifier):
    rng = np.random.default_rng(5)
    images = [np.clip(surface(kind, rng, (0.4, 0.4), 800) * 255, 0, 255).astype(np.uint8)
              for kind in ("plywood", "concrete", "tiles")]
    images.append(np.clip(far_scene(rng, 320, 320) * 255, 0, 255).astype(np.uint8))
    box = np.array([[100, 100, 210, 210]], np.float32)
    dets = [plain_detections(box, np.array([0.9], np.float32), np.array([POISON])) for _ in images]
    probs = classifier.detection_probabilities(images, dets)
    assert all(classifier.class_ids[int(np.argmax(p[0]))] == 0 for p in probs)
    rescored = classifier.reclassify(images, dets)
    assert max(float(d.scores[0]) for d in rescored) < 0.45  # below the display threshold


def test_sure_detections_go_unread_unless_a_skull_placard(classifier):
    rng = np.random.default_rng(6)
    image, box = canonical_render(POISON, 110, "plain", rng)
    boxes = np.stack([box, box + 160, box - 160]).astype(np.float32)  # three places, no shared crop
    flammable = 2
    for score, cid, read in ((0.9, flammable, False), (0.9, POISON, True), (0.9, INHALATION, True),
                             (0.5, flammable, True), (0.1, POISON, False)):
        dets = plain_detections(boxes[:1], np.array([score], np.float32), np.array([cid]))
        probs = classifier.detection_probabilities([image], [dets])[0]
        assert bool(~np.isnan(probs[0, 0])) == read, (score, cid)
    mixed = plain_detections(boxes, np.array([0.9, 0.9, 0.3], np.float32), np.array([flammable, POISON, flammable]))
    out = classifier.reclassify([image], [mixed])[0]
    unread = np.flatnonzero((out.boxes == boxes[0]).all(axis=1))
    assert out.classes[unread].tolist() == [flammable] and out.scores[unread].tolist() == [np.float32(0.9)]


def test_rescore_takes_the_best_placard_and_scales_the_score():
    class_ids = np.arange(14)
    boxes = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10]], np.float32)
    dets = plain_detections(boxes, np.array([0.8, 0.6, 0.5], np.float32), np.array([INHALATION, POISON, 1]))
    probs = np.full((3, 14), 0.0, np.float32)
    probs[0, POISON], probs[0, INHALATION], probs[0, 0] = 0.9, 0.05, 0.05
    probs[1, 0], probs[1, POISON] = 0.9, 0.1  # background: the score sinks below the display confidence
    probs[2] = np.nan  # not read: unchanged
    out = rescore(dets, probs, class_ids)
    assert out.classes.tolist() == [POISON, 1, POISON]
    np.testing.assert_allclose(out.scores, [np.sqrt(0.8 * 0.9), 0.5, np.sqrt(0.6 * 0.1)], rtol=1e-6)  # the geometric mean
    np.testing.assert_array_equal(out.boxes, boxes[[0, 2, 1]])


def test_overlapping_boxes_share_one_crop():
    boxes = np.array([[0, 0, 100, 100], [2, 1, 101, 99], [200, 0, 300, 100], [50, 0, 150, 100]], np.float32)
    leader = shared_crops(boxes, np.array([0.5, 0.7, 0.6, 0.9], np.float32))
    assert leader.tolist() == [1, 1, 2, 3]


def test_crop_boxes_squares_the_box_and_repeats_the_border():
    image = np.zeros((100, 100, 3), np.uint8)
    image[:, :50] = 200
    crops = crop_boxes(image, np.array([[0, 40, 20, 60], [40, 30, 60, 70]], np.float32), 16, 0.25)
    assert crops.shape == (2, 16, 16, 3)
    assert (crops[0] == 200).all()  # left of the image repeats its first column
    # the second box is 40 tall: its 60 px square crop is centred on x = 50, half bright, half dark
    assert crops[1][:, :7].min() == 200 and crops[1][:, 9:].max() == 0


def test_a_missing_classifier_file_is_a_model_error_naming_the_parameter(tmp_path):
    with pytest.raises(ModelError, match="detector.classifier .*no such file"):
        CropClassifier(tmp_path / "nope.onnx")
    dets = [Detections.empty()]
    assert reclassify([np.zeros((8, 8, 3), np.uint8)], dets, "") is dets  # off: the detector's own


def test_the_pipeline_with_the_classifier_off_gives_the_detector_and_merge_alone():
    from hazviz.detect.merge import back_project_and_merge
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.pipeline import detection_floor

    ds = Dataset()
    detector = load_detector_for(DetectorParams())
    params = Params().update({"detector.classifier": "", "detector.confidence": 0.1, "tiles.dense": True})
    on = params.update({"detector.classifier": SHIPPED})
    pipe = Pipeline(params, detector=detector)
    changed = 0
    for i in (0, 4):
        off = pipe.run(ds[i], outputs=("merge",))
        raw = detector.detect(off.region_images, detection_floor(params), params.detector.nms_iou)
        want = back_project_and_merge([d.above(0.1) for d in raw], off.regions, off.views, ds[i].size, params.merge)
        np.testing.assert_array_equal(off.detections.boxes, want.boxes)
        np.testing.assert_array_equal(off.detections.scores, want.scores)
        np.testing.assert_array_equal(off.detections.classes, want.classes)
        with_classifier = pipe.run(ds[i], on, outputs=("merge",))
        assert "detector" not in with_classifier.cached and "cloud" in with_classifier.cached
        a, b = off.detections, with_classifier.detections
        changed += len(a) != len(b) or not np.array_equal(a.scores, b.scores)
    assert changed  # the parameter reaches the detections


def test_auto_reads_the_shipped_detectors_boxes_only(tmp_path):
    import shutil

    from hazviz.detect.loading import load_detector_for
    from hazviz.detect.onnx import DEFAULT_MODEL
    from hazviz.params import DetectorParams

    frame = Dataset()[4]
    import onnx

    # the same weights, but a model of one's own (another file's bytes: one more metadata entry);
    # a plain copy of the shipped file is the shipped detector, wherever it lies
    assert is_shipped_detector(shutil.copy(DEFAULT_MODEL, tmp_path / "copy.onnx"))
    proto = onnx.load(DEFAULT_MODEL)
    onnx.helper.set_model_props(proto, {**{p.key: p.value for p in proto.metadata_props}, "trained_by": "me"})
    own = tmp_path / "own.onnx"
    onnx.save(proto, own)
    assert not is_shipped_detector(own)
    runs = {}
    for name, model in (("shipped", DEFAULT_MODEL), ("own", own)):
        for clf in (AUTO, SHIPPED, ""):
            params = Params().update({"detector.classifier": clf, "detector.confidence": 0.1})
            runs[name, clf] = Pipeline(params, detector=load_detector_for(DetectorParams(model=str(model)))).run(frame, outputs=("merge",)).detections
    assert Params().detector.classifier == AUTO
    same = lambda a, b: len(a) == len(b) and np.array_equal(a.scores, b.scores) and np.array_equal(a.classes, b.classes)  # noqa: E731
    assert same(runs["shipped", AUTO], runs["shipped", SHIPPED]) and not same(runs["shipped", AUTO], runs["shipped", ""])
    assert same(runs["own", AUTO], runs["own", ""]) and same(runs["own", SHIPPED], runs["shipped", SHIPPED])

