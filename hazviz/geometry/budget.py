"""The tile budget: which tiles of the cover the detector runs.

The budget spends the detector on tiles that can hold a sign. Before the ``max_tiles`` cap it
skips tiles that cannot (:class:`~hazviz.geometry.tileset.SkipReason`):

* ``magnified``: even the least magnified point of the tile was stretched by the warp more than
  ``max_magnification`` times along some axis, so a sign there had only a handful of camera
  pixels across (the detector learnt resolution loss up to about 6x);
* ``blank``: nowhere in the part of the view that the tile holds whole (its cell: nearer its
  centre than any other tile's) does the image's gradient energy rise ``min_structure`` above its
  plane's own texture: bare wall, floor or sky. It costs microseconds: the tile's samples
  (:data:`~hazviz.geometry.tileset.VALID_SAMPLES` squared) read a gradient map at
  1/:data:`STRUCTURE_SCALE` size. Edges where two planes meet, and structure that lies on another
  plane, are nobody's yield.

The cap then keeps the tiles of the highest expected yield (the mean of that excess structure over
the tile's cell), so a sign on a big wall is never traded for bare wall, and the pixel budget
(``max_pixels``, :func:`pixel_budget`) stops adding tiles in that order once the detector would read
more pixels than it allows: a frame's detector cost cannot grow with the wall's size. Every skipped
tile is kept in :attr:`TileSet.skipped` with its reason (``budget``, ``pixels``, ...).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from hazviz.geometry.tileset import (VALID_SAMPLES, SkippedTile, SkipReason, TileCandidate, TileSet, ViewCentre,
                                     ViewCover, ViewH, build_tiles, footprints, plain_priority)
from hazviz.geometry.structure import STRUCTURE_SCALE, between_planes, structure_excess, structure_map
from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import TileParams

MAGNIFICATION_SAMPLES = 3  # per tile side: the points where the warp's magnification is measured
_REASONS = tuple(SkipReason)
_RUNS = -1  # the reason code of a tile that runs, in apply_budget's code array

Surfaces = Sequence[tuple["np.ndarray | None", int]]  # (support, stride) of every plane found


def budget_reads_image(params: TileParams) -> bool:
    """Whether the budget reads the image: for the blank skip, or for the yield order beside the
    magnification skip."""
    return params.min_structure > 0 or params.max_magnification > 0


def budget_applies(params: TileParams, structure: FrameStructure | None) -> bool:
    """Whether any skip rule is on (else the plain cap alone decides)."""
    return (structure is not None and params.min_structure > 0) or params.max_magnification > 0


@dataclass(frozen=True, eq=False)
class FrameStructure:
    """The image evidence of one frame that the budget reads.

    Attributes:
        energy: (H / STRUCTURE_SCALE, W / STRUCTURE_SCALE) float32 :func:`structure_map`, 0 on the
            seams between planes (a wall meeting the floor, a board's rim: an edge that is no sign).
        claimed: the union of every plane's support and its stride, or None without any.
    """

    energy: np.ndarray
    claimed: tuple[np.ndarray, int] | None

    @staticmethod
    def measure(rgb: np.ndarray, surfaces: Surfaces) -> FrameStructure:
        """The structure of ``rgb`` (H, W, 3) uint8 beside the planes' ``(support, stride)`` ``surfaces``
        (see :attr:`~hazviz.geometry.planes.Plane.support`), accepted or not."""
        energy = structure_map(rgb)
        claimed = _support_union(surfaces)
        if len(surfaces) > 1:
            energy[between_planes(surfaces, energy.shape)] = 0
        return FrameStructure(energy, claimed)

    def excess(self, cover: ViewCover, size: int) -> np.ndarray:
        """(T, S) structure beyond the plane's own texture (its median) at each grid tile's
        samples, in the part of the view that the tile holds whole: the cell nearer its centre
        than any other tile's.

        Samples off the plane's support count too, since depth holes fall on dark ink where a sign
        is, unless they lie on another plane: a board's signs are that board's tiles' yield, not
        the wall's behind it, and the floor's edge is no one's.
        """
        s = cover.samples
        counted = s.on_plane | (s.seen & ~_on_support(self.claimed, s.u, s.v))
        energy = _sample(self.energy, s.u, s.v, counted)
        excess = structure_excess(energy, s.on_plane)
        excess *= _own_cells(cover.xs, cover.ys, size)
        return excess


@dataclass(frozen=True, eq=False)
class TileEvidence:
    """What the budget knows of each candidate tile, in candidate order.

    Attributes:
        magnification: (N,) least magnification in each tile (:func:`least_magnification`); empty
            when ``max_magnification`` is off.
        strongest: (N,) strongest excess structure in each tile's cell; None without the image.
        expected_yield: (N,) mean excess structure over the cell; None without the image.
    """

    magnification: np.ndarray
    strongest: np.ndarray | None = None
    expected_yield: np.ndarray | None = None

    @staticmethod
    def of_view(view: VirtualView, cover: ViewCover, params: TileParams,
                structure: FrameStructure | None) -> TileEvidence:
        """The evidence on the candidates (``cover.keep``) of one view."""
        size = params.tile_size
        kept = cover.origins[cover.keep]
        magnification = least_magnification(view, kept, size) if params.max_magnification > 0 else np.zeros(0)
        if structure is None:
            return TileEvidence(magnification)
        excess = structure.excess(cover, size)[cover.keep]
        return TileEvidence(magnification, excess.max(axis=1, initial=0.0), excess.mean(axis=1))

    @staticmethod
    def concat(parts: Sequence[TileEvidence]) -> TileEvidence:
        """The evidence of several views' candidates, one after another."""
        def joined(arrays: list[np.ndarray | None]) -> np.ndarray | None:
            present = [a for a in arrays if a is not None]
            return np.concatenate(present) if present else None

        magnification = joined([p.magnification for p in parts])
        return TileEvidence(magnification if magnification is not None else np.zeros(0),
                            joined([p.strongest for p in parts]), joined([p.expected_yield for p in parts]))


def apply_budget(candidates: list[TileCandidate], params: TileParams, view_H: ViewH, view_centre: ViewCentre,
                 unchecked: int, evidence: TileEvidence) -> TileSet:
    """Skip over-magnified and blank tiles, then keep the ``max_tiles`` of the highest expected
    yield (ties: the most-seen plane; without a yield, the plain cap's order); the skipped ones
    are returned with their reasons."""
    reason, value = _skip_unfit(len(candidates), params, evidence)
    order, score = _rank(candidates, np.flatnonzero(reason == _RUNS), params, view_centre, evidence)
    over_cap = order[params.max_tiles:]
    reason[over_cap], value[over_cap] = _REASONS.index(SkipReason.BUDGET), score[over_cap]
    ranked = order[:params.max_tiles]
    fits = pixel_budget([candidates[i] for i in ranked], params)
    over_pixels = ranked[~fits]
    reason[over_pixels], value[over_pixels] = _REASONS.index(SkipReason.PIXELS), score[over_pixels]
    over_cap = np.concatenate([over_cap, over_pixels])
    kept = np.sort(ranked[fits])
    built = build_tiles([candidates[i] for i in kept], dataclasses.replace(params, max_tiles=max(len(kept), 1)),
                        view_H, lambda view: np.zeros(2))
    skipped_ids = np.flatnonzero(reason != _RUNS)
    corners = footprints([candidates[i] for i in skipped_ids], params.tile_size, view_H)
    skipped = tuple(SkippedTile(view=candidates[i].view, origin=np.asarray(candidates[i].origin, np.float64),
                                footprint=fp, reason=_REASONS[reason[i]], value=float(value[i]))
                    for i, fp in zip(skipped_ids, corners))
    return TileSet(tiles=built.tiles, requested=len(candidates) + unchecked,
                   capped=len(over_cap) > 0 or unchecked > 0, size=built.size, skipped=skipped)


PIXEL_CELL = 16  # virtual px: the grid on which the pixel budget measures the tiles' union


def pixel_budget(ranked: Sequence[TileCandidate], params: TileParams) -> np.ndarray:
    """(n,) bool: which of the ``ranked`` tiles (best first) fit in ``params.max_pixels``.

    A tile fits when the detector's pixels with it stay within the budget: with ``params.dense``
    the union of the fitting tiles of each view (overlapping tiles share their pixels, measured on
    a :data:`PIXEL_CELL` grid), else their sum. A tile that does not fit is skipped and the next
    ones are still tried (a tile inside the union costs nothing). The best tile always fits: a
    frame is never left without a tile by the budget alone."""
    n, size = len(ranked), params.tile_size
    fits = np.ones(n, bool)
    if params.max_pixels <= 0 or n == 0:
        return fits
    if not params.dense:
        fits[:] = np.arange(n) < max(1, params.max_pixels // (size * size))
        return fits
    cells = -(-size // PIXEL_CELL)
    origins = np.array([np.asarray(c.origin, np.float64) for c in ranked]) // PIXEL_CELL
    lo = origins.min(axis=0).astype(np.int64)
    span = (origins.max(axis=0).astype(np.int64) - lo + cells + 1)
    masks: dict[int | None, np.ndarray] = {}
    spent = 0
    for k, (c, (x, y)) in enumerate(zip(ranked, (origins - lo).astype(np.int64))):
        mask = masks.setdefault(c.view, np.zeros((span[1], span[0]), bool))
        new = int((~mask[y:y + cells, x:x + cells]).sum()) * PIXEL_CELL * PIXEL_CELL
        if k > 0 and spent + new > params.max_pixels:
            fits[k] = False
            continue
        mask[y:y + cells, x:x + cells] = True
        spent += new
    return fits


def _skip_unfit(n: int, params: TileParams, evidence: TileEvidence) -> tuple[np.ndarray, np.ndarray]:
    """(n,) int8 reason code of each candidate (an index into SkipReason, or _RUNS) after the
    magnification and blank rules, and (n,) the value that decided it."""
    reason = np.full(n, _RUNS, np.int8)
    value = np.zeros(n)
    if params.max_magnification > 0:
        over = evidence.magnification > params.max_magnification
        reason[over], value[over] = _REASONS.index(SkipReason.MAGNIFIED), evidence.magnification[over]
    if evidence.strongest is not None and params.min_structure > 0:
        blank = (reason == _RUNS) & (evidence.strongest < params.min_structure)
        reason[blank], value[blank] = _REASONS.index(SkipReason.BLANK), evidence.strongest[blank]
    return reason, value


def _rank(candidates: list[TileCandidate], alive: np.ndarray, params: TileParams, view_centre: ViewCentre,
          evidence: TileEvidence) -> tuple[np.ndarray, np.ndarray]:
    """The ``alive`` candidates best first, and (n,) each candidate's score: its expected yield
    (ties: the most-seen plane), or without one the plain cap's order, its rank as the score."""
    if evidence.expected_yield is not None:
        score = evidence.expected_yield
        on_plane = np.array([c.on_plane for c in candidates]) if candidates else np.zeros(0)
        return alive[np.lexsort((-on_plane[alive], -score[alive]))], score
    order = alive[plain_priority([candidates[i] for i in alive], params.tile_size, view_centre)]
    score = np.zeros(len(candidates))
    score[order] = np.arange(len(order))
    return order, score


def least_magnification(view: VirtualView, origins: np.ndarray, size: int) -> np.ndarray:
    """(T,) for tiles at ``origins`` (T, 2): the smallest, over a grid of
    :data:`MAGNIFICATION_SAMPLES`² points in the tile, of the warp's magnification along its worst
    axis (virtual px per original px: 1 / the smaller singular value of the Jacobian of the map
    virtual -> original). inf where no point is in front."""
    if len(origins) == 0:
        return np.zeros(0)
    g = np.linspace(0, size - 1, MAGNIFICATION_SAMPLES)
    pts = (origins[:, None, :] + np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)[None]).reshape(-1, 2)
    G = np.linalg.inv(view.H)
    q = np.column_stack([pts, np.ones(len(pts))]) @ G.T
    w = q[:, 2]
    u, v = q[:, 0] / w, q[:, 1] / w
    # d(u, v) / d(x, y) of the projective map
    J = np.stack([np.stack([G[0, 0] - u * G[2, 0], G[0, 1] - u * G[2, 1]], -1),
                  np.stack([G[1, 0] - v * G[2, 0], G[1, 1] - v * G[2, 1]], -1)], 1) / w[:, None, None]
    # the smaller singular value of each 2x2 J in closed form: s1^2 + s2^2 = |J|_F^2, s1 s2 = |det J|
    frob2 = (J * J).sum(axis=(1, 2))
    det = np.abs(J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0])
    s_min = np.sqrt(np.maximum(frob2 - np.sqrt(np.maximum(frob2 * frob2 - 4 * det * det, 0)), 0) / 2)
    with np.errstate(divide="ignore"):
        mag = np.where((w > 0) & (s_min > 0), 1.0 / s_min, np.inf)
    return mag.reshape(len(origins), -1).min(axis=1)


def _support_union(surfaces: Surfaces) -> tuple[np.ndarray, int] | None:
    """The union of the planes' supports, at the first one's stride (a frame's planes share the
    cloud's stride), or None without any."""
    masks = [(m, st) for m, st in surfaces if m is not None]
    if not masks:
        return None
    union, stride = masks[0][0].copy(), masks[0][1]
    for m, st in masks[1:]:
        if st == stride and m.shape == union.shape:
            union |= m
        else:
            union |= cv2.resize(m.astype(np.uint8), union.shape[::-1], interpolation=cv2.INTER_NEAREST).astype(bool)
    return union, stride


def _on_support(claimed: tuple[np.ndarray, int] | None, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(T, S) bool: original pixels (u, v) on the ``(support, stride)`` mask."""
    out = np.zeros(u.shape, bool)
    if claimed is None:
        return out
    support, s = claimed
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u < support.shape[1] * s) & (v < support.shape[0] * s)
    out[ok] = support[v[ok].astype(np.int64) // s, u[ok].astype(np.int64) // s]
    return out


def _own_cells(xs: np.ndarray, ys: np.ndarray, size: int) -> np.ndarray:
    """(T, S) bool for the tiles of the grid ``xs`` x ``ys`` (row by row) and their VALID_SAMPLES²
    samples: whether the sample is nearer this tile's centre than any other's.

    A sign up to a stride wide whose centre lies in a tile's cell is whole in that tile, so the
    cells say which tile a piece of structure needs; the cells of a view do not overlap."""
    g = (np.arange(VALID_SAMPLES) + 0.5) * size / VALID_SAMPLES - 0.5

    def own(starts: np.ndarray) -> np.ndarray:  # (n, VALID_SAMPLES)
        pos = starts[:, None] + g[None]
        centres = starts + size / 2
        return np.argmin(np.abs(pos[..., None] - centres[None, None]), axis=-1) == np.arange(len(starts))[:, None]

    ox, oy = own(np.asarray(xs, np.float64)), own(np.asarray(ys, np.float64))
    # tile (row j, column i) is index j * len(xs) + i; sample (row b, column a) is b * VALID_SAMPLES + a
    cells = oy[:, None, :, None] & ox[None, :, None, :]
    return cells.reshape(len(ys) * len(xs), VALID_SAMPLES * VALID_SAMPLES)


def _sample(structure: np.ndarray, u: np.ndarray, v: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """The structure map at original pixels (u, v) (T, S), 0 where not ``seen`` -> (T, S) float32."""
    h, w = structure.shape
    cols = np.clip(np.nan_to_num(u[seen] / STRUCTURE_SCALE).astype(np.int64), 0, w - 1)
    rows = np.clip(np.nan_to_num(v[seen] / STRUCTURE_SCALE).astype(np.int64), 0, h - 1)
    out = np.zeros(u.shape, np.float32)
    out[seen] = structure[rows, cols]
    return out
