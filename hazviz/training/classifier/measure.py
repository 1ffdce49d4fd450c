"""``measure``, ``sign-free`` and ``cost``: detection with and without the classifier on benchmark
folders (AP50 per class), on sign-free frames, and its time per frame. Nothing here trains."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np

from hazviz.data.frame import CATEGORIES, CLASS_NAMES
from hazviz.detect.classify import CropClassifier
from hazviz.training.classifier.labels import SKULLS
from hazviz.synth.photos import HELD_OUT_PHOTOS, load_photos


def per_class_ap50(gt: dict[str, Any], results: list[dict[str, Any]], categories: Sequence[int]) -> dict[str, float | None]:
    """AP50 of each category alone (:func:`hazviz.eval.coco.per_category_ap50`), by class name;
    None for a category with no ground truth."""
    from hazviz.eval.coco import per_category_ap50

    scores = per_category_ap50(gt, results, categories)
    return {CLASS_NAMES[cid]: scores.get(cid) for cid in categories}


# Candidate ways to combine the detector's score s with the classifier's probabilities p (measured
# by ``measure --rules``; the shipped rule is hazviz.detect.classify.rescore, "sqrt").
RULES = {
    "product": lambda s, p, best, bg: s * best,
    "relabel": lambda s, p, best, bg: s,
    "sqrt": lambda s, p, best, bg: np.sqrt(s * best),
    "not_background": lambda s, p, best, bg: s * (1 - bg),
}


def rescore_with(dets, probs: np.ndarray, class_ids: np.ndarray, rule: str, classify_from: float):
    """:func:`hazviz.detect.classify.rescore` with another score rule and reading threshold."""
    from hazviz.detect import Detections

    if not len(dets):
        return dets
    read = ~np.isnan(probs[:, 0]) & (dets.scores >= classify_from)
    signs = np.flatnonzero(class_ids > 0)
    best = signs[np.argmax(np.nan_to_num(probs[:, signs]), axis=1)]
    p_best = np.take_along_axis(np.nan_to_num(probs), best[:, None], axis=1)[:, 0]
    p_bg = np.nan_to_num(probs[:, int(np.flatnonzero(class_ids == 0)[0])])
    scores = np.where(read, RULES[rule](dets.scores, probs, p_best, p_bg), dets.scores).astype(np.float32)
    classes = np.where(read, class_ids[best], dets.classes).astype(np.int64)
    order = np.argsort(-scores, kind="stable")
    return Detections(dets.boxes[order], scores[order], classes[order], dets.quads[order], dets.tiles[order])


def measure(args: argparse.Namespace) -> int:
    """Rectified AP50 overall and per class, without and with the classifier, on each dataset:
    the pipeline runs once per frame without it, and the classifier then reads the same raw
    detections, so every column sees the same detector output. ``--rules`` adds every score rule
    of :data:`RULES` at every reading threshold of ``--classify-from``."""
    from hazviz.data.sources import as_source
    from hazviz.detect.classify import CLASSIFY_FROM
    from hazviz.detect.merge import back_project_and_merge
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.eval.coco import detections_to_results, evaluate
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline

    params = Params().update({"detector.confidence": args.confidence, "detector.classifier": ""})
    detector = load_detector_for(DetectorParams())
    classifier = CropClassifier(args.model)
    pipe = Pipeline(params, detector, cache_size=1)
    variants = [("sqrt", CLASSIFY_FROM)]
    if args.rules:
        variants = [(rule, t) for rule in RULES for t in args.classify_from]
    report: dict[str, Any] = {"model": str(args.model), "confidence": args.confidence}
    for folder in args.datasets:
        source = as_source(str(folder))
        gt = json.loads((Path(folder) / "annotations.json").read_text())
        results: dict[str, list] = {"off": [], **{f"{r}@{t}": [] for r, t in variants}}
        seconds, crops = [], []
        for i in range(len(source)):
            frame = source[i]
            r = pipe.run(frame, outputs=("merge",))
            raw = r.region_detections if r.region_detections is not None else r.tile_detections
            images = r.region_images if r.region_images is not None else list(r.tile_images)
            tiles = r.regions if r.regions is not None else r.tiles
            t0 = time.perf_counter()
            probs = classifier.detection_probabilities(images, raw, min(t for _, t in variants))
            seconds.append(time.perf_counter() - t0)
            crops.append(sum(int((d.scores >= CLASSIFY_FROM).sum()) for d in raw))
            results["off"] += detections_to_results(frame.image_id, r.detections)
            for rule, t in variants:
                relabelled = [rescore_with(d, p, classifier.class_ids, rule, t).above(args.confidence)
                              for d, p in zip(raw, probs)]
                merged = back_project_and_merge(relabelled, tiles, r.views, frame.size, params.merge)
                results[f"{rule}@{t}"] += detections_to_results(frame.image_id, merged)
        name = Path(folder).name
        report[name] = {}
        for mode, res in results.items():
            cats = CATEGORIES if mode in ("off", f"sqrt@{CLASSIFY_FROM}") else SKULLS
            report[name][mode] = {"AP50": evaluate(gt, res)["AP50"], "per_class_AP50": per_class_ap50(gt, res, cats)}
        report[name]["classifier_ms_per_frame_p50"] = round(float(np.median(seconds)) * 1e3, 2)
        report[name]["detections_read_per_frame"] = round(float(np.mean(crops)), 1)
        print(name, json.dumps(report[name]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    return 0


def sign_free(args: argparse.Namespace) -> int:
    """Detections at the display threshold per sign-free frame, without and with the classifier:
    held-out photographs laid flat 1.5 m in front of a camera (depth a plane), and the frames
    without ground-truth signs of any RGB-D sources given."""
    from hazviz.data.frame import Frame
    from hazviz.data.sources import as_source
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline

    detector = load_detector_for(DetectorParams(model=str(args.detector or "")))
    frames: list[tuple[str, Frame]] = []
    photos = load_photos(HELD_OUT_PHOTOS) + [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in args.photo]
    for k, photo in enumerate(photos):
        for scale in (1.0, 2.0):  # 640-1280 px wide: a 640x480 and a 1280x720 camera's view of it
            rgb = cv2.resize(photo, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
            h, w = rgb.shape[:2]
            f = 0.72 * w
            K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
            frames.append(("photos", Frame(index=len(frames), stem=f"photo{k}x{scale}", rgb=rgb,
                                            depth=np.full((h, w), 1.5, np.float32), K=K, source="sign-free")))
    for spec in args.source:
        src = as_source(spec)
        frames += [(Path(spec).name, frame) for frame in (src[i] for i in range(len(src))) if not len(frame.gt_boxes)]
    report: dict[str, Any] = {}
    for mode, model in (("off", ""), ("on", str(args.model))):
        pipe = Pipeline(Params().update({"detector.classifier": model, "detector.confidence": args.threshold}), detector)
        counts: dict[str, list[int]] = {}
        for group, frame in frames:
            counts.setdefault(group, []).append(len(pipe.run(frame, outputs=("merge",)).detections))
        report[mode] = {g: {"frames": len(c), "fp_per_frame": round(float(np.mean(c)), 3)} for g, c in counts.items()}
    report["threshold"] = args.threshold
    report["detector"] = str(args.detector or "shipped")
    print(json.dumps(report, indent=1))
    return 0


def cost(args: argparse.Namespace) -> int:
    """What the classifier adds to a frame: the pipeline at the defaults with it off and on,
    cold (cache cleared), interleaved frame by frame so both see the same machine load."""
    from hazviz.data.sources import as_source
    from hazviz.detect.loading import load_detector_for
    from hazviz.params import DetectorParams
    from hazviz.params import Params
    from hazviz.pipeline import Pipeline

    source = as_source(args.source)
    detector = load_detector_for(DetectorParams())
    configs = {"off": Params().update({"detector.classifier": ""}),
               "on": Params().update({"detector.classifier": str(args.model)})}
    pipes = {k: Pipeline(p, detector) for k, p in configs.items()}
    for k in pipes:  # load the models and warm onnxruntime up before timing
        pipes[k].run(source[0], outputs=("merge",))
    times: dict[str, dict[str, list[float]]] = {k: {"detector": [], "frame": []} for k in pipes}
    for _ in range(args.repeat):
        for i in range(len(source)):
            frame = source[i]
            for k, pipe in pipes.items():
                pipe.clear()
                r = pipe.run(frame, outputs=("merge",))
                times[k]["detector"].append(r.timings_ms["detector"])
                times[k]["frame"].append(sum(r.timings_ms.values()))
    report = {k: {stage: round(float(np.median(v)), 2) for stage, v in t.items()} for k, t in times.items()}
    report["added_ms_p50"] = round(report["on"]["detector"] - report["off"]["detector"], 2)
    report["frames"], report["repeat"] = len(source), args.repeat
    print(json.dumps(report, indent=1))
    return 0
