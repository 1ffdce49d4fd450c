"""What a frame's result means, for every viewer: hits, false positives and their kinds, misses and
their causes, the views (and tiles) in order of meaning, and the before/after caption.

The rerun recording, the viser panel and ``hazviz export`` all judge with :func:`judge`, so the
three never disagree on what counts as a hit. Each viewer judges a result once and hands the
:class:`Outcomes` to its drawing code (``outcomes=`` arguments); the panel judges without the
miss diagnosis, which it does not show.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from hazviz.detect import Detections
from hazviz.detect.boxes import Match
from hazviz.detect.diagnose import ClassifiedDetections, DetectionKind, classify_detections, diagnose_result, sign_plane
from hazviz.pipeline import FrameResult
from hazviz.viz import style


@dataclass(frozen=True, eq=False)
class Judged:
    """One method's detections judged against the frame's ground truth.

    Attributes:
        detections: the detections (empty when the method did not run).
        classified: the greedy per-frame match and what each false positive is
            (see :func:`hazviz.detect.diagnose.classify_detections`).
        gt_classes: (M,) the category ids of the frame's signs.
        ran: False when the method has no detections at all (no detector, or not asked for).
        has_gt: the frame is annotated: without that, no detection is judged a false positive.
    """

    detections: Detections
    classified: ClassifiedDetections
    gt_classes: np.ndarray
    ran: bool
    has_gt: bool = True

    @property
    def match(self) -> Match:
        return self.classified.match

    @property
    def hits(self) -> int:
        return int(self.match.tp.sum())

    @property
    def false_positives(self) -> int:
        return int((~self.match.tp).sum())

    @property
    def missed(self) -> np.ndarray:
        """(M,) bool: ground-truth signs no detection matched."""
        return ~self.match.gt_matched

    def _sign_label(self, i: int, names: Mapping[int, str]) -> str:
        return style.class_label(names, int(self.gt_classes[self.classified.gt_of[i]]))

    def kind_text(self, i: int, names: Mapping[int, str]) -> str:
        """What false positive ``i`` is: ``"poison → inhalation"`` (the sign's class, then the box's),
        ``"duplicate"``, ``"background"``; "" for a hit."""
        kind = self.classified.kinds[i]
        if kind is DetectionKind.HIT:
            return ""
        if kind in (DetectionKind.CLASS, DetectionKind.BOTH):
            text = f"{self._sign_label(i, names)} → {style.class_label(names, int(self.detections.classes[i]))}"
            return text if kind is DetectionKind.CLASS else f"{text}, {DetectionKind.LOCALISATION.value}"
        return kind.value

    def label(self, i: int, names: Mapping[int, str]) -> str:
        """Detection ``i``'s label: ``"flammable .87"``, and for a false positive with its kind:
        ``"poison → inhalation .62"``, ``"flammable .40 duplicate"``."""
        kind = self.classified.kinds[i]
        text = style.detection_label(names, int(self.detections.classes[i]), float(self.detections.scores[i]))
        if kind is DetectionKind.HIT or not self.has_gt:
            return text
        if kind in (DetectionKind.CLASS, DetectionKind.BOTH):
            text = f"{self._sign_label(i, names)} → {text}"
            return text if kind is DetectionKind.CLASS else f"{text}, {DetectionKind.LOCALISATION.value}"
        return f"{text} {kind.value}"


@dataclass(frozen=True, eq=False)
class Outcomes:
    """The meaning of one FrameResult.

    Attributes:
        has_gt: the frame is annotated (possibly with zero signs).
        signs: number of ground-truth signs.
        ours: the rectified pipeline's detections, judged.
        baseline: the raw-image baseline's detections, judged.
        causes: ground-truth index -> why the rectified pipeline missed it (from the diagnosis).
        view_order: view indices, most meaningful first (see :func:`view_order`).
        view_signs: per view, how many ground-truth signs lie on its plane.
        view_hits: per view, how many of our detections came from its tiles.
    """

    has_gt: bool
    signs: int
    ours: Judged
    baseline: Judged
    causes: dict[int, str]
    view_order: tuple[int, ...]
    view_signs: tuple[int, ...]
    view_hits: tuple[int, ...]


def _judge(dets: Detections | None, result: FrameResult, has_gt: bool) -> Judged:
    frame = result.frame
    d = dets if dets is not None else Detections.empty()
    classified = classify_detections(d.boxes, d.scores, d.classes, frame.gt_boxes, frame.gt_classes)
    return Judged(d, classified, np.asarray(frame.gt_classes, np.int64).reshape(-1), dets is not None, has_gt)


def _gt_outline(result: FrameResult, k: int) -> np.ndarray:
    frame = result.frame
    if k < len(frame.gt_polygons) and len(frame.gt_polygons[k]):
        return np.asarray(frame.gt_polygons[k], np.float64)
    x0, y0, x1, y1 = (float(v) for v in frame.gt_boxes[k])
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def judge(result: FrameResult, diagnose: bool = True) -> Outcomes:
    """Judge ``result``'s detections and baseline, diagnose each sign we missed, order the views."""
    frame = result.frame
    has_gt = len(frame.gt_boxes) > 0 or frame.image_id is not None
    ours, baseline = _judge(result.detections, result, has_gt), _judge(result.baseline, result, has_gt)
    causes: dict[int, str] = {}
    if diagnose and ours.ran and has_gt and ours.missed.any():
        for rec in diagnose_result(result, signs=set(np.flatnonzero(ours.missed).tolist())):
            causes[int(rec["sign"])] = rec["cause"]
    plane_of_view = [v.plane for v in result.views]
    signs_per_view = [0] * len(result.views)
    for k in range(len(frame.gt_boxes)):
        plane = sign_plane(result, _gt_outline(result, k))
        if plane is not None and plane in plane_of_view:
            signs_per_view[plane_of_view.index(plane)] += 1
    hits_per_view = [0] * len(result.views)
    # detections name the detector input they came from: a tile, or with dense tiles a region
    sources = result.regions if result.regions is not None else result.tiles
    tile_view = {t.id: t.view for t in sources.tiles}
    for tile in ours.detections.tiles:
        v = tile_view.get(int(tile), -1)
        if v >= 0:
            hits_per_view[v] += 1
    return Outcomes(has_gt, len(frame.gt_boxes), ours, baseline, causes,
                    view_order(result, signs_per_view, hits_per_view), tuple(signs_per_view), tuple(hits_per_view))


