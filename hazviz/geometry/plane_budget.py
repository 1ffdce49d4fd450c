"""The plane budget: which of the peeled candidate planes are rectified, by what each can yield.

Each candidate's expected yield is the product of

* its **structure**: the tile budget's measure (:mod:`hazviz.geometry.structure`: gradient energy
  beyond the plane's own texture) summed over the sign-like blobs of the plane's image region where
  it reaches ``planes.min_structure``, in original px^2. The region is the plane's support with the
  depth holes inside it (dark print loses its depth) and along its border filled in, less what other
  planes hold and less its own rim (:data:`RIM_PX`: the edge where it meets another plane or the
  background is no sign);
* the **sign size** it would give: camera pixels across a :data:`SIGN_SIDE_M` sign at the plane's
  centroid along its foreshortened axis, relative to :data:`READABLE_SIGN_PX` (capped at 1);
* its **valid depth**: the share of that region where the plane's depth was measured;
* its **distance**: 1 up to :data:`GOOD_DEPTH_M`, then falling as 1 / z^2 like the depth's accuracy;
* the **horizontal prior** ``planes.horizontal_prior`` for a plane whose ``|n . up|`` reaches
  ``planes.ground_threshold`` (floor, table top, crate lid, ceiling), 1 for the others.

A horizontal plane is kept only when its region carries structure (at least
:data:`MIN_STRUCTURED_PX2` of it); with a prior of 0 it is rejected as ground, the paper's rule.
Then the ``planes.max_planes`` candidates of the highest expected yield are kept (ties: the larger
plane), and every other candidate says why it was not (:class:`PlaneRejection`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from hazviz.compat import StrEnum
from hazviz.geometry.structure import STRUCTURE_SCALE, structure_excess, structure_map

SIGN_SIDE_M = 0.27  # a hazmat placard's side
READABLE_SIGN_PX = 30.0  # camera pixels across a sign from which the detector reads it as well as larger ones
UNREADABLE_SIGN_PX = 15.0  # where a sign would be narrower, nothing counts (the tile budget skips such tiles too)
GOOD_DEPTH_M = 2.5  # beyond this the depth's error (growing with z^2) weighs on the plane's fit
HOLE_CLOSE_PX = 24.0  # depth holes up to about a small sign's half width, inside or along a plane, are its own
RIM_PX = 12.0  # the band along a region's outline (its own edge in the image) is no yield
MIN_STRUCTURED_PX2 = (READABLE_SIGN_PX / 2) ** 2  # the least area of a sign-like blob of structure
SIGN_CORE_FRACTION = 0.4  # structure this share of a sign's size wide is a sign's, not a texture's edges
MAX_CORE_RADIUS = 4  # structure-map cells: a near sign's print is busy, but not solid over more than this
MIN_SOLIDITY = 0.7  # a placard's blob of structure fills this share of its convex hull at least
# and, its foreshortening undone, is no longer than this many times its width, times the placards'
# areas it covers: placards lying in a row (a crate's, a pallet's) blur into one blob as long as they
# are many; a plank's or a mat's edge covers less than a placard's area
MAX_ELONGATION = 2.0
MAX_SIGNS_ACROSS = 2.5  # nor wider than this many signs (a sign's blob grows by the structure map's blur)
MIN_SIGN_SHARE = 0.6  # and covers at least this share squared of a placard's area: signs down to 0.6 of its side (a 0.27 m sign tip to tip is 0.71)
PRINT_CONTRAST = 2.5  # and its structure averages this many times min_structure: a placard's print is black on colour
MAX_HOLE_SIGN_SHARE = 0.5  # a hole in structure is a placard's plain field up to this share of its area; beyond, a floor tile


class PlaneRejection(StrEnum):
    """Why a found plane is not rectified."""

    GROUND = "ground"  # horizontal, and horizontal planes are rejected (prior 0, or no image to judge it by)
    BLANK = "blank"  # horizontal, and its region carries no structure
    BUDGET = "budget"  # below the max_planes planes of the highest expected yield


@dataclass(frozen=True)
class BudgetCandidate:
    """What the budget reads of one candidate plane.

    Attributes:
        support: (rows, cols) bool, where the plane is seen on the cloud's grid (see
            :attr:`~hazviz.geometry.planes.Plane.support`).
        stride: pixels per support cell.
        normal: (3,) unit normal, away from the camera.
        centroid: (3,) metres.
        inliers: how many cloud points it holds.
        horizontal: ``|n . up|`` reaches ``planes.ground_threshold``.
    """

    support: np.ndarray
    stride: int
    normal: np.ndarray
    centroid: np.ndarray
    inliers: int
    horizontal: bool


@dataclass(frozen=True)
class PlaneYield:
    """One candidate's expected yield and what it is made of.

    Attributes:
        structure: structured area of its region, px^2 weighted by the excess structure (grey levels per px);
            None when it was not measured (it could not change what is kept).
        structured_px2: area of its region in sign-like blobs of structure, px^2.
        sign_px: camera pixels across a :data:`SIGN_SIDE_M` sign at its centroid (foreshortened axis).
        valid_fraction: share of its region with the plane's depth measured.
        distance: the centroid's depth, metres.
        prior: the horizontal prior, or 1.
        score: the expected yield, the product above.
    """

    structure: float | None
    structured_px2: float
    sign_px: float
    valid_fraction: float
    distance: float
    prior: float
    score: float

    def describe(self) -> str:
        """E.g. ``"yield 812 (structure 2.9k px2, sign 41 px, depth 88 %, 1.6 m)"``."""
        prior = f", prior {self.prior:g}" if self.prior != 1 else ""
        facts = f"sign {self.sign_px:.0f} px, depth {self.valid_fraction:.0%}, {self.distance:.1f} m{prior}"
        if self.structure is None:
            return f"within the budget ({facts}; structure not measured)"
        return f"yield {self.score:.0f} (structure {self.structured_px2 / 1e3:.1f}k px2, {facts})"


def plane_yields(candidates: Sequence[BudgetCandidate], rgb: np.ndarray, K: np.ndarray, min_structure: float,
                 horizontal_prior: float, max_planes: int | None = None) -> list[PlaneYield]:
    """The expected yield of each candidate (see the module docstring).

    Args:
        candidates: the candidates of one frame, supports on one grid.
        rgb: (H, W, 3) uint8 image.
        K: (3, 3) intrinsics.
        min_structure: excess structure (grey levels per px at 1/4 size) that counts as structure.
        horizontal_prior: weight of a horizontal plane's yield.
        max_planes: with it, the structure of standing planes is measured only when more planes
            than this could be kept (else all are: their order decides nothing), and that of
            horizontal planes only when they can be kept at all (``horizontal_prior > 0``).
    """
    if not candidates:
        return []
    structure = structure_map(rgb)
    claimed = np.zeros_like(candidates[0].support)
    for c in candidates:
        claimed |= c.support
    K = np.asarray(K, np.float64)

    def measured(i: int, measure: bool) -> PlaneYield:
        c = candidates[i]
        return _yield_of(c, claimed & ~c.support, structure, K, min_structure, horizontal_prior, measure)

    yields = [measured(i, c.horizontal and horizontal_prior > 0) for i, c in enumerate(candidates)]
    eligible = sum(not c.horizontal or y.structured_px2 >= MIN_STRUCTURED_PX2 for c, y in zip(candidates, yields)
                   if not c.horizontal or horizontal_prior > 0)
    if max_planes is None or eligible > max_planes:
        yields = [measured(i, True) if not c.horizontal else y for i, (c, y) in enumerate(zip(candidates, yields))]
    return yields


def _yield_of(candidate: BudgetCandidate, others: np.ndarray, structure: np.ndarray, K: np.ndarray,
              min_structure: float, horizontal_prior: float, measure: bool = True) -> PlaneYield:
    region_grid = _region(candidate.support, others, candidate.stride)
    centroid, normal = np.asarray(candidate.centroid, np.float64), np.asarray(candidate.normal, np.float64)
    z = max(float(centroid[2]), 1e-6)
    cos_view = abs(float(normal @ centroid)) / max(float(np.linalg.norm(centroid)), 1e-9)
    sign_px = float(K[0, 0] + K[1, 1]) / 2 * SIGN_SIDE_M * cos_view / z
    valid = float(candidate.support.sum()) / max(float(region_grid.sum()), 1.0)
    prior = horizontal_prior if candidate.horizontal else 1.0
    if not measure:
        return PlaneYield(structure=None, structured_px2=0.0, sign_px=sign_px, valid_fraction=valid, distance=z,
                          prior=prior, score=0.0)
    mass, area = _sign_structure(candidate, region_grid, structure, K, min_structure)
    score = mass * min(1.0, sign_px / READABLE_SIGN_PX) * valid * min(1.0, (GOOD_DEPTH_M / z) ** 2) * prior
    return PlaneYield(structure=mass, structured_px2=area, sign_px=sign_px, valid_fraction=valid, distance=z,
                      prior=prior, score=score)


def _sign_structure(candidate: BudgetCandidate, region_grid: np.ndarray, structure: np.ndarray, K: np.ndarray,
                    min_structure: float) -> tuple[float, float]:
    """(mass, area): the excess structure summed over the sign-like blobs of the candidate's region
    (``region_grid`` (rows, cols) bool on the cloud's grid) and their area, both in original px^2."""
    window = _window(region_grid, candidate.stride, structure.shape)
    if window is None:
        return 0.0, 0.0
    region = _on_structure_grid(region_grid, candidate.stride, window)
    on_plane = _on_structure_grid(candidate.support, candidate.stride, window)
    interior = cv2.erode(region.astype(np.uint8), _disc(RIM_PX / STRUCTURE_SCALE), borderType=cv2.BORDER_REPLICATE) > 0
    energy = structure[window[0]:window[1], window[2]:window[3]]
    excess = np.zeros(energy.shape, np.float32)
    excess[interior] = structure_excess(energy[interior], on_plane[interior])
    structured = excess >= max(min_structure, 1e-6)
    rows, cols = np.flatnonzero(structured.any(axis=1)), np.flatnonzero(structured.any(axis=0))
    if not len(rows):
        return 0.0, 0.0  # bare: nothing more to measure
    # only the part of the window around the structure, with room for the morphology
    pad = MAX_CORE_RADIUS + 1
    r0, r1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, len(excess))
    c0, c1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, excess.shape[1])
    part = (slice(r0, r1), slice(c0, c1))
    local = _local_sign_px(np.asarray(candidate.normal, np.float64), np.asarray(candidate.centroid, np.float64), K,
                           (window[0] + r0, window[0] + r1, window[2] + c0, window[2] + c1))
    normal = np.asarray(candidate.normal, np.float64)
    tilt = normal[:2] / max(float(np.linalg.norm(normal[:2])), 1e-9)
    signs = _sign_like(structured[part], interior[part], *local, shaped=candidate.horizontal, tilt=tilt,
                       excess=excess[part], min_mean=PRINT_CONTRAST * max(min_structure, 1e-6))
    cell_px2 = float(STRUCTURE_SCALE * STRUCTURE_SCALE)
    return float(excess[part][signs].sum()) * cell_px2, float(signs.sum()) * cell_px2


