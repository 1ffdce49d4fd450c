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
from hazviz.detect.boxes import Match, box_corners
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
        plane_ids: per plane of the frame, its identity over the sequence (its colour, see
            :class:`~hazviz.viz.plane_identity.PlaneTracker`); None: the plane's index.
    """

    has_gt: bool
    signs: int
    ours: Judged
    baseline: Judged
    causes: dict[int, str]
    view_order: tuple[int, ...]
    view_signs: tuple[int, ...]
    view_hits: tuple[int, ...]
    plane_ids: tuple[int, ...] | None = None

    def view_color(self, result: FrameResult, view: int) -> style.RGB:
        """View ``view``'s colour: its plane's, by the plane's identity."""
        return style.view_color(result, view, self.plane_ids)

    def tile_colors(self, result: FrameResult, tiles=None) -> list[style.RGB]:
        """One colour per tile (default every tile of ``result``): its view's."""
        return style.tile_colors(result, tiles, self.plane_ids)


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


def judge(result: FrameResult, diagnose: bool = True, plane_ids: tuple[int, ...] | None = None) -> Outcomes:
    """Judge ``result``'s detections and baseline, diagnose each sign we missed, order the views;
    ``plane_ids``: the frame's plane identities (:class:`~hazviz.viz.plane_identity.PlaneTracker`)."""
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
                    view_order(result, signs_per_view, hits_per_view), tuple(signs_per_view), tuple(hits_per_view),
                    plane_ids)


def view_order(result: FrameResult, signs_per_view, hits_per_view) -> tuple[int, ...]:
    """Views whose plane holds ground-truth signs first (most first), then those holding our
    detections, then the rest by plane size: a board comes before the wall behind it."""
    def key(j: int):
        plane = result.planes.planes[result.views[j].plane]
        return (-signs_per_view[j], -hits_per_view[j], -len(plane.inliers), j)

    return tuple(sorted(range(len(result.views)), key=key))


def meaningful_tiles(result: FrameResult, outcomes: Outcomes, limit: int) -> list:
    """At most ``limit`` tiles: those holding a detection first, then by the views' meaning (then
    by id): what a tile mosaic shows first when it cannot show every tile."""
    rank = {j: r for r, j in enumerate(outcomes.view_order)}
    dets = result.tile_detections

    def empty(t) -> bool:
        return dets is None or not len(dets[t.id])

    return sorted(result.tiles.tiles, key=lambda t: (empty(t), rank.get(t.view, len(rank)), t.id))[:limit]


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


HIT, FALSE_POSITIVE, MISSED, PLAIN = "hit", "false positive", "missed", "plain"  # what a label is about


@dataclass(frozen=True, eq=False)
class SignLabel:
    """One label on an image: a detection, a miss, or a sign that has both a hit and a false positive.

    Attributes:
        text: one line, e.g. ``"inhalation .50 hit · FP poison .55"``.
        box: (4,) ``x0, y0, x1, y1`` in original image px: the outlines it names.
        outcome: :data:`HIT`, :data:`FALSE_POSITIVE`, :data:`MISSED` or :data:`PLAIN` (no ground truth);
            a label naming a false positive is a false positive's.
    """

    text: str
    box: np.ndarray
    outcome: str

    @property
    def color(self) -> style.RGB:
        return {HIT: style.HIT, FALSE_POSITIVE: style.FALSE_POSITIVE, MISSED: style.MISSED}.get(self.outcome,
                                                                                               style.DETECTION)


def _bbox(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, np.float64).reshape(-1, 2)
    return np.concatenate([p.min(0), p.max(0)])


def detection_outlines(judged: Judged, quads: bool) -> np.ndarray:
    """(D, 4, 2) the outline of each detection: its back-projected quadrilateral, or its box."""
    d = judged.detections
    return np.asarray(d.quads, np.float64) if quads else box_corners(np.asarray(d.boxes, np.float64).reshape(-1, 4),
                                                                    np.float64)


