"""Which detector confidence should the viewers show by default? The F1-optimal one on validation data.

    .venv/bin/python examples/display_confidence.py DATASET [--frames A:B] [--set key=value ...]

Runs the rectified pipeline (and the raw-image baseline) over every frame of DATASET at each
confidence threshold and counts hits, false positives and misses with the same greedy per-frame
matcher (IoU >= 0.5, same class) that colours the boxes in rerun and viser. Prints precision,
recall and F1 per threshold and names the F1-optimal one for the rectified pipeline. Use a
validation set (another seed than the test set), e.g.::

    hazviz synth data/val --protocol paper --count 54 --seed 20261215

The detector runs once per frame: a confidence change re-runs only the merge (see
``detector.score_floor`` in ``hazviz.pipeline.detection_floor``).
"""

import argparse
import dataclasses

import numpy as np

from hazviz.data.sources.folder import Dataset
from hazviz.data.frames import select_frames
from hazviz.detect.boxes import match_to_ground_truth
from hazviz.detect.loading import load_detector_for
from hazviz.params_cli import add_cli_arguments, from_cli
from hazviz.pipeline import Pipeline

THRESHOLDS = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8)

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("dataset")
parser.add_argument("--frames", default=None, help="A:B[:STEP] frame indices (default: all)")
add_cli_arguments(parser)
args = parser.parse_args()
dataset, base = Dataset(args.dataset), from_cli(args)
pipeline = Pipeline(base, detector=load_detector_for)

counts = {mode: np.zeros((len(THRESHOLDS), 3), np.int64) for mode in ("rectified", "baseline")}  # TP, FP, FN
for index in select_frames(args.frames, len(dataset)):
    frame = dataset[index]
    for i, t in enumerate(THRESHOLDS):
        params = dataclasses.replace(base, detector=dataclasses.replace(base.detector, confidence=t))
        result = pipeline.run(frame, params, outputs=("merge", "baseline"))
        for mode, dets in (("rectified", result.detections), ("baseline", result.baseline)):
            m = match_to_ground_truth(dets.boxes, dets.scores, dets.classes, frame.gt_boxes, frame.gt_classes)
            counts[mode][i] += (int(m.tp.sum()), int((~m.tp).sum()), int((~m.gt_matched).sum()))

print(f"{len(select_frames(args.frames, len(dataset)))} frames of {dataset.root}")
print("| confidence | mode | hits | FP | missed | precision | recall | F1 |")
print("|---:|---|---:|---:|---:|---:|---:|---:|")
best = {}
for mode, c in counts.items():
    tp, fp, fn = c[:, 0].astype(float), c[:, 1].astype(float), c[:, 2].astype(float)
    precision = tp / np.maximum(tp + fp, 1)
    recall = tp / np.maximum(tp + fn, 1)
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-9)
    best[mode] = int(np.argmax(f1))
    for i, t in enumerate(THRESHOLDS):
        mark = " **best F1**" if i == best[mode] else ""
        print(f"| {t:.2f} | {mode} | {int(tp[i])} | {int(fp[i])} | {int(fn[i])} | {precision[i]:.3f} | "
              f"{recall[i]:.3f} | {f1[i]:.3f}{mark} |")
print(f"F1-optimal display confidence: rectified {THRESHOLDS[best['rectified']]:.2f}, "
      f"baseline {THRESHOLDS[best['baseline']]:.2f}")
