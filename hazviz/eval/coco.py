"""COCO box metrics from faster-coco-eval, overall and per image-metadata group.

Ground truth is the dataset's ``annotations.json`` as a dict; results are COCO results lists
(``[{image_id, category_id, bbox: [x, y, w, h], score}]``). Every number comes from
faster-coco-eval's ``COCOeval_faster`` (it agrees exactly with pycocotools, and prints nothing);
this module only chooses which images and IoU thresholds it evaluates.
"""

from __future__ import annotations

import copy
import io
import logging
from contextlib import redirect_stdout
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from hazviz.detect import Detections

# The four numbers the paper reports, then recall at IoU 0.5 and a looser 0.3 (boxes around
# thin oblique signs drawn near-square still overlap the GT by 0.3-0.5: R30 >> R50 shows it).
METRICS = ("AP", "AP50", "AP75", "AR", "R50", "R30")
PAPER_METRICS = ("AP50", "AP75", "AP", "AR")  # the column order of the paper's Table 2
# Grouping keys: the wild protocol's condition, then the paper's order; any other metadata key follows alphabetically.
GROUP_ORDER = ("condition", "angle_deg", "distance_m", "background", "layout")
# Per-image values that name one image rather than a condition: grouping by them means nothing.
UNGROUPED_KEYS = frozenset({"seed", "id", "file_name", "width", "height", "labelled"})
LOOSE_IOU = (0.3, 0.5)

Metrics = dict[str, float | None]  # METRICS -> value; None where the subset has no ground truth

logging.getLogger("faster_coco_eval").setLevel(logging.WARNING)


def detections_to_results(image_id: int, dets: Detections) -> list[dict[str, Any]]:
    """One image's :class:`Detections` (``x0, y0, x1, y1``) as COCO result records (``x, y, w, h``):
    :meth:`Detections.to_coco`."""
    return dets.to_coco(image_id)


def normalize_gt(coco: Mapping[str, Any], image_ids: Iterable[int] | None = None) -> dict[str, Any]:
    """A deep copy of a COCO GT dict with the fields the evaluator needs filled in.

    ``area`` defaults to ``w * h`` and ``iscrowd`` to 0; ``image_ids`` restricts the images
    (and their annotations) to the frames actually evaluated, so unevaluated frames do not
    count as misses.
    """
    keep = None if image_ids is None else {int(i) for i in image_ids}
    images = [dict(img) for img in coco.get("images", []) if keep is None or int(img["id"]) in keep]
    annotations = []
    for i, ann in enumerate(coco.get("annotations", [])):
        if keep is not None and int(ann["image_id"]) not in keep:
            continue
        a = copy.deepcopy(dict(ann))
        a.setdefault("id", i + 1)
        a.setdefault("iscrowd", 0)
        if "area" not in a:
            a["area"] = float(a["bbox"][2]) * float(a["bbox"][3])
        annotations.append(a)
    return {"images": images, "annotations": annotations,
            "categories": [dict(c) for c in coco.get("categories", [])]}


class CocoEvaluator:
    """Index the ground truth and one results list once, then evaluate any subset of images.

    Args:
        gt: COCO ground-truth dict (see :func:`normalize_gt`).
        results: COCO results list for the same image ids.
    """

    def __init__(self, gt: Mapping[str, Any], results: Sequence[Mapping[str, Any]]):
        from faster_coco_eval import COCO

        with redirect_stdout(io.StringIO()):
            self._gt = COCO(normalize_gt(gt))
            known = set(self._gt.getImgIds())
            # loadRes refuses results for images outside the GT; those frames were not evaluated.
            self._dt = self._gt.loadRes([dict(r) for r in results if int(r["image_id"]) in known])
        self.image_ids = sorted(int(i) for i in self._gt.getImgIds())

    def _run(self, image_ids: Sequence[int], iou_thrs: np.ndarray | None = None):
        from faster_coco_eval import COCOeval_faster

        with redirect_stdout(io.StringIO()):
            ev = COCOeval_faster(self._gt, self._dt, "bbox")
            ev.params.imgIds = list(image_ids)
            if iou_thrs is not None:
                ev.params.iouThrs = np.asarray(iou_thrs, np.float64)
            ev.evaluate()
            ev.accumulate()
            if iou_thrs is None:
                ev.summarize()
        return ev

    def evaluate(self, image_ids: Iterable[int] | None = None) -> Metrics:
        """AP, AP50, AP75, AR (maxDets 100), R50, R30 over ``image_ids`` (all images when None)."""
        ids = self.image_ids if image_ids is None else sorted({int(i) for i in image_ids})
        if not ids:
            return {m: None for m in METRICS}
        stats = self._run(ids).stats
        # COCO's summary order: AP, AP50, AP75, AP small/medium/large, AR@1, AR@10, AR@100, ...
        metrics: Metrics = {"AP": stats[0], "AP50": stats[1], "AP75": stats[2], "AR": stats[8]}
        # recall[T, K, area, maxDets]; -1 marks categories without GT in the subset.
        recall = self._run(ids, np.array(LOOSE_IOU)).eval["recall"][:, :, 0, -1]
        for name, row in zip(("R30", "R50"), recall):
            valid = row[row > -1]
            metrics[name] = float(valid.mean()) if valid.size else -1.0
        return {m: (None if metrics[m] is None or metrics[m] < 0 else round(float(metrics[m]), 6)) for m in METRICS}


    def ap50(self, image_ids: Iterable[int] | None = None) -> float | None:
        """AP at IoU 0.5 alone over ``image_ids`` (all images when None): the summary's AP50,
        evaluated at that one threshold; None where the images hold no ground truth."""
        ids = self.image_ids if image_ids is None else sorted({int(i) for i in image_ids})
        if not ids:
            return None
        precision = self._run(ids, np.array([0.5])).eval["precision"][0, :, :, 0, -1]  # [recall, category]
        valid = precision[precision > -1]  # -1: a category without ground truth in the subset
        return round(float(valid.mean()), 6) if valid.size else None


