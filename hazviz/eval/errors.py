"""Precision and recall at the display confidence, and why every false positive and miss happened.

A mode's COCO results hold every detection down to the score floor. Each image's detections are
matched to its signs once (:func:`hazviz.detect.diagnose.classify_detections`: greedy, best score
first, class-aware, IoU ≥ 0.5, as COCO matches at AP50). Greedy matching never lets a box take a
sign from a better-scoring one, so the detections at or above any threshold keep the match and the
kind they have at the floor: one pass gives

- the **operating point** at the display confidence (:data:`THRESHOLD_METRICS`): precision =
  hits / detections, recall = found signs / signs, and their F1, over the detections a person sees;
- the **error breakdown** (``eval --diagnose``), in the spirit of TIDE (Bolya et al., ECCV 2020):
  the count of each kind of false positive and of missed signs (those no box at or above the
  display confidence found) above the display confidence, and the AP50 each kind costs on the
  whole curve: ``dAP50``, AP50 with that error alone fixed minus AP50 (TIDE's), and its share of
  1 − AP50 (the shares add up to it; see :func:`error_report`).
  A class confusion is fixed by giving the box its sign's class, a localisation error by giving it
  its sign's box (each only for the best box on a sign no box found; the others are dropped), a
  duplicate, a both-wrong box or a background box by dropping it, and the missed signs (those no
  box found, nor a class-confusion or localisation error is on) by removing them from the ground
  truth;
- the **confusion matrix** above the display confidence, in the layout of faster-coco-eval's
  ``PreviewResults.compute_confusion_matrix``: K × (K + 2), rows the sign's class, columns the box's
  class, then the other false positives of each box class and the signs of each class that no box
  of any class is on (IoU ≥ 0.5). Its off-diagonal cells are the class confusions. Where no sign
  has two boxes it is faster-coco-eval's matrix; that one matches boxes to signs class-agnostically,
  one box per sign, so a wrong-class second box on a found sign, the commonest confusion of the
  shipped model, would land in its false-positive column instead.

Detections of a class the ground truth does not annotate are shown, never scored (as COCO
ignores them): they are left out here too.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from hazviz.detect.diagnose import FALSE_POSITIVE_KINDS, ClassifiedDetections, DetectionKind, classify_detections
from hazviz.eval.coco import metadata_groups, normalize_gt
from hazviz.eval.curve import Curve

THRESHOLD_METRICS = ("P", "R", "F1")  # at the display confidence
MISSED = "missed"
ERROR_KINDS: tuple[str, ...] = tuple(k.value for k in FALSE_POSITIVE_KINDS) + (MISSED,)
_FIXED_BY_CHANGE = (DetectionKind.CLASS, DetectionKind.LOCALISATION)  # the other kinds are dropped


def _xyxy(bbox: Sequence[float]) -> list[float]:
    x, y, w, h = (float(v) for v in bbox)
    return [x, y, x + w, y + h]


@dataclass(frozen=True, eq=False)
class ImageErrors:
    """One image's detections judged against its signs.

    Attributes:
        image_id: the image.
        results: (D,) int64 index of each detection in the results list.
        scores: (D,) float64.
        classes: (D,) int64 category ids.
        classified: the match and each detection's kind.
        gt_ids: (M,) the signs' annotation ids, in the ground truth's order.
        gt_classes: (M,) int64 category ids.
    """

    image_id: int
    results: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    classified: ClassifiedDetections
    gt_ids: tuple[Any, ...]
    gt_classes: np.ndarray

    def shown(self, confidence: float) -> np.ndarray:
        """(D,) bool: the detections at or above ``confidence``."""
        return self.scores >= confidence

    def missed_outright(self) -> np.ndarray:
        """(M,) bool: the signs no box of any score found, nor a class or localisation error is on
        (TIDE's misses: the others a fix of those errors finds)."""
        covered = np.zeros(len(self.gt_ids), bool)
        covered[[int(self.classified.gt_of[d]) for d, k in enumerate(self.classified.kinds)
                 if k in _FIXED_BY_CHANGE]] = True
        return ~self.classified.gt_found & ~covered

    def found(self, confidence: float) -> np.ndarray:
        """(M,) bool: the signs a detection at or above ``confidence`` found."""
        found = np.zeros(len(self.gt_ids), bool)
        hits = np.flatnonzero(self.classified.match.tp & self.shown(confidence))
        found[self.classified.gt_of[hits]] = True
        return found


class JudgedResults:
    """Every image's detections judged once; then counts, operating points and fixed results for
    any subset of the images.

    Args:
        gt: COCO ground truth (restricted to the evaluated images; see :func:`normalize_gt`).
        results: the COCO results list, down to the score floor.
    """

    def __init__(self, gt: Mapping[str, Any], results: Sequence[Mapping[str, Any]]):
        self.gt = normalize_gt(gt)
        self.results = list(results)
        self.categories = [int(c["id"]) for c in self.gt["categories"]]
        self.category_names = {int(c["id"]): str(c["name"]) for c in self.gt["categories"]}
        anns: dict[int, list[dict[str, Any]]] = {int(img["id"]): [] for img in self.gt["images"]}
        for a in self.gt["annotations"]:
            anns[int(a["image_id"])].append(a)
        self.annotations = anns
        dets: dict[int, list[int]] = {i: [] for i in anns}
        scored = set(self.categories)
        for k, r in enumerate(self.results):
            if int(r["image_id"]) in dets and int(r["category_id"]) in scored:
                dets[int(r["image_id"])].append(k)
        self.images = {i: self._judge(i, anns[i], dets[i]) for i in anns}

    def _judge(self, image_id: int, anns: list[dict[str, Any]], index: list[int]) -> ImageErrors:
        res = [self.results[k] for k in index]
        boxes = np.array([_xyxy(r["bbox"]) for r in res], np.float64).reshape(-1, 4)
        scores = np.array([float(r["score"]) for r in res], np.float64)
        classes = np.array([int(r["category_id"]) for r in res], np.int64)
        gt_boxes = np.array([_xyxy(a["bbox"]) for a in anns], np.float64).reshape(-1, 4)
        gt_classes = np.array([int(a["category_id"]) for a in anns], np.int64)
        classified = classify_detections(boxes, scores, classes, gt_boxes, gt_classes)
        return ImageErrors(image_id, np.array(index, np.int64), scores, classes, classified,
                           tuple(a["id"] for a in anns), gt_classes)

    def _subset(self, image_ids: Iterable[int] | None) -> list[ImageErrors]:
        return list(self.images.values()) if image_ids is None else [self.images[int(i)] for i in image_ids
                                                                     if int(i) in self.images]

    # ------------------------------------------------------------------ at the display confidence

    def operating_point(self, confidence: float, image_ids: Iterable[int] | None = None) -> dict[str, float | None]:
        """Precision, recall and F1 of the detections at or above ``confidence`` (None where a
        ratio has nothing to count)."""
        hits = shown = signs = 0
        for img in self._subset(image_ids):
            on = img.shown(confidence)
            shown += int(on.sum())
            hits += int((img.classified.match.tp & on).sum())
            signs += len(img.gt_ids)
        p = hits / shown if shown else None
        r = hits / signs if signs else None
        f1 = None if p is None or r is None else (2 * p * r / (p + r) if p + r > 0 else 0.0)
        return {"P": _round(p), "R": _round(r), "F1": _round(f1)}

    def counts(self, confidence: float, image_ids: Iterable[int] | None = None,
               causes: Mapping[tuple[int, int], str] | None = None) -> dict[str, Any]:
        """``{"counts": {kind: n}, "missed_by_cause": {cause: n}}`` above ``confidence``; the
        causes (``(image_id, sign index) -> cause``, the rectified pipeline's diagnosis) only when given."""
        counts = dict.fromkeys(ERROR_KINDS, 0)
        by_cause: dict[str, int] = {}
        for img in self._subset(image_ids):
            on = img.shown(confidence)
            for kind, shown in zip(img.classified.kinds, on):
                if shown and kind is not DetectionKind.HIT:
                    counts[kind.value] += 1
            missed = np.flatnonzero(~img.found(confidence))
            counts[MISSED] += len(missed)
            if causes is not None:
                for k in missed:
                    cause = miss_cause(causes.get((img.image_id, int(k))))
                    by_cause[cause] = by_cause.get(cause, 0) + 1
        out: dict[str, Any] = {"counts": counts}
        if causes is not None:
            out["missed_by_cause"] = dict(sorted(by_cause.items()))
        return out

    def confusion(self, confidence: float, image_ids: Iterable[int] | None = None) -> np.ndarray:
        """(K, K + 2) counts above ``confidence`` in the layout of the module docstring, rows and
        columns in the order of the ground truth's categories."""
        at = {c: i for i, c in enumerate(self.categories)}
        k = len(self.categories)
        matrix = np.zeros((k, k + 2), np.int64)
        for img in self._subset(image_ids):
            on = img.shown(confidence)
            boxed = img.found(confidence)  # found, or boxed with another class
            for d in np.flatnonzero(on):
                kind = img.classified.kinds[d]
                pred = at[int(img.classes[d])]
                if kind in (DetectionKind.HIT, DetectionKind.CLASS):
                    matrix[at[int(img.gt_classes[img.classified.gt_of[d]])], pred] += 1
                    boxed[img.classified.gt_of[d]] = True
                else:
                    matrix[pred, k] += 1
            for j in np.flatnonzero(~boxed):
                matrix[at[int(img.gt_classes[j])], k + 1] += 1
        return matrix

    # ------------------------------------------------------------------ on the whole curve

    def has(self, kind: str) -> bool:
        """Whether fixing the errors of ``kind`` (:data:`ERROR_KINDS`) changes anything."""
        if kind == MISSED:
            return any(img.missed_outright().any() for img in self.images.values())
        return any(DetectionKind(kind) in img.classified.kinds for img in self.images.values())

    def curve(self, kinds: Iterable[str] = ()) -> Curve:
        """Every detection of the curve with the errors of ``kinds`` fixed, as :meth:`fixed` fixes
        them, ready for :meth:`Curve.ap50` over any subset of the images."""
        change = {DetectionKind(k) for k in kinds if k != MISSED}
        images, cats, scores, tps, order, signs = [], [], [], [], [], []
        for img in self.images.values():
            cls = img.classified
            keep = np.array([k not in change for k in cls.kinds], bool)
            cat, tp = img.classes.copy(), cls.match.tp.copy()
            best: dict[int, int] = {}  # as in fixed(): the best box on each unfound sign is fixed
            for d in np.flatnonzero(~keep):
                j = int(cls.gt_of[d])
                if cls.kinds[d] in _FIXED_BY_CHANGE and not cls.gt_found[j] and (
                        j not in best or img.scores[d] > img.scores[best[j]]):
                    best[j] = d
            for j, d in best.items():
                keep[d], tp[d], cat[d] = True, True, img.gt_classes[j]
            images.append(np.full(int(keep.sum()), img.image_id, np.int64))
            cats.append(cat[keep])
            scores.append(img.scores[keep])
            tps.append(tp[keep])
            order.append(img.results[keep])
            kept_signs = ~img.missed_outright() if MISSED in kinds else np.ones(len(img.gt_ids), bool)
            signs += [(img.image_id, int(c)) for c in img.gt_classes[kept_signs]]
        return Curve(np.concatenate(images), np.concatenate(cats), np.concatenate(scores),
                     np.concatenate(tps), np.concatenate(order), signs, self.categories)

    def fixed(self, kinds: Sequence[str]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """``(ground truth, results)`` with every error of ``kinds`` fixed as the module docstring
        says (the kinds of :data:`ERROR_KINDS`)."""
        change = {DetectionKind(k) for k in kinds if k != MISSED}
        drop: set[int] = set()
        relabel: dict[int, dict[str, Any]] = {}
        removed_gt: set[Any] = set()
        for img in self.images.values():
            cls = img.classified
            best: dict[int, int] = {}  # sign -> its best-scoring box to fix
            for d, kind in enumerate(cls.kinds):
                if kind not in change:
                    continue
                j = int(cls.gt_of[d])
                if kind in _FIXED_BY_CHANGE and not cls.gt_found[j] and (
                        j not in best or img.scores[d] > img.scores[best[j]]):
                    if j in best:
                        drop.add(int(img.results[best[j]]))
                    best[j] = d
                else:
                    drop.add(int(img.results[d]))
            anns = self.annotations[img.image_id]
            for j, d in best.items():
                r = int(img.results[d])
                if cls.kinds[d] is DetectionKind.CLASS:
                    relabel[r] = {"category_id": int(img.gt_classes[j])}
                else:
                    relabel[r] = {"bbox": list(anns[j]["bbox"])}
            if MISSED in kinds:
                removed_gt.update(img.gt_ids[j] for j in np.flatnonzero(img.missed_outright()))
        gt = {**self.gt, "annotations": [a for a in self.gt["annotations"] if a["id"] not in removed_gt]}
        results = [{**r, **relabel.get(k, {})} for k, r in enumerate(self.results) if k not in drop]
        return gt, results


def miss_cause(cause: str | None) -> str:
    """A missed sign's cause for the tables: the diagnosis's, or ``missed`` where none ran. A sign
    the diagnosis calls found (a box overlaps it by IoU ≥ 0.5) that the one-to-one match gave to
    another sign is one box for two signs: a merge loss."""
    if cause is None:
        return MISSED
    return "merge" if cause == "found" else cause


def _round(value: float | None) -> float | None:
    return None if value is None else round(float(value), 6)


def report_cells(groups: Mapping[str, Mapping[str, list[int]]]) -> dict[Any, list[int] | None]:
    """The cells of an :func:`error_report`, each to its image ids: ``None`` (every image) for the
    overall one, then ``(key, value)`` for each of the metadata ``groups``
    (:func:`hazviz.eval.coco.metadata_groups`)."""
    cells: dict[Any, list[int] | None] = {None: None}
    cells.update({(key, value): ids for key, values in groups.items() for value, ids in values.items()})
    return cells


@dataclass(frozen=True)
class FixedAP:
    """AP50 of every cell with every subset of the ``active`` error kinds fixed.

    Attributes:
        active: the kinds of :data:`ERROR_KINDS` with something to fix (a kind with nothing to fix
            costs nothing).
        ap: ``frozenset(fixed kinds) -> {cell: AP50}``, over every subset of ``active``.
    """

    active: tuple[str, ...]
    ap: Mapping[frozenset[str], Mapping[Any, float | None]]

    @classmethod
    def of(cls, judged: JudgedResults, cells: Mapping[Any, list[int] | None]) -> "FixedAP":
        active = tuple(k for k in ERROR_KINDS if judged.has(k))
        ap: dict[frozenset[str], dict[Any, float | None]] = {}
        for r in range(len(active) + 1):
            for fixed in itertools.combinations(active, r):
                curve = judged.curve(fixed)
                ap[frozenset(fixed)] = {c: curve.ap50(ids) for c, ids in cells.items()}
        return cls(active, ap)

    def at(self, fixed: frozenset[str], cell: Any) -> float | None:
        """AP50 of ``cell`` with the kinds ``fixed``."""
        value = self.ap[fixed][cell]
        # the missed signs removed, a group may hold no sign at all: nothing is left to lose
        return 1.0 if value is None and self.ap[frozenset()][cell] is not None else value

    def gain(self, with_kind: frozenset[str], without: frozenset[str], cell: Any) -> float | None:
        """The AP50 of ``cell`` that fixing ``with_kind`` adds over fixing ``without``."""
        a, b = self.at(with_kind, cell), self.at(without, cell)
        return None if a is None or b is None else a - b

    def share(self, kind: str, cell: Any) -> float | None:
        """The Shapley value of ``kind`` in ``cell``: the AP50 its fix adds, averaged over every
        order of fixing the active kinds (``kind`` must be one of them)."""
        others = [k for k in self.active if k != kind]
        n = len(self.active)
        total = 0.0
        for r in range(len(others) + 1):
            weight = math.factorial(r) * math.factorial(n - r - 1) / math.factorial(n)
            for rest in itertools.combinations(others, r):
                g = self.gain(frozenset(rest) | {kind}, frozenset(rest), cell)
                if g is None:
                    return None
                total += weight * g
        return total


def error_cell(judged: JudgedResults, fixed_ap: FixedAP, cell: Any, image_ids: list[int] | None,
               confidence: float, causes: Mapping[tuple[int, int], str] | None = None) -> dict[str, Any]:
    """One Cell of an :func:`error_report`: the counts of ``image_ids`` and the AP50 of ``cell``."""
    out = judged.counts(confidence, image_ids, causes)
    out["counts_at_floor"] = judged.counts(-np.inf, image_ids)["counts"]
    out["AP50"] = fixed_ap.ap[frozenset()][cell]
    none: frozenset[str] = frozenset()
    idle = None if out["AP50"] is None else 0.0
    active = fixed_ap.active
    out["dAP50"] = {k: _round(fixed_ap.gain(frozenset([k]), none, cell)) if k in active else idle
                    for k in ERROR_KINDS}
    out["AP50_share"] = {k: _round(fixed_ap.share(k, cell)) if k in active else idle for k in ERROR_KINDS}
    return out


def confusion_table(judged: JudgedResults, confidence: float) -> dict[str, Any]:
    """The ``"confusion"`` of an :func:`error_report`: class names, column names and the matrix."""
    names = [judged.category_names[c] for c in judged.categories]
    return {"classes": names, "columns": names + ["false positive", MISSED],
            "matrix": judged.confusion(confidence).tolist()}


def error_report(gt: Mapping[str, Any], results: Sequence[Mapping[str, Any]], confidence: float,
                 image_ids: Iterable[int] | None = None, causes: Mapping[tuple[int, int], str] | None = None,
                 judged: JudgedResults | None = None) -> dict[str, Any]:
    """The error breakdown of one mode, overall and per metadata group, and its confusion matrix::

        {"confidence": c, "overall": Cell, "by": {key: {value: Cell}},
         "confusion": {"classes": [name, ...], "columns": [name, ..., "false positive", "missed"],
                       "matrix": [[n, ...], ...]}}

    where a Cell is ``{"counts": {kind: n}, "counts_at_floor": {kind: n}, "missed_by_cause": {...},
    "AP50": ap, "dAP50": {kind: d}, "AP50_share": {kind: s}}``: counts above ``confidence`` and of
    every detection the results hold (``missed_by_cause`` only with ``causes``); on the whole curve,
    ``dAP50`` is TIDE's, AP50 with that kind alone fixed minus AP50. Those need not add up to
    1 − AP50: fixing two kinds together can gain more than fixing each alone (a hit ranked below
    boxes of both kinds climbs only when both go). ``AP50_share`` splits 1 − AP50 among the kinds
    (their Shapley values: the AP50 a kind's fix adds, averaged over every order of fixing them), so
    the shares add up to it. ``judged``: the results judged already (a :class:`JudgedResults` of
    the same ``gt`` and ``results``).
    """
    gt = normalize_gt(gt, image_ids)
    judged = judged or JudgedResults(gt, results)
    groups = metadata_groups(gt["images"])
    cells = report_cells(groups)
    fixed_ap = FixedAP.of(judged, cells)

    def cell(c: Any) -> dict[str, Any]:
        return error_cell(judged, fixed_ap, c, cells[c], confidence, causes)

    return {
        "confidence": confidence,
        "overall": cell(None),
        "by": {key: {value: cell((key, value)) for value in values} for key, values in groups.items()},
        "confusion": confusion_table(judged, confidence),
    }


def confusions(confusion: Mapping[str, Any], top: int = 10) -> list[tuple[str, str, int]]:
    """The largest off-diagonal cells of an :func:`error_report` confusion matrix: ``(sign's class,
    box's class, count)``, largest first."""
    names, matrix = confusion["classes"], np.asarray(confusion["matrix"], np.int64)
    cells = [(names[g], names[p], int(matrix[g, p])) for g in range(len(names)) for p in range(len(names))
             if g != p and matrix[g, p] > 0]
    return sorted(cells, key=lambda c: (-c[2], c[0], c[1]))[:top]
