"""What a user does to one frame's proposals and labels, as pure state changes on a :class:`LabelStore`.

A frame shows the pipeline's detections as *proposals* and the store's *labels*. A proposal is
pending until it is accepted (it becomes a label) or rejected (hidden for this session); one that
overlaps a label (IoU >= :data:`SAME_SIGN_IOU`, any class) is that label's and is not shown
again. Every action that changes a frame settles it (marks it labelled) and is written by the
store at once; :meth:`Session.undo` takes back the last change of any frame.

Boxes are given and shown in the coordinates of a :class:`View`: a rectified view of a plane (its
homography maps camera pixels to it) or the camera image itself.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hazviz.data.frame import CLASS_NAMES
from hazviz.detect.boxes import match_to_ground_truth
from hazviz.labelling.outline import (box_outline, coco_bbox, nudged, outline_box, outline_from_view_box,
                                      outline_iou, view_box)
from hazviz.labelling.store import FrameLabels, Label, LabelStore

SAME_SIGN_IOU = 0.5   # a proposal this close to a label is that label's sign
SAME_PROPOSAL_IOU = 0.9  # a rejected proposal stays rejected when the pipeline gives it again
MIN_BOX_PX = 4.0      # a drawn box smaller than this (a stray click-drag) is ignored


@dataclass(frozen=True, eq=False)
class Proposal:
    """One detection offered as a label.

    Attributes:
        category: its class id.
        score: the detector's score.
        outline: (4, 2) float64 tips in camera pixels.
        view: index of the view whose tile found it; None for none.
    """

    category: int
    score: float
    outline: np.ndarray
    view: int | None = None


@dataclass(frozen=True, eq=False)
class View:
    """Where boxes are drawn: ``H`` (3, 3) maps camera pixels to this view's pixels; None for the
    camera image. ``size`` is (width, height); ``name`` what the panel calls it."""

    name: str
    H: np.ndarray | None
    size: tuple[int, int]


@dataclass(frozen=True)
class Selected:
    """The box the keys act on: a label or a pending proposal, by index."""

    kind: str  # "label" or "proposal"
    index: int


@dataclass(frozen=True)
class _Undo:
    frame: int
    labels: FrameLabels
    rejected: tuple[np.ndarray, ...]


class Session:
    """The annotation state of the frame on screen, over a :class:`LabelStore`.

    Every action returns one line for the panel saying what it did (or why it did nothing).
    """

    def __init__(self, store: LabelStore, frame: int = 0):
        self.store = store
        self.frame = int(frame)
        self.proposals: tuple[Proposal, ...] = ()
        self.selected: Selected | None = None
        self.draw_class = 1  # the class a new box starts with: the last one chosen
        self._rejected: dict[int, tuple[np.ndarray, ...]] = {}
        self._undo: list[_Undo] = []

    # ---- what is on screen -----------------------------------------------------------------------
    def show(self, frame: int, proposals: tuple[Proposal, ...]) -> None:
        """The frame on screen and its proposals (the pipeline's result for it)."""
        if frame != self.frame:
            self.selected = None
        self.frame, self.proposals = int(frame), tuple(proposals)
        if self.selected is not None and self.selected.kind == "proposal" and self.selected.index not in self.pending():
            self.selected = None

    @property
    def labels(self) -> FrameLabels:
        return self.store[self.frame]

    def pending(self) -> list[int]:
        """Indices of the proposals still to decide: not a label's sign, not rejected."""
        labels, rejected = self.labels.labels, self._rejected.get(self.frame, ())
        return [i for i, p in enumerate(self.proposals)
                if not any(outline_iou(p.outline, lab.outline) >= SAME_SIGN_IOU for lab in labels)
                and not any(outline_iou(p.outline, r) >= SAME_PROPOSAL_IOU for r in rejected)]

    def boxes(self, view: View) -> list[tuple[Selected, np.ndarray]]:
        """Every label and pending proposal that ``view`` shows, with its (4,) box in view pixels."""
        out = []
        for i, lab in enumerate(self.labels.labels):
            box = view_box(view.H, lab.outline)
            if box is not None:
                out.append((Selected("label", i), box))
        for i in self.pending():
            box = view_box(view.H, self.proposals[i].outline)
            if box is not None:
                out.append((Selected("proposal", i), box))
        return out

    def judged(self) -> tuple[int, int, int] | None:
        """(hits, false positives, missed) of all the proposals against the frame's labels, matched
        as the viewers match a result against ground truth; None while the frame is not labelled."""
        labels = self.labels
        if not labels.labelled:
            return None
        lab_boxes = np.array([outline_box(lab.outline) for lab in labels.labels]).reshape(-1, 4)
        boxes = np.array([outline_box(p.outline) for p in self.proposals]).reshape(-1, 4)
        m = match_to_ground_truth(boxes, [p.score for p in self.proposals], [p.category for p in self.proposals],
                                  lab_boxes, [lab.category for lab in labels.labels])
        return int(m.tp.sum()), int((~m.tp).sum()), int((~m.gt_matched).sum())

    def progress(self) -> str:
        return f"frames labelled {self.store.labelled} / {len(self.store)}"

    # ---- selecting -------------------------------------------------------------------------------
    def select_at(self, view: View, point: tuple[float, float]) -> str:
        """Select the smallest box of ``view`` under ``point`` (view pixels); nothing there clears it."""
        x, y = point
        under = [(float((b[2] - b[0]) * (b[3] - b[1])), s) for s, b in self.boxes(view)
                 if b[0] <= x <= b[2] and b[1] <= y <= b[3]]
        self.selected = min(under, key=lambda t: t[0])[1] if under else None
        return self.describe_selected() if self.selected else "nothing selected"

    def select_next(self, view: View, step: int = 1) -> str:
        """Select the next (``step`` 1) or previous (-1) box of ``view``, left to right."""
        shown = sorted(self.boxes(view), key=lambda t: (float(t[1][0]), float(t[1][1])))
        if not shown:
            self.selected = None
            return "no box in this view"
        keys = [s for s, _ in shown]
        at = keys.index(self.selected) if self.selected in keys else (-1 if step > 0 else 0)
        self.selected = keys[(at + step) % len(keys)]
        return self.describe_selected()

    def describe_selected(self) -> str:
        s = self.selected
        if s is None:
            return "nothing selected"
        if s.kind == "label":
            return f"label {s.index + 1}: {CLASS_NAMES.get(self.labels.labels[s.index].category, '?')}"
        p = self.proposals[s.index]
        return f"proposal: {CLASS_NAMES.get(p.category, '?')} {p.score:.2f}"

    # ---- changing --------------------------------------------------------------------------------
    def _change(self, labels: FrameLabels, rejected: tuple[np.ndarray, ...] | None = None) -> None:
        self._undo.append(_Undo(self.frame, self.labels, self._rejected.get(self.frame, ())))
        if rejected is not None:
            self._rejected[self.frame] = rejected
        self.store.set(self.frame, labels)

    def _with(self, labels: tuple[Label, ...]) -> FrameLabels:
        return replace(self.labels, labelled=True, labels=labels)

    def accept_all(self) -> str:
        """Accept every pending proposal and mark the frame labelled (also a frame with none: an
        empty frame is ground truth too)."""
        pending = self.pending()
        new = tuple(Label(self.proposals[i].category, self.proposals[i].outline, "proposal") for i in pending)
        if not new and self.labels.labelled:
            return "nothing to accept; the frame is labelled"
        self._change(self._with(self.labels.labels + new))
        self.selected = None
        return f"accepted {len(new)} proposal{'s' * (len(new) != 1)}; frame labelled"

    def accept(self) -> str:
        s = self.selected
        if s is None or s.kind != "proposal":
            return "select a proposal to accept"
        p = self.proposals[s.index]
        self._change(self._with(self.labels.labels + (Label(p.category, p.outline, "proposal"),)))
        self.selected = Selected("label", len(self.labels.labels) - 1)
        return f"accepted {CLASS_NAMES.get(p.category, '?')}"

    def delete(self) -> str:
        """Reject the selected proposal, or delete the selected label."""
        s = self.selected
        if s is None:
            return "select a box to delete"
        if s.kind == "proposal":
            p = self.proposals[s.index]
            self._change(self._with(self.labels.labels), self._rejected.get(self.frame, ()) + (p.outline,))
            self.selected = None
            return f"rejected {CLASS_NAMES.get(p.category, '?')} {p.score:.2f}"
        labels = self.labels.labels
        gone = labels[s.index]
        # the proposal of a deleted label's sign is rejected with it, or it would come back as pending
        matching = tuple(p.outline for p in self.proposals if outline_iou(p.outline, gone.outline) >= SAME_SIGN_IOU)
        self._change(self._with(labels[:s.index] + labels[s.index + 1:]), self._rejected.get(self.frame, ()) + matching)
        self.selected = None
        return f"deleted {CLASS_NAMES.get(gone.category, '?')}"

    def set_class(self, category: int) -> str:
        """Give the selected box class ``category`` (a proposal is accepted with it); with nothing
        selected, the class the next drawn box starts with."""
        if category not in CLASS_NAMES:
            return f"no class {category}"
        self.draw_class = int(category)
        name = CLASS_NAMES[category]
        s = self.selected
        if s is None:
            return f"new boxes: {name}"
        labels = self.labels.labels
        if s.kind == "proposal":
            p = self.proposals[s.index]
            self._change(self._with(labels + (Label(category, p.outline, "proposal"),)))
            self.selected = Selected("label", len(labels))
            return f"accepted as {name}"
        self._change(self._with(labels[:s.index] + (replace(labels[s.index], category=int(category)),)
                                + labels[s.index + 1:]))
        return f"label {s.index + 1}: {name}"

    def nudge(self, view: View, delta: tuple[float, float, float, float]) -> str:
        """Move or resize the selected box by ``delta`` = (dx0, dy0, dx1, dy1) pixels of ``view``
        (a proposal is accepted as moved)."""
        s = self.selected
        if s is None:
            return "select a box to nudge"
        labels = self.labels.labels
        origin = "camera" if view.H is None else "view"
        if s.kind == "proposal":
            p = self.proposals[s.index]
            self._change(self._with(labels + (Label(p.category, nudged(p.outline, view.H, delta), origin),)))
            self.selected = Selected("label", len(labels))
        else:
            lab = labels[s.index]
            self._change(self._with(labels[:s.index] + (replace(lab, outline=nudged(lab.outline, view.H, delta),
                                                                origin=origin),) + labels[s.index + 1:]))
        return "nudged"

    def draw(self, view: View, box: tuple[float, float, float, float]) -> str:
        """A new label from a box drawn in ``view`` (view pixels), of class :attr:`draw_class`; it is
        selected, so a class key gives it its class."""
        box_arr = np.asarray(box, np.float64)
        x0, y0, x1, y1 = np.minimum(box_arr[:2], box_arr[2:]).tolist() + np.maximum(box_arr[:2], box_arr[2:]).tolist()
        if x1 - x0 < MIN_BOX_PX or y1 - y0 < MIN_BOX_PX:
            return "box too small; drag around the whole sign"
        box_arr = np.array([x0, y0, x1, y1])
        outline = box_outline(box_arr) if view.H is None else outline_from_view_box(view.H, box_arr)
        if not np.isfinite(outline).all() or coco_bbox(outline, self.store.size) is None:
            return "that box is not inside the camera image"
        labels = self.labels.labels
        self._change(self._with(labels + (Label(self.draw_class, outline, "camera" if view.H is None else "view"),)))
        self.selected = Selected("label", len(labels))
        return f"new {CLASS_NAMES[self.draw_class]} box in {view.name}: press its class key to change it"

    def toggle_labelled(self) -> str:
        """Mark the frame labelled (seen, whatever it holds) or, when it holds no label, not labelled."""
        if self.labels.labelled and self.labels.labels:
            return "this frame holds labels, so it is labelled; delete them first"
        self._change(replace(self.labels, labelled=not self.labels.labelled))
        return "frame labelled" if self.labels.labelled else "frame not labelled"

    def undo(self) -> tuple[str, int | None]:
        """Take back the last change; (what it said, the frame it changed) or (why not, None)."""
        if not self._undo:
            return "nothing to undo", None
        last = self._undo.pop()
        self._rejected[last.frame] = last.rejected
        self.store.set(last.frame, last.labels)
        if last.frame == self.frame:
            self.selected = None
        return f"undone on frame {self.store.slots[last.frame].stem}", last.frame
