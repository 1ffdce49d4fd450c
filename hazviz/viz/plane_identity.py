"""Which plane of a frame is which plane of the frames before it, so a board keeps its colour.

RANSAC numbers a frame's planes by size, so the board can be plane 0 in one frame and plane 1 in
the next. Every viewer colours a plane by its identity instead: a plane takes the identity of the
known plane with the nearest normal and offset, when that is near enough, and a fresh one otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

MAX_ANGLE_DEG = 20.0   # normals further apart than this are other planes
MAX_OFFSET_M = 0.3     # so are planes whose offsets differ by more than this
_OFFSET_PER_DEGREE = 0.02  # m of offset difference that weigh as much as one degree of angle


def match_planes(known: dict[int, tuple[np.ndarray, float]], planes: Sequence[tuple[np.ndarray, float]],
                 max_angle_deg: float = MAX_ANGLE_DEG, max_offset_m: float = MAX_OFFSET_M) -> tuple[int, ...]:
    """The identity of each of ``planes``: that of the nearest ``known`` plane, each used once, or a
    new one (the smallest integer no known plane holds).

    Args:
        known: identity -> ((3,) unit normal, offset d of ``n . x + d = 0``).
        planes: the frame's planes as ((3,) unit normal, offset) pairs.

    Returns:
        one identity per plane, all different.
    """
    candidates = []
    for k, (n, d) in enumerate(planes):
        for ident, (kn, kd) in known.items():
            angle = float(np.degrees(np.arccos(np.clip(np.dot(n, kn), -1.0, 1.0))))
            offset = abs(float(d) - float(kd))
            if angle <= max_angle_deg and offset <= max_offset_m:
                candidates.append((angle + offset / _OFFSET_PER_DEGREE, k, ident))
    ids: dict[int, int] = {}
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

    def identify(self, planes: Sequence) -> tuple[int, ...]:
        """The identities of a frame's :class:`~hazviz.geometry.planes.Plane` list, remembered for the next."""
        pairs = [(np.asarray(p.normal, np.float64), float(p.offset)) for p in planes]
        ids = match_planes(self.known, pairs)
        for ident, pair in zip(ids, pairs):
            self.known[ident] = pair
        return ids