def _window(region_grid: np.ndarray, stride: int, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """``(y0, y1, x0, x1)``: the structure map's cells around ``region_grid``'s bounding box (with
    room for the morphology), or None for an empty region."""
    rows, cols = np.flatnonzero(region_grid.any(axis=1)), np.flatnonzero(region_grid.any(axis=0))
    if not len(rows):
        return None
    margin = int(np.ceil(RIM_PX / STRUCTURE_SCALE)) + MAX_CORE_RADIUS + 1
    lo = np.array([rows[0], cols[0]]) * stride // STRUCTURE_SCALE - margin
    hi = (np.array([rows[-1], cols[-1]]) + 1) * stride // STRUCTURE_SCALE + margin + 1
    y0, x0 = np.maximum(lo, 0)
    y1, x1 = np.minimum(hi, shape)
    return int(y0), int(y1), int(x0), int(x1)


def _on_structure_grid(mask: np.ndarray, stride: int, window: tuple[int, int, int, int]) -> np.ndarray:
    """A (rows, cols) bool mask on the cloud's stride grid, read at the centres of the structure
    map's cells in ``window`` -> (y1 - y0, x1 - x0) bool."""
    y0, y1, x0, x1 = window
    rows = np.minimum((np.arange(y0, y1) * STRUCTURE_SCALE + STRUCTURE_SCALE // 2) // stride, mask.shape[0] - 1)
    cols = np.minimum((np.arange(x0, x1) * STRUCTURE_SCALE + STRUCTURE_SCALE // 2) // stride, mask.shape[1] - 1)
    return mask[rows][:, cols]


def _local_sign_px(normal: np.ndarray, centroid: np.ndarray, K: np.ndarray,
                   window: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Camera pixels across a :data:`SIGN_SIDE_M` sign lying on the plane where the centre of each
    structure-map cell in ``window`` sees it: (along its foreshortened axis, along the other), each
    (y1 - y0, x1 - x0) float32, 0 where the ray misses the plane. With the ray (x, y, 1), the plane's
    depth there is z = (n . c) / (n . ray) and the foreshortening cos = (n . ray) / |ray|."""
    y0, y1, x0, x1 = window
    x = ((np.arange(x0, x1, dtype=np.float32) * STRUCTURE_SCALE + STRUCTURE_SCALE / 2 - K[0, 2]) / K[0, 0])[None, :]
    y = ((np.arange(y0, y1, dtype=np.float32) * STRUCTURE_SCALE + STRUCTURE_SCALE / 2 - K[1, 2]) / K[1, 1])[:, None]
    along = np.float32(normal[0]) * x + np.float32(normal[1]) * y + np.float32(normal[2])
    full = np.maximum(along, 0) * np.float32((K[0, 0] + K[1, 1]) / 2 * SIGN_SIDE_M / max(float(normal @ centroid), 1e-9))
    return (full * along / np.sqrt(x * x + y * y + 1)).astype(np.float32), full.astype(np.float32)


def _sign_like(structured: np.ndarray, interior: np.ndarray, sign_px: np.ndarray, sign_full_px: np.ndarray,
               shaped: bool, tilt: np.ndarray | None = None, excess: np.ndarray | None = None,
               min_mean: float = 0.0) -> np.ndarray:
    """(h, w) bool: the parts of ``structured`` (h, w) bool inside ``interior`` that can be signs.

    They lie where a sign would be at least UNREADABLE_SIGN_PX wide, and are as wide as a sign
    would be there: a morphological opening by a disc of
    SIGN_CORE_FRACTION of the local sign size ``sign_px`` (h, w), in pieces of at least
    MIN_STRUCTURED_PX2; sensor noise and a texture's grain leave specks. With ``shaped`` (a
    horizontal plane, where a texture's repeating edges, the grout of floor tiles, planks, are what
    the eye meets first) the holes the structure encloses, up to MAX_HOLE_SIGN_SHARE of a sign's
    area, are filled first (a big placard's plain colour fields; not the tiles that grout lines
    enclose, which would weld a sign to the grout net) and each piece must be shaped like a
    placard: solid (its convex hull at most 1 / MIN_SOLIDITY of it), not elongated beyond MAX_ELONGATION (beyond the foreshortening)
    times the placards' areas it covers (signs in a row),
    covering at least MIN_SIGN_SHARE^2 of a sign and no wider than MAX_SIGNS_ACROSS signs, and its
    ``excess`` structure (h, w) must average at least ``min_mean``; a grout net, a line, a speck of
    grain or a patch of a floor's own texture is none of these.
    """
    radius = np.clip(np.round(SIGN_CORE_FRACTION * sign_px / STRUCTURE_SCALE / 2), 1, MAX_CORE_RADIUS).astype(np.int32)
    mask = (structured & interior & (sign_px >= UNREADABLE_SIGN_PX)).astype(np.uint8)
    if shaped:
        mask = _sign_holes_filled(mask, sign_px * sign_full_px / float(STRUCTURE_SCALE * STRUCTURE_SCALE))
    core = np.zeros(structured.shape, bool)
    for r in np.unique(radius[mask > 0]):
        core |= (cv2.morphologyEx(mask, cv2.MORPH_OPEN, _disc(float(r))) > 0) & (radius == r)
    if not core.any():
        return core
    n, labels, stats, _ = cv2.connectedComponentsWithStats(core.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] * float(STRUCTURE_SCALE * STRUCTURE_SCALE) >= MIN_STRUCTURED_PX2
    keep[0] = False  # the background
    if shaped:
        tilt = np.array([0.0, 1.0]) if tilt is None else tilt
        if excess is not None and min_mean > 0:
            sums = np.bincount(labels.ravel(), weights=excess.ravel(), minlength=n)
            keep &= sums >= min_mean * stats[:, cv2.CC_STAT_AREA]
        for k in np.flatnonzero(keep):
            keep[k] = _placard_shaped(labels, k, stats[k], sign_px, sign_full_px, tilt)
    return keep[labels]


def _placard_shaped(labels: np.ndarray, k: int, stat: np.ndarray, sign_px: np.ndarray, sign_full_px: np.ndarray,
                    tilt: np.ndarray) -> bool:
    """Whether connected piece ``k`` of ``labels`` (h, w), with its ``stat`` row of
    ``cv2.connectedComponentsWithStats``, is solid, compact on the plane and about a sign's size there.

    ``tilt`` (2,) is the image direction along which the plane recedes (its normal projected into
    the image): a sign lying on it is squashed along ``tilt`` by its foreshortening, so the piece's
    spread is stretched back along it before its elongation is judged."""
    x, y, w, h, area = (int(v) for v in stat[:5])
    piece = (labels[y:y + h, x:x + w] == k).astype(np.uint8)
    hull = float(cv2.contourArea(cv2.convexHull(cv2.findNonZero(piece)))) + (w + h) / 2  # + half the rim: pixels are areas
    on = piece > 0
    short = float(np.median(sign_px[y:y + h, x:x + w][on])) / STRUCTURE_SCALE  # a sign's sides there, in cells
    long = max(float(np.median(sign_full_px[y:y + h, x:x + w][on])) / STRUCTURE_SCALE, short, 1.0)
    m = cv2.moments(piece, binaryImage=True)
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / max(m["m00"], 1.0)
    unsquash = np.array([[tilt[0], tilt[1]], [-tilt[1], tilt[0]]]) * np.array([[long / max(short, 1e-3)], [1.0]])
    lo, hi = np.linalg.eigvalsh(unsquash @ cov @ unsquash.T)
    placards = max(1.0, area / (short * long))
    return (area >= MIN_SOLIDITY * hull and hi <= (MAX_ELONGATION * placards) ** 2 * max(lo, 1e-9)
            and area >= MIN_SIGN_SHARE ** 2 * short * long and max(w, h) <= MAX_SIGNS_ACROSS * long)


def _sign_holes_filled(mask: np.ndarray, sign_cells: np.ndarray) -> np.ndarray:
    """(h, w) uint8 ``mask`` with the holes it encloses set where each is no larger than
    MAX_HOLE_SIGN_SHARE of a sign's area there (``sign_cells`` (h, w): a sign's area in cells at each
    cell). A placard's plain colour field is such a hole; a floor tile its grout encloses is larger,
    and filling it would weld a sign lying on the floor to the grout net around it."""
    holes = _holes_filled(mask) & (mask == 0)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(holes.astype(np.uint8), connectivity=4)
    if n <= 1:
        return mask
    at = np.clip(np.round(centroids[1:]).astype(np.int64), 0, np.array(mask.shape[::-1]) - 1)
    small = np.zeros(n, bool)
    small[1:] = stats[1:, cv2.CC_STAT_AREA] <= MAX_HOLE_SIGN_SHARE * sign_cells[at[:, 1], at[:, 0]]
    return (mask.astype(bool) | small[labels]).astype(np.uint8)


def _holes_filled(mask: np.ndarray) -> np.ndarray:
    """(h, w) uint8 ``mask`` with the holes it encloses (what a flood from outside does not reach) set."""
    padded = np.pad(mask, 1)
    cv2.floodFill(padded, None, (0, 0), 2)
    return (padded[1:-1, 1:-1] != 2).astype(np.uint8)


def _disc(radius_cells: float) -> np.ndarray:
    return _disc_of(max(1, int(round(radius_cells))))


@functools.cache
def _disc_of(r: int) -> np.ndarray:
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    disc.flags.writeable = False
    return disc


def _region(support: np.ndarray, others: np.ndarray, stride: int) -> np.ndarray:
    """(rows, cols) bool: ``support`` with its holes (enclosed, or within HOLE_CLOSE_PX) filled in,
    less the cells ``others`` hold."""
    mask = support.astype(np.uint8)
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _disc(HOLE_CLOSE_PX / stride / 2))
    return (_holes_filled(closed).astype(bool) & ~others) | support


def choose_planes(candidates: Sequence[BudgetCandidate], yields: Sequence[PlaneYield] | None,
                  max_planes: int, horizontal_prior: float) -> list[PlaneRejection | None]:
    """Per candidate: None when kept, else why not.

    ``yields`` None (no image): horizontal planes are rejected as ground and the largest planes kept.
    """
    out: list[PlaneRejection | None] = [None] * len(candidates)
    for i, c in enumerate(candidates):
        if c.horizontal and (horizontal_prior <= 0 or yields is None):
            out[i] = PlaneRejection.GROUND
        elif c.horizontal and yields[i].structured_px2 < MIN_STRUCTURED_PX2:
            out[i] = PlaneRejection.BLANK
    alive = [i for i in range(len(candidates)) if out[i] is None]
    score = np.array([yields[i].score if yields is not None else 0.0 for i in alive])
    inliers = np.array([candidates[i].inliers for i in alive])
    ranked = [alive[k] for k in np.lexsort((np.array(alive), -inliers, -score))] if alive else []
    for i in ranked[max_planes:]:
        out[i] = PlaneRejection.BUDGET
    return out
