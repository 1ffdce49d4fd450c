"""Pairing of colour and depth streams by timestamp, the way TUM's ``associate.py`` does it.

Each colour frame is paired with the nearest depth frame within a tolerance; every candidate
pair is ranked by its time difference and accepted greedily while neither side is taken, so a
depth frame is used at most once. Colour frames without a partner are dropped and counted,
never silently: ``hazviz info`` prints the count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_TOLERANCE_S = 0.02  # associate.py's --max_difference


@dataclass(frozen=True)
class Association:
    """Colour/depth pairs in colour order.

    Attributes:
        color: (N,) int64 indices into the colour stamps.
        depth: (N,) int64 indices into the depth stamps.
        offsets_s: (N,) float64 depth stamp - colour stamp, seconds.
        colors: how many colour frames there were; depths: how many depth frames.
        tolerance_s: the tolerance used.
    """

    color: np.ndarray
    depth: np.ndarray
    offsets_s: np.ndarray
    colors: int
    depths: int
    tolerance_s: float

    @property
    def dropped(self) -> int:
        """Colour frames with no depth within the tolerance."""
        return self.colors - len(self.color)

    def describe(self) -> str:
        """One line for ``hazviz info``."""
        if not len(self.color):
            return f"no colour frame has a depth frame within {self.tolerance_s * 1e3:g} ms"
        off = np.abs(self.offsets_s) * 1e3
        return (f"{len(self.color)} of {self.colors} colour frames paired with one of {self.depths} depth frames "
                f"within {self.tolerance_s * 1e3:g} ms ({self.dropped} dropped; |offset| median {np.median(off):.1f} ms, "
                f"max {off.max():.1f} ms)")


def associate(color_stamps: np.ndarray, depth_stamps: np.ndarray, tolerance_s: float = DEFAULT_TOLERANCE_S) -> Association:
    """Pair (N,) colour stamps with (M,) depth stamps (seconds, any order) within ``tolerance_s``."""
    c = np.asarray(color_stamps, np.float64)
    d = np.asarray(depth_stamps, np.float64)
    if tolerance_s < 0:
        raise ValueError(f"tolerance {tolerance_s} s must be >= 0")
    ci, di = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(c) and len(d):
        order = np.argsort(d, kind="stable")
        ds = d[order]
        # Only the two depth neighbours of a colour stamp can be its nearest; other pairs within
        # the tolerance can matter once those are taken, so gather every depth within reach.
        lo = np.searchsorted(ds, c - tolerance_s, side="left")
        hi = np.searchsorted(ds, c + tolerance_s, side="right")
        counts = hi - lo
        ci = np.repeat(np.arange(len(c)), counts)
        di_sorted = np.concatenate([np.arange(a, b) for a, b in zip(lo, hi)]) if counts.sum() else np.zeros(0, np.int64)
        di = order[di_sorted.astype(np.int64)] if len(di_sorted) else np.zeros(0, np.int64)
    diff = np.abs(d[di] - c[ci]) if len(ci) else np.zeros(0)
    taken_c, taken_d = np.zeros(len(c), bool), np.zeros(len(d), bool)
    pairs: list[tuple[int, int]] = []
    for k in np.lexsort((ci, diff)):
        a, b = ci[k], di[k]
        if not taken_c[a] and not taken_d[b]:
            taken_c[a] = taken_d[b] = True
            pairs.append((int(a), int(b)))
    pairs.sort()
    pc = np.array([p[0] for p in pairs], np.int64)
    pd = np.array([p[1] for p in pairs], np.int64)
    offsets = d[pd] - c[pc] if len(pc) else np.zeros(0)
    return Association(pc, pd, offsets, len(c), len(d), float(tolerance_s))
