"""Which plane of a frame is which plane of the frames before it, so a board keeps its colour.

RANSAC numbers a frame's planes by size, so the board can be plane 0 in one frame and plane 1 in
the next. Every viewer colours a plane by its identity instead: the plane holding the signs (the
board) takes the identity the board had before, however far it turned; every other plane takes
the identity of the known plane with the nearest normal and offset, when that is near enough,
and a fresh one otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

MAX_ANGLE_DEG = 20.0   # normals further apart than this are other planes
MAX_OFFSET_M = 0.3     # so are planes whose offsets differ by more than this
_OFFSET_PER_DEGREE = 0.02  # m of offset difference that weigh as much as one degree of angle


def match_planes(known: dict[int, tuple[np.ndarray, float]], planes: Sequence[tuple[np.ndarray, float]],
                 max_angle_deg: float = MAX_ANGLE_DEG, max_offset_m: float = MAX_OFFSET_M,
                 fixed: dict[int, int] | None = None) -> tuple[int, ...]:
    """The identity of each of ``planes``: that of the nearest ``known`` plane, each used once, or a
    new one (the smallest integer no known plane holds).

    Args:
        known: identity -> ((3,) unit normal, offset d of ``n . x + d = 0``).
        planes: the frame's planes as ((3,) unit normal, offset) pairs.
        fixed: plane index -> identity decided already (the board's).

    Returns:
        one identity per plane, all different.
    """
    ids: dict[int, int] = dict(fixed or {})
    candidates = []
    for k, (n, d) in enumerate(planes):
        if k in ids:
            continue
        for ident, (kn, kd) in known.items():
            angle = float(np.degrees(np.arccos(np.clip(np.dot(n, kn), -1.0, 1.0))))
            offset = abs(float(d) - float(kd))
            if angle <= max_angle_deg and offset <= max_offset_m:
                candidates.append((angle + offset / _OFFSET_PER_DEGREE, k, ident))
    for _, k, ident in sorted(candidates):
        if k not in ids and ident not in ids.values():
            ids[k] = ident
    taken = set(known) | set(ids.values())
    fresh = (i for i in range(len(known) + len(planes) + 1) if i not in taken)
    return tuple(ids[k] if k in ids else next(fresh) for k in range(len(planes)))


@dataclass
class PlaneTracker:
    """The planes a sequence has shown so far, by identity (each at its latest normal and offset).

    One tracker per recording or export: :meth:`identify` each frame's planes in order.
    """

    known: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)
    board: int | None = None  # the identity of the plane that held the signs

    def identify(self, planes: Sequence, board: int | None = None) -> tuple[int, ...]:
        """The identities of a frame's :class:`~hazviz.geometry.planes.Plane` list, remembered for
        the next; ``board``: the index of the plane holding the signs, if any."""
        pairs = [(np.asarray(p.normal, np.float64), float(p.offset)) for p in planes]
        fixed = {board: self.board} if board is not None and self.board is not None else None
        ids = match_planes(self.known, pairs, fixed=fixed)
        if board is not None:
            self.board = ids[board]
        for ident, pair in zip(ids, pairs):
            self.known[ident] = pair
        return ids


def board_plane(result, outcomes) -> int | None:
    """The index of the plane holding the most signs of a judged FrameResult (by ground truth, else
    by our detections); None when no view's plane holds any."""
    for counts in (outcomes.view_signs, outcomes.view_hits):
        if counts and max(counts) > 0:
            return int(result.views[int(np.argmax(counts))].plane)
    return None
