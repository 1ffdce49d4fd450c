"""Sliding tiles over a virtual view and their warps out of the original image.

Each view's clipped box is covered by tiles of ``tiles.tile_size`` at ``tiles.overlap``
(:func:`axis_starts`); the tiles the camera hardly sees are dropped, and the rest go to the budget
(:mod:`hazviz.geometry.budget`), or to the plain cap when no budget rule is on
(:func:`~hazviz.geometry.tileset.build_tiles`). The records live in :mod:`hazviz.geometry.tileset`.
"""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from hazviz.geometry.budget import FrameStructure, TileEvidence, apply_budget, budget_applies, budget_reads_image
from hazviz.geometry.homography import translation
from hazviz.geometry.tileset import Tile, TileCandidate, TileSet, ViewCover, build_tiles, sample_tiles
from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import TileParams

MAX_CANDIDATES = 10_000  # most tiles per view whose visibility is measured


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
    structure = FrameStructure.measure(rgb, surfaces) if rgb is not None and budget_reads_image(params) else None
    candidates: list[TileCandidate] = []
    evidence: list[TileEvidence] = []
    unchecked = 0  # tiles of absurdly large covers that were never looked at (they count as requested)
    for vi, view in enumerate(views):
        cover = cover_view(view, image_size, params)
        if cover is None:
            continue
        unchecked += cover.unchecked
        frac, on = cover.samples.seen_fraction[cover.keep], cover.samples.plane_fraction[cover.keep]
        candidates += [TileCandidate(vi, o, float(f), float(p)) for o, f, p in zip(cover.origins[cover.keep], frac, on)]
        evidence.append(TileEvidence.of_view(view, cover, params, structure))
    centres = [v.outline.mean(axis=0) if len(v.outline) else np.zeros(2) for v in views]
    view_H, view_centre = (lambda vi: views[vi].H), (lambda vi: centres[vi])
    if not budget_applies(params, structure):  # no budget: the paper's cover, cut by the plain cap
        return build_tiles(candidates, params, view_H, view_centre, unchecked)
    return apply_budget(candidates, params, view_H, view_centre, unchecked, TileEvidence.concat(evidence))


def cover_view(view: VirtualView, image_size: tuple[int, int], params: TileParams) -> ViewCover | None:
    """The tile grid over ``view``'s clipped box, its samples, and which tiles are seen enough to
    be candidates; None when the box is empty."""
    x0, y0, x1, y1 = view.box
    if x1 <= x0 or y1 <= y0:
        return None
    xs, ys = axis_starts(x0, x1, params), axis_starts(y0, y1, params)
    unchecked = 0
    if len(xs) * len(ys) > MAX_CANDIDATES:
        # A grazing plane at a high focal scale and a tiny stride: keep the central window.
        side = int(np.sqrt(MAX_CANDIDATES))
        unchecked = len(xs) * len(ys)
        xs, ys = _central(xs, side), _central(ys, side)
        unchecked -= len(xs) * len(ys)
    origins = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    samples = sample_tiles(view, origins, params.tile_size, image_size)
    valid, on_plane = samples.seen_fraction, samples.plane_fraction
    # A tile that sees none of its plane only shows what stands in front of it. At
    # min_valid_fraction = 0 (the paper's setting) every tile the camera sees is kept.
    keep = (valid > 0) & (valid >= params.min_valid_fraction) & ((on_plane > 0) | (params.min_valid_fraction == 0))
    return ViewCover(xs=xs, ys=ys, origins=origins, samples=samples, keep=keep, unchecked=unchecked)


def _central(starts: np.ndarray, n: int) -> np.ndarray:
    """The ``n`` middle entries of ``starts``."""
    first = max(0, (len(starts) - n) // 2)
    return starts[first:first + n]


def grid_tiles(image_size: tuple[int, int], params: TileParams) -> TileSet:
    """Tiles over the raw image (no rectification), for the eval's "baseline-tiled" mode.

    Same cover, overlap, validity and cap rules as :func:`make_tiles`; each tile's H is a pure
    translation and ``view`` is None.
    """
    w, h = image_size
    xs, ys = axis_starts(-0.5, w - 0.5, params), axis_starts(-0.5, h - 0.5, params)
    origins = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    s = params.tile_size
    # Exact overlap of each tile [o - 0.5, o + s - 0.5] with the image area.
    ox = np.clip(origins[:, 0] + s - 0.5, -0.5, w - 0.5) - np.clip(origins[:, 0] - 0.5, -0.5, w - 0.5)
    oy = np.clip(origins[:, 1] + s - 0.5, -0.5, h - 0.5) - np.clip(origins[:, 1] - 0.5, -0.5, h - 0.5)
    valid = ox * oy / (s * s)
    candidates = [TileCandidate(None, o, float(f), 1.0) for o, f in zip(origins, valid)
                  if f > 0 and f >= params.min_valid_fraction]
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    return build_tiles(candidates, params, lambda view: np.eye(3), lambda view: centre)


def warp_tiles(rgb: np.ndarray, tiles: TileSet) -> np.ndarray:
    """Warp every tile out of ``rgb`` (H, W, 3) -> (T, h, w, 3) uint8, bilinear, black border.

    Overlapping tiles of one view share pixels: each cluster of overlapping tiles is warped once
    over its bounding box, and the tiles are cut out of it, when that box is no larger than the
    tiles' summed area (at an overlap of one half a block costs about a quarter of warping each tile).
    """
    w, h = tiles.size
    out = np.empty((len(tiles), h, w, 3), np.uint8)  # every tile is written below
    by_view: dict[int | None, list[Tile]] = {}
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