def view_order(result: FrameResult, signs_per_view, hits_per_view) -> tuple[int, ...]:
    """Views whose plane holds ground-truth signs first (most first), then those holding our
    detections, then the rest by plane size: a board comes before the wall behind it."""
    def key(j: int):
        plane = result.planes.planes[result.views[j].plane]
        return (-signs_per_view[j], -hits_per_view[j], -len(plane.inliers), j)

    return tuple(sorted(range(len(result.views)), key=key))


def meaningful_tiles(result: FrameResult, outcomes: Outcomes, limit: int) -> list:
    """At most ``limit`` tiles, those of the most meaningful views first (then by id): what a tile
    mosaic shows when it cannot show every tile."""
    rank = {j: r for r, j in enumerate(outcomes.view_order)}
    return sorted(result.tiles.tiles, key=lambda t: (rank.get(t.view, len(rank)), t.id))[:limit]


def caption(result: FrameResult, outcomes: Outcomes) -> str:
    """``"60° · 1.5 m · baseline 3/13 · ours 13/13 · 1 FP"``: the before/after line of a frame."""
    meta = result.frame.meta
    parts = []
    if meta.get("angle_deg") is not None:
        parts.append(f"{float(meta['angle_deg']):g}°")
    if meta.get("distance_m") is not None:
        parts.append(f"{float(meta['distance_m']):g} m")
    if outcomes.has_gt:
        for name, judged in (("baseline", outcomes.baseline), ("ours", outcomes.ours)):
            if judged.ran:
                text = f"{name} {judged.hits}/{outcomes.signs}"
                if judged.false_positives:
                    text += f" · {judged.false_positives} FP"
                parts.append(text)
    else:
        for name, judged in (("baseline", outcomes.baseline), ("ours", outcomes.ours)):
            if judged.ran:
                parts.append(f"{name} {len(judged.detections)} detections")
    return " · ".join(parts) if parts else result.frame.stem


def counts_line(outcomes: Outcomes, names: Mapping[int, str] | None = None) -> str:
    """``"11 hits · 2 FP (poison → inhalation, background) · 2 missed"`` for our detections (or the
    detection count without ground truth); ``names``: category id -> name for the kinds (default
    the hazmat classes)."""
    ours = outcomes.ours
    if not ours.ran:
        return "no detector"
    if not outcomes.has_gt:
        return f"{len(ours.detections)} detections"
    fp = f"{ours.false_positives} FP"
    kinds = [ours.kind_text(i, names or style.class_names()) for i in np.flatnonzero(~ours.match.tp)]
    if kinds:
        counted = {k: kinds.count(k) for k in dict.fromkeys(kinds)}
        fp += " (" + ", ".join(k if n == 1 else f"{n} {k}" for k, n in counted.items()) + ")"
    return f"{ours.hits} hit{'s' if ours.hits != 1 else ''} · {fp} · {int(ours.missed.sum())} missed"
