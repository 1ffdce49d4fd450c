"""Is a source's depth registered to its colour? Depth edges matched against colour edges.

Every stage reads depth pixel (u, v) as the depth of colour pixel (u, v). Sources that register
depth themselves (RealSense recordings, the live camera, aligned bag topics) or promise it (TUM,
the folder layout) can still hand over depth from the depth camera's own viewpoint: a bag's raw
depth topic of the colour image's size, a folder exported without registration. Then every
surface's depth sits some pixels beside its colour (a Kinect's two cameras are 2.5 cm apart: about
15 px at 1 m) and planes take in the wrong pixels.

:func:`registration_check` finds the shift that brings the depth's edges (occlusion boundaries and
the borders of large holes) onto the colour's edges (chamfer matching). A scene without edges the
two images share (a bare wall corner) cannot be judged, and the check says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

MAX_SHIFT_PX = 24  # largest horizontal shift searched (vertical: half of it)
TRUNCATE_PX = 10.0  # an edge farther than this from any colour edge counts this far
MIN_EDGES = 300  # depth-edge pixels a frame needs to be judged
MIN_REGION_PX = 400  # valid-depth regions and holes smaller than this are noise, not edges
MAX_EDGE_SAMPLES = 4000
REGISTERED_PX = 2  # a best shift this small means registered
MIN_GAIN = 1.15  # the best shift must fit this much better than no shift to be believed
GOOD_FIT = 0.3  # and its mean edge distance be at most this share of TRUNCATE_PX
SHARP = 0.6  # and at most this share of the median over all shifts tried: a clear minimum, not a lucky one
COARSE_STEP = 3  # px between the shifts of the first search


@dataclass(frozen=True)
class RegistrationCheck:
    """Where depth edges fit colour edges best.

    Attributes:
        shift: (dx, dy) pixels to move the depth by so that its edges meet the colour's; None when
            the frames could not be judged.
        frames: frames judged (of those looked at: ``looked``).
        looked: frames looked at.
    """

    shift: tuple[int, int] | None
    frames: int
    looked: int

    @property
    def registered(self) -> bool | None:
        """True/False when judged, None when not."""
        if self.shift is None:
            return None
        return max(abs(self.shift[0]), abs(self.shift[1])) <= REGISTERED_PX

    def describe(self) -> str:
        if self.shift is None:
            return (f"not judged: too few edges that depth and colour share in {self.looked} sampled "
                    f"frame{'s' if self.looked != 1 else ''} (a bare scene)")
        dx, dy = self.shift
        if self.registered:
            return f"depth edges meet colour edges within {REGISTERED_PX} px ({self.frames} of {self.looked} frames judged)"
        return (f"depth edges meet colour edges only {dx:+d}, {dy:+d} px away ({self.frames} of {self.looked} frames): "
                f"the depth looks NOT registered to colour; register it (or choose the aligned depth topic)")


def frame_shift(rgb: np.ndarray, depth: np.ndarray) -> tuple[int, int] | None:
    """(dx, dy) shift of ``depth`` (H, W) float32 metres that best lays its edges on those of
    ``rgb`` (H, W, 3) uint8, or None when the frame has too few edges or no clear best."""
    h, w = depth.shape
    ys, xs = np.nonzero(depth_edges(depth))
    m = MAX_SHIFT_PX
    inside = (xs >= m) & (xs < w - m) & (ys >= m // 2) & (ys < h - m // 2)
    ys, xs = ys[inside], xs[inside]
    if len(xs) < MIN_EDGES:
        return None
    pick = np.linspace(0, len(xs) - 1, min(len(xs), MAX_EDGE_SAMPLES)).astype(np.int64)
    ys, xs = ys[pick], xs[pick]
    grey = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (5, 5), 1.2)
    far = np.minimum(cv2.distanceTransform((cv2.Canny(grey, 20, 60) == 0).astype(np.uint8), cv2.DIST_L2, 3),
                     TRUNCATE_PX)
    cost: dict[tuple[int, int], float] = {}

    def search(dxs, dys) -> tuple[int, int]:
        for dy in dys:
            for dx in dxs:
                if (dx, dy) not in cost and abs(dx) <= m and abs(dy) <= m // 2:
                    cost[(dx, dy)] = float(far[ys + dy, xs + dx].mean())
        return min(cost, key=cost.get)

    # coarse (every COARSE_STEP px; the truncated distance is smooth over a few px), then around the best
    coarse = search(range(-m, m + 1, COARSE_STEP), range(-(m // 2), m // 2 + 1, COARSE_STEP))
    best = search(range(coarse[0] - COARSE_STEP, coarse[0] + COARSE_STEP + 1),
                  range(coarse[1] - COARSE_STEP, coarse[1] + COARSE_STEP + 1))
    search([0], [0])
    at_edge = abs(best[0]) == m or abs(best[1]) == m // 2
    vague = cost[best] > min(GOOD_FIT * TRUNCATE_PX, SHARP * float(np.median(list(cost.values()))))
    unclear = max(map(abs, best)) > REGISTERED_PX and cost[(0, 0)] < MIN_GAIN * cost[best]
    return None if at_edge or vague or unclear else best


def depth_edges(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: where ``depth`` (H, W) float32 metres jumps by over 10 % between neighbours
    (both measured, within 4 m: farther the sensor's own steps are that large), and the borders of
    its large measured regions and large holes."""
    measured = depth > 0
    valid = _without_small(measured)
    valid = ~_without_small(~valid)  # small holes filled
    border = valid & (cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE) == 0)
    edges = border.copy()
    z = np.where(measured, depth, 0).astype(np.float32)
    for dy, dx in ((0, 1), (1, 0)):
        a, b = z[:z.shape[0] - dy, :z.shape[1] - dx], z[dy:, dx:]
        near = np.minimum(a, b)
        jump = (near > 0) & (near < 4.0) & (np.abs(a - b) > 0.1 * near + 0.05)
        edges[:edges.shape[0] - dy, :edges.shape[1] - dx] |= jump
    return edges


def _without_small(mask: np.ndarray) -> np.ndarray:
    """``mask`` (H, W) bool without its connected pieces smaller than MIN_REGION_PX."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= MIN_REGION_PX
    keep[0] = False
    return keep[labels]


def registration_check(frames: Sequence[tuple[np.ndarray, np.ndarray]]) -> RegistrationCheck:
    """Judge (rgb, depth) pairs together: the median shift of the judged frames when they agree
    (within REGISTERED_PX of it), else not judged."""
    shifts = [s for s in (frame_shift(rgb, depth) for rgb, depth in frames) if s is not None]
    if not shifts:
        return RegistrationCheck(None, 0, len(frames))
    median = tuple(int(v) for v in np.round(np.median(np.array(shifts), axis=0)))
    agree = [s for s in shifts if max(abs(s[0] - median[0]), abs(s[1] - median[1])) <= REGISTERED_PX]
    if len(agree) * 2 <= len(shifts):
        return RegistrationCheck(None, 0, len(frames))
    return RegistrationCheck((median[0], median[1]), len(agree), len(frames))