def sign_labels(judged: Judged, outcomes: Outcomes, result: FrameResult, names: Mapping[int, str],
                labels: str = style.LABELS_ERRORS, causes: Mapping[int, str] | None = None,
                quads: bool = False) -> list[SignLabel]:
    """The labels of one method's outcomes, one per sign: a sign with a hit and a false positive
    gets one label naming both (``"inhalation .50 hit · FP poison .55"``), so two labels never
    fight over one sign; a false positive on no sign and a miss (where its ``causes`` entry is
    known) get their own. Which are shown follows ``labels`` (:func:`hazviz.viz.style.show_label`)."""
    d, frame = judged.detections, result.frame
    outlines = detection_outlines(judged, quads)
    has_gt = outcomes.has_gt
    out: list[SignLabel] = []
    by_sign: dict[int, list[int]] = {}
    for i in range(len(d)):
        if has_gt and not judged.match.tp[i] and int(judged.classified.gt_of[i]) >= 0:
            by_sign.setdefault(int(judged.classified.gt_of[i]), []).append(i)
    hit_of_sign = {int(judged.match.gt_of[i]): i for i in range(len(d)) if has_gt and judged.match.tp[i]}
    for i in range(len(d)):
        hit = bool(judged.match.tp[i]) if has_gt else None
        on_sign = int(judged.classified.gt_of[i]) if has_gt else -1
        if (hit is False and on_sign >= 0) or (hit and on_sign in by_sign):
            continue  # named by its sign's label below
        if style.show_label(hit is False, labels):
            out.append(SignLabel(judged.label(i, names), _bbox(outlines[i]),
                                 PLAIN if hit is None else HIT if hit else FALSE_POSITIVE))
    for sign, fps in by_sign.items():
        if not style.show_label(True, labels):
            continue
        found = hit_of_sign.get(sign)
        members = fps + ([found] if found is not None else [])
        box = _bbox(np.concatenate([outlines[i] for i in members]))
        if found is None:
            out += [SignLabel(judged.label(i, names), _bbox(outlines[i]), FALSE_POSITIVE) for i in fps]
            continue
        fp_texts = []
        for i in fps:
            kind = judged.classified.kinds[i]
            text = style.detection_label(names, int(d.classes[i]), float(d.scores[i]))
            if kind not in (DetectionKind.CLASS, DetectionKind.BOTH):
                text += f" {kind.value}"
            fp_texts.append(text)
        hit_text = style.detection_label(names, int(d.classes[found]), float(d.scores[found]))
        out.append(SignLabel(f"{hit_text} hit · FP {', '.join(fp_texts)}", box, FALSE_POSITIVE))
    if has_gt and causes is not None and style.show_label(True, labels):
        for k in np.flatnonzero(judged.missed):
            text = style.missed_label(names, int(frame.gt_classes[k]), causes.get(int(k)))
            out.append(SignLabel(text, np.asarray(frame.gt_boxes[k], np.float64).reshape(4), MISSED))
    return out


def badge_text(name: str, judged: Judged, outcomes: Outcomes) -> str:
    """``"ours 12 / 13 · 1 FP"``, ``"baseline 2 / 13"``; ``"ours 14 detections"`` without ground truth."""
    if not judged.ran:
        return f"{name}: did not run"
    if not outcomes.has_gt:
        return f"{name} {len(judged.detections)} detections"
    text = f"{name} {judged.hits} / {outcomes.signs}"
    return text + f" · {judged.false_positives} FP" if judged.false_positives else text


def change_line(before: Outcomes, after: Outcomes) -> str:
    """``"since last revision: +1 hit, −1 FP"``: how our counts moved from ``before`` to ``after``
    (the same frame under two parameter sets); ``"since last revision: no change"`` when they did
    not, ``""`` without ground truth to count by."""
    if not (before.has_gt and after.has_gt and before.ours.ran and after.ours.ran):
        return ""
    parts = []
    for name, d in (("hit", after.ours.hits - before.ours.hits),
                    ("FP", after.ours.false_positives - before.ours.false_positives)):
        if d:
            plural = "s" if name == "hit" and abs(d) != 1 else ""
            parts.append(f"{'+' if d > 0 else '−'}{abs(d)} {name}{plural}")
    return "since last revision: " + (", ".join(parts) if parts else "no change")
