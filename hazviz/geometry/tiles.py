"""Sliding tiles over a virtual view, the tile budget, and their warps out of the original image.

The budget spends the detector on tiles that can hold a sign. Before the ``max_tiles`` cap it
skips tiles that cannot:

* ``magnified``: even the least magnified point of the tile was stretched by the warp more than
  ``max_magnification`` times along some axis, so a sign there had only a handful of camera
  pixels across (the detector learnt resolution loss up to about 6x);
* ``blank``: nowhere in the part of the view that the tile holds whole (its cell: nearer its
  centre than any other tile's) does the image's gradient energy rise ``min_structure`` above its
  plane's own texture: bare wall, floor or sky. It costs microseconds: 144 samples per tile of a
  quarter-size gradient map. Edges where two planes meet, and structure that lies on another
  plane, are nobody's yield.

The cap then keeps the tiles of the highest expected yield (the mean of that excess structure over
the tile's cell), so a sign on a big wall is never traded for bare wall. Every skipped tile is
kept in :attr:`TileSet.skipped` with its reason.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from hazviz.geometry.homography import apply_homography, homogeneous_w, image_rectangle, translation
from hazviz.geometry.structure import STRUCTURE_SCALE, between_planes, structure_excess, structure_map
from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import TileParams

VALID_SAMPLES = 12  # samples per tile side used to measure the share of a tile the camera sees
MAGNIFICATION_SAMPLES = 3  # per tile side: the points where the warp's magnification is measured
SKIP_REASONS = ("magnified", "blank", "budget")
MAX_CANDIDATES = 10_000  # most tiles per view whose visibility is measured


@dataclass(frozen=True, eq=False)
class Tile:
    """One detector-input tile of a virtual view.

    Attributes:
        id: index in ``TileSet.tiles``.
        view: index of its view in ``FrameResult.views``; -1 for a tile of the raw image (:func:`grid_tiles`).
        origin: (2,) top-left corner in virtual pixels (integers).
        size: (width, height) in pixels.
        H: (3, 3) original pixel -> tile pixel, ``T(-origin) @ view.H``.
        footprint: (4, 2) the tile's corners mapped into the original image (TL, TR, BR, BL).
        valid_fraction: share of the tile's area that the original image actually sees.
        plane_fraction: share of the tile's area that sees its plane (not what stands in front of
            it, not beyond its region); 1 for tiles of the raw image.
    """

    id: int
    view: int
    origin: np.ndarray
    size: tuple[int, int]
    H: np.ndarray
    footprint: np.ndarray
    valid_fraction: float
    plane_fraction: float = 1.0


@dataclass(frozen=True, eq=False)
class SkippedTile:
    """A tile of the cover that the budget did not run.

    Attributes:
        view: index of its view.
        origin: (2,) top-left corner in virtual pixels.
        footprint: (4, 2) its corners in the original image (TL, TR, BR, BL).
        reason: one of :data:`SKIP_REASONS`.
        value: what decided it: the least magnification in the tile ("magnified"), its strongest
            structure beyond the plane's texture ("blank"), or its expected yield ("budget").
    """

    view: int
    origin: np.ndarray
    footprint: np.ndarray
    reason: str
    value: float


@dataclass(frozen=True, eq=False)
class TileSet:
    """The tiles of one frame.

    Attributes:
        tiles: the kept tiles, ordered by view, then row, then column.
        requested: tiles the cover asked for (with enough valid area) before the budget.
        capped: True when ``max_tiles`` cut the cover.
        size: (width, height) of every tile, also when there is none.
        skipped: the cover's tiles that did not run, with why (empty without a budget).
    """

    tiles: tuple[Tile, ...]
    requested: int
    capped: bool
    size: tuple[int, int] = (0, 0)
    skipped: tuple[SkippedTile, ...] = ()

    def skipped_by_reason(self) -> dict[str, int]:
        """How many tiles each reason skipped (reasons with none left out)."""
        counts = {r: 0 for r in SKIP_REASONS}
        for t in self.skipped:
            counts[t.reason] += 1
        return {r: n for r, n in counts.items() if n}

    def __len__(self) -> int:
        return len(self.tiles)


def tile_stride(params: TileParams) -> int:
    """Pixels between neighbouring tile origins: ``(1 - overlap) * tile_size``, at least 1."""
    return max(1, int(round((1 - params.overlap) * params.tile_size)))


def axis_starts(lo: float, hi: float, params: TileParams) -> np.ndarray:
    """Tile origins (n,) covering ``[lo, hi]`` along one axis.

    ``cover="minimal"``: the fewest tiles at the stride that cover the interval, centred on it.
    ``cover="original"``: the original code's ``floor(L / stride) + 1`` tiles from ``lo``, which is
    its ``floor(2W/w) + 1`` at 50 % overlap.
    """
    size, stride, length = params.tile_size, tile_stride(params), hi - lo
    if params.cover == "original":
        n = int(math.floor(length / stride)) + 1
        start = lo
    else:
        n = 1 if length <= size else int(math.ceil((length - size) / stride - 1e-9)) + 1
        start = lo - (size + (n - 1) * stride - length) / 2
    return np.round(start + stride * np.arange(n))


def make_tiles(views: tuple[VirtualView, ...], image_size: tuple[int, int], params: TileParams,
               rgb: np.ndarray | None = None, surfaces: Sequence[tuple[np.ndarray | None, int]] = ()) -> TileSet:
    """Cover each view's clipped box with tiles, drop the ones the camera hardly sees, apply the budget.

    Args:
        views: the virtual views, each with its clipped ``box``.
        image_size: (W, H) of the original image.
        params: tile size, overlap, cover rule, ``min_valid_fraction``, the budget
            (``max_magnification``, ``min_structure``, ``max_tiles``).
        rgb: (H, W, 3) uint8 original image, for the structure test and the yield order. Without
            it (and with both skips off) the cap keeps the most-seen tiles of the views that ask for
            the fewest, as the plain sliding window does.
        surfaces: ``(support, stride)`` of every plane found, accepted or not (see
            :attr:`~hazviz.geometry.planes.Plane.support`): structure on another plane is not a view's yield.
    """
    size = params.tile_size
    candidates: list[tuple[int, np.ndarray, float, float]] = []
    magnification: list[np.ndarray] = []
    strongest: list[np.ndarray] = []
    yield_: list[np.ndarray] = []
    structure = structure_map(rgb) if rgb is not None and (params.min_structure > 0 or params.max_magnification > 0) else None
    claimed = _support_union(surfaces) if structure is not None else None
    if structure is not None and len(surfaces) > 1:
        # where two planes meet (a wall and the floor, a board's rim) the image has an edge that is no sign
        structure[between_planes(surfaces, structure.shape)] = 0
    unchecked = 0  # tiles of absurdly large covers that were never looked at (they count as requested)
    for vi, view in enumerate(views):
        x0, y0, x1, y1 = view.box
        if x1 <= x0 or y1 <= y0:
            continue
        xs, ys = axis_starts(x0, x1, params), axis_starts(y0, y1, params)
        if len(xs) * len(ys) > MAX_CANDIDATES:
            # A grazing plane at a high focal scale and a tiny stride: keep the central window.
            side = int(np.sqrt(MAX_CANDIDATES))
            unchecked += len(xs) * len(ys)
            xs, ys = _central(xs, side), _central(ys, side)
            unchecked -= len(xs) * len(ys)
        origins = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        valid, on_plane, (u, v, seen, plane_seen) = _seen_fractions(view, origins, size, image_size)
        # A tile that sees none of its plane only shows what stands in front of it. At
        # min_valid_fraction = 0 (the paper's setting) every tile the camera sees is kept.
        keep = (valid > 0) & (valid >= params.min_valid_fraction) & ((on_plane > 0) | (params.min_valid_fraction == 0))
        for origin, frac, on in zip(origins[keep], valid[keep], on_plane[keep]):
            candidates.append((vi, origin, float(frac), float(on)))
        if params.max_magnification > 0:
            magnification.append(least_magnification(view, origins[keep], size))
        if structure is not None:
            # Structure beyond the plane's own texture (its median), in the part of the view that
            # this tile holds whole: the cell nearer its centre than any other tile's. Samples off
            # the plane's support count too, since depth holes fall on dark ink where a sign is,
            # unless they lie on another plane (``surfaces``): a board's signs are that board's
            # tiles' yield, not the wall's behind it, and the floor's edge is no one's.
            counted = plane_seen | (seen & ~_on_support(claimed, u, v))
            energy = _sample(structure, u, v, counted)
            excess = structure_excess(energy, plane_seen)
            excess *= _own_cells(xs, ys, size)
            strongest.append(excess[keep].max(axis=1, initial=0.0))
            yield_.append(excess[keep].mean(axis=1))
    centres = [views[vi].outline.mean(axis=0) if len(views[vi].outline) else np.zeros(2) for vi in range(len(views))]
    if (structure is None or params.min_structure <= 0) and params.max_magnification <= 0:
        # no budget: the paper's cover, cut by the plain cap
        return _build(candidates, params, lambda vi: views[vi].H, lambda vi: centres[vi], unchecked)
    return _budget(candidates, params, lambda vi: views[vi].H, lambda vi: centres[vi], unchecked,
                   np.concatenate(magnification) if magnification else np.zeros(0),
                   np.concatenate(strongest) if strongest else None, np.concatenate(yield_) if yield_ else None)


def _support_union(surfaces: Sequence[tuple[np.ndarray | None, int]]) -> tuple[np.ndarray, int] | None:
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
    """(T, S) bool for the tiles of the grid ``xs`` x ``ys`` (in :func:`make_tiles`'s order) and
    their VALID_SAMPLES^2 samples: whether the sample is nearer this tile's centre than any other's.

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


def least_magnification(view: VirtualView, origins: np.ndarray, size: int) -> np.ndarray:
    """(T,) for tiles at ``origins`` (T, 2): the smallest, over a 3x3 grid of points in the tile,
    of the warp's magnification along its worst axis (virtual px per original px: 1 / the smaller
    singular value of the Jacobian of the map virtual -> original). inf where no point is in front."""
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


def _budget(candidates: list[tuple[int, np.ndarray, float, float]], params: TileParams, view_H, view_centre, unchecked: int,
            magnification: np.ndarray, strongest: np.ndarray | None, expected_yield: np.ndarray | None) -> TileSet:
    """Skip over-magnified and blank tiles, then keep the ``max_tiles`` of the highest expected
    yield (ties: the most-seen plane; without a yield, the plain cap's order); the skipped ones
    are returned with their reasons."""
    n = len(candidates)
    reason = np.full(n, -1, np.int8)  # index into SKIP_REASONS, -1 = runs
    value = np.zeros(n)
    if params.max_magnification > 0:
        over = magnification > params.max_magnification
        reason[over], value[over] = SKIP_REASONS.index("magnified"), magnification[over]
    if strongest is not None and params.min_structure > 0:
        blank = (reason < 0) & (strongest < params.min_structure)
        reason[blank], value[blank] = SKIP_REASONS.index("blank"), strongest[blank]
    alive = np.flatnonzero(reason < 0)
    if expected_yield is not None:
        score = expected_yield
        on_plane = np.array([c[3] for c in candidates]) if n else np.zeros(0)
        order = alive[np.lexsort((-on_plane[alive], -score[alive]))]
    else:  # no image: the plain cap's order, its rank as the value
        order = alive[_plain_priority([candidates[i] for i in alive], params.tile_size, view_centre)]
        score = np.zeros(n)
        score[order] = np.arange(len(order))
    over_cap = order[params.max_tiles:]
    reason[over_cap], value[over_cap] = SKIP_REASONS.index("budget"), score[over_cap]
    kept = np.sort(order[:params.max_tiles])
    built = _build([candidates[i] for i in kept], dataclasses.replace(params, max_tiles=max(len(kept), 1)), view_H,
                   lambda vi: np.zeros(2))
    skipped_ids = np.flatnonzero(reason >= 0)
    footprints = _footprints([candidates[i] for i in skipped_ids], params.tile_size, view_H)
    skipped = tuple(SkippedTile(view=candidates[i][0], origin=np.asarray(candidates[i][1], np.float64), footprint=fp,
                                reason=SKIP_REASONS[reason[i]], value=float(value[i]))
                    for i, fp in zip(skipped_ids, footprints))
    return TileSet(tiles=built.tiles, requested=n + unchecked, capped=len(over_cap) > 0 or unchecked > 0,
                   size=built.size, skipped=skipped)


def _central(starts: np.ndarray, n: int) -> np.ndarray:
    """The ``n`` middle entries of ``starts``."""
    first = max(0, (len(starts) - n) // 2)
    return starts[first:first + n]


def grid_tiles(image_size: tuple[int, int], params: TileParams) -> TileSet:
    """Tiles over the raw image (no rectification), for the eval's "baseline-tiled" mode.

    Same cover, overlap, validity and cap rules as :func:`make_tiles`; each tile's H is a pure
    translation and ``view`` is -1.
    """
    w, h = image_size
    xs, ys = axis_starts(-0.5, w - 0.5, params), axis_starts(-0.5, h - 0.5, params)
    origins = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    s = params.tile_size
    # Exact overlap of each tile [o - 0.5, o + s - 0.5] with the image area.
    ox = np.clip(origins[:, 0] + s - 0.5, -0.5, w - 0.5) - np.clip(origins[:, 0] - 0.5, -0.5, w - 0.5)
    oy = np.clip(origins[:, 1] + s - 0.5, -0.5, h - 0.5) - np.clip(origins[:, 1] - 0.5, -0.5, h - 0.5)
    valid = ox * oy / (s * s)
    candidates = [(-1, o, float(f), 1.0) for o, f in zip(origins, valid) if f > 0 and f >= params.min_valid_fraction]
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    return _build(candidates, params, lambda vi: np.eye(3), lambda vi: centre)


def _build(candidates: list[tuple[int, np.ndarray, float, float]], params: TileParams, view_H, view_centre,
           unchecked: int = 0) -> TileSet:
    """Apply the plain cap (:func:`_plain_priority`) and make the Tile records; kept tiles stay
    in cover order. The plain cap serves the views that ask for the fewest tiles first, whole, so
    that a board keeps all its tiles next to a wall that asks for a hundred; it is what the paper's
    sliding window and the raw-image grid use. :func:`_budget` replaces it when the image is known.
    """
    size = params.tile_size
    requested = len(candidates)
    capped = requested + unchecked > params.max_tiles
    if requested > params.max_tiles:
        keep = np.sort(_plain_priority(candidates, size, view_centre)[:params.max_tiles])
        candidates = [candidates[i] for i in keep]
    footprints = _footprints(candidates, size, view_H)
    tiles = []
    for tid, (vi, origin, frac, on) in enumerate(candidates):
        H = translation(-origin[0], -origin[1]) @ view_H(vi)
        tiles.append(Tile(id=tid, view=vi, origin=origin.astype(np.float64), size=(size, size), H=H,
                          footprint=footprints[tid], valid_fraction=frac, plane_fraction=on))
    return TileSet(tiles=tuple(tiles), requested=requested + unchecked, capped=capped, size=(size, size))


def _plain_priority(candidates: list[tuple[int, np.ndarray, float, float]], size: int, view_centre) -> np.ndarray:
    """Candidate indices in the plain cap's order: the views that ask for the fewest tiles first,
    whole; within a view the tiles that see the most of the plane, then the most-seen, then those
    nearest the plane's centre."""
    n = len(candidates)
    if n == 0:
        return np.zeros(0, np.int64)
    view_ids = np.array([c[0] for c in candidates])
    seen = np.array([c[2] for c in candidates])
    on_plane = np.array([c[3] for c in candidates])
    origins = np.array([c[1] for c in candidates])
    centres = np.array([view_centre(vi) for vi in view_ids]).reshape(-1, 2)
    centre_dist = np.linalg.norm(origins + size / 2 - centres, axis=1)
    within = np.lexsort((centre_dist, -seen, -on_plane, view_ids))  # by view, most on the plane, seen, central
    rank = np.empty(n, np.int64)
    first_of_view = np.searchsorted(view_ids[within], view_ids[within])
    rank[within] = np.arange(n) - first_of_view
    asked = np.unique(view_ids, return_counts=True)
    view_asked = dict(zip(asked[0].tolist(), asked[1].tolist()))
    per_view = np.array([view_asked[v] for v in view_ids.tolist()])
    return np.lexsort((rank, view_ids, per_view))


def _footprints(candidates: list[tuple[int, np.ndarray, float, float]], size: int, view_H) -> np.ndarray:
    """(T, 4, 2) the candidates' corners in the original image; each view's inverse maps all its
    tiles' corners in one go."""
    corners = image_rectangle((size, size))
    footprints = np.zeros((len(candidates), 4, 2))
    view_ids = np.array([c[0] for c in candidates], np.int64)
    for vi in np.unique(view_ids):
        mine = np.flatnonzero(view_ids == vi)
        virtual = np.array([candidates[i][1] for i in mine])[:, None, :] + corners[None]
        footprints[mine] = apply_homography(np.linalg.inv(view_H(int(vi))), virtual.reshape(-1, 2)).reshape(-1, 4, 2)
    return footprints


def _seen_fractions(view: VirtualView, origins: np.ndarray, size: int, image_size: tuple[int, int]
                    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Shares (T,) of each tile (origins (T, 2) in virtual px) that the original image sees, and
    that see the view's plane (its support; the seen share when the support is unknown), and the
    samples themselves: original pixels u, v, whether each is seen and whether it sees the plane, each (T, S).

    Sampled on a VALID_SAMPLES^2 grid per tile: a sample is seen when it maps back in front of
    the camera (w > 0, see :func:`~hazviz.geometry.viewpoint.virtual_view`) and inside the image.
    """
    g = (np.arange(VALID_SAMPLES) + 0.5) * size / VALID_SAMPLES - 0.5
    offsets = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    pts = (origins[:, None, :] + offsets[None]).reshape(-1, 2)
    G = np.linalg.inv(view.H)
    back_w = homogeneous_w(G, pts)
    u, v = apply_homography(G, pts).T
    w, h = image_size
    with np.errstate(invalid="ignore"):
        seen = (back_w > 0) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    on_plane = seen.copy()
    if view.support is not None:
        s = view.support_stride
        rows = np.clip(np.round(v[seen]).astype(np.int64) // s, 0, view.support.shape[0] - 1)
        cols = np.clip(np.round(u[seen]).astype(np.int64) // s, 0, view.support.shape[1] - 1)
        on_plane[seen] = view.support[rows, cols]
    T = len(origins)
    return (seen.reshape(T, -1).mean(axis=1), on_plane.reshape(T, -1).mean(axis=1),
            (u.reshape(T, -1), v.reshape(T, -1), seen.reshape(T, -1), on_plane.reshape(T, -1)))


def warp_tiles(rgb: np.ndarray, tiles: TileSet) -> np.ndarray:
    """Warp every tile out of ``rgb`` (H, W, 3) -> (T, h, w, 3) uint8, bilinear, black border.

    Overlapping tiles of one view share pixels: each cluster of overlapping tiles is warped once
    over its bounding box, and the tiles are cut out of it, when that box is no larger than the
    tiles' summed area (a 50 % overlap block costs about a quarter of warping each tile).
    """
    w, h = tiles.size
    out = np.empty((len(tiles), h, w, 3), np.uint8)  # every tile is written below
    by_view: dict[int, list[Tile]] = {}
    for t in tiles.tiles:
        by_view.setdefault(t.view, []).append(t)
    for group in by_view.values():
        for cluster in overlapping_clusters(group):
            origins = np.array([t.origin for t in cluster], np.int64)
            lo, hi = origins.min(axis=0), origins.max(axis=0) + (w, h)
            union_w, union_h = int(hi[0] - lo[0]), int(hi[1] - lo[1])
            if len(cluster) > 1 and union_w * union_h <= len(cluster) * w * h:
                view_H = translation(-lo[0], -lo[1]) @ translation(*cluster[0].origin) @ cluster[0].H
                canvas = _warp(rgb, view_H, (union_w, union_h))
                for t, o in zip(cluster, origins - lo):
                    out[t.id] = canvas[o[1]:o[1] + h, o[0]:o[0] + w]
            else:
                for t in cluster:
                    out[t.id] = _warp(rgb, t.H, (w, h))
    return out


def overlapping_clusters(tiles: list[Tile]) -> list[list[Tile]]:
    """The tiles of one view grouped into clusters connected by overlap (union-find)."""
    parent = list(range(len(tiles)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    origins = np.array([t.origin for t in tiles]).reshape(-1, 2)
    size = np.array(tiles[0].size) if tiles else np.zeros(2)
    for i in range(len(tiles)):
        overlaps = np.all(np.abs(origins[i + 1:] - origins[i]) < size, axis=1)
        for j in np.flatnonzero(overlaps) + i + 1:
            parent[root(int(j))] = root(i)
    clusters: dict[int, list[Tile]] = {}
    for i, t in enumerate(tiles):
        clusters.setdefault(root(i), []).append(t)
    return list(clusters.values())


def _warp(rgb: np.ndarray, H: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return cv2.warpPerspective(rgb, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