def evaluate(gt: Mapping[str, Any], results: Sequence[Mapping[str, Any]],
             image_ids: Iterable[int] | None = None) -> Metrics:
    """Metrics of ``results`` against ``gt`` over ``image_ids`` (all GT images when None)."""
    return CocoEvaluator(gt, results).evaluate(image_ids)


def per_category_ap50(gt: Mapping[str, Any], results: Sequence[Mapping[str, Any]],
                      categories: Iterable[int]) -> dict[int, float | None]:
    """AP50 of each of ``categories`` alone, scored on its own ground truth and results (COCO's
    mean over categories is then that category's AP50); a category with no ground truth is left out."""
    out = {}
    for cid in categories:
        annotations = [a for a in gt["annotations"] if a["category_id"] == cid]
        if annotations:
            out[cid] = evaluate({**gt, "annotations": annotations}, [r for r in results if r["category_id"] == cid])["AP50"]
    return out


def group_value(value: Any) -> str:
    """A metadata value formatted as the dataset writes it: ``str(int)`` / ``str(float)`` / ``str``."""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float) and not isinstance(value, bool):
        return str(float(value))
    return str(value)


def value_sort_key(text: str) -> tuple[int, float | str]:
    try:
        return (0, float(text))
    except ValueError:
        return (1, text)


def metadata_groups(images: Iterable[Mapping[str, Any]],
                    keys: Sequence[str] | None = None) -> dict[str, dict[str, list[int]]]:
    """Image ids grouped by each metadata key: ``{key: {formatted value: [image ids]}}``.

    Keys follow :data:`GROUP_ORDER`, then any other scalar key alphabetically; per-image keys
    (:data:`UNGROUPED_KEYS`) and non-scalar values are skipped. An image without a key is in
    none of that key's groups. Values are sorted numerically where they are numbers.
    """
    images = list(images)
    present: set[str] = set()
    for img in images:
        present.update(k for k, v in img.items()
                       if k not in UNGROUPED_KEYS and isinstance(v, (str, int, float, bool)))
    if keys is None:
        keys = [k for k in GROUP_ORDER if k in present] + sorted(present - set(GROUP_ORDER))
    groups: dict[str, dict[str, list[int]]] = {}
    for key in keys:
        by_value: dict[str, list[int]] = {}
        for img in images:
            if key in img and isinstance(img[key], (str, int, float, bool)):
                by_value.setdefault(group_value(img[key]), []).append(int(img["id"]))
        if by_value:
            groups[key] = {v: sorted(by_value[v]) for v in sorted(by_value, key=value_sort_key)}
    return groups


def evaluate_grouped(gt: Mapping[str, Any], results: Sequence[Mapping[str, Any]],
                     image_ids: Iterable[int] | None = None) -> dict[str, Any]:
    """``{"overall": Metrics, "by": {key: {value: Metrics}}}``.

    Each group is a COCO evaluation with ``imgIds`` restricted to that group's images (within
    ``image_ids`` when given), so per-category averaging happens inside the group.
    """
    gt = normalize_gt(gt, image_ids)
    evaluator = CocoEvaluator(gt, results)
    groups = metadata_groups(gt["images"])
    return {
        "overall": evaluator.evaluate(),
        "by": {key: {value: evaluator.evaluate(ids) for value, ids in values.items()}
               for key, values in groups.items()},
    }
