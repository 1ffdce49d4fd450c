"""Sliding tiles over a virtual view, and their warps out of the original image."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hazviz.geometry.homography import apply_homography, homogeneous_w, image_rectangle, translation
from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import TileParams

VALID_SAMPLES = 12  # samples per tile side used to measure the share of a tile the camera sees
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
class TileSet:
    """The tiles of one frame.

    Attributes:
        tiles: the kept tiles, ordered by view, then row, then column.
        requested: tiles the cover asked for (with enough valid area) before the cap.
        capped: True when ``max_tiles`` cut the cover (the most-seen tiles were kept).
        size: (width, height) of every tile, also when there is none.
    """

    tiles: tuple[Tile, ...]
    requested: int
    capped: bool
    size: tuple[int, int] = (0, 0)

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


def make_tiles(views: tuple[VirtualView, ...], image_size: tuple[int, int], params: TileParams) -> TileSet:
    """Cover each view's clipped box with tiles, drop the ones the camera hardly sees, cap the count.

    Args:
        views: the virtual views, each with its clipped ``box``.
        image_size: (W, H) of the original image.
        params: tile size, overlap, cover rule, ``min_valid_fraction`` and ``max_tiles``.
    """
    size = params.tile_size
    candidates: list[tuple[int, np.ndarray, float, float]] = []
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
        valid, on_plane = _seen_fractions(view, origins, size, image_size)
        for origin, frac, on in zip(origins, valid, on_plane):
            # A tile that sees none of its plane only shows what stands in front of it. At
            # min_valid_fraction = 0 (the paper's setting) every tile the camera sees is kept.
            if frac > 0 and frac >= params.min_valid_fraction and (on > 0 or params.min_valid_fraction == 0):
                candidates.append((vi, origin, float(frac), float(on)))
    centres = [views[vi].outline.mean(axis=0) if len(views[vi].outline) else np.zeros(2) for vi in range(len(views))]
    return _build(candidates, params, lambda vi: views[vi].H, lambda vi: centres[vi], unchecked)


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
    """Apply the cap and make the Tile records.

    The cap serves the views that ask for the fewest tiles first, whole: a board keeps all its
    tiles next to a wall that asks for a hundred, and the wall gets what is left (signs hang on
    boards, doors and boxes more often than a wall is covered in them). Within a view it keeps
    the tiles that see the most of the plane, then the most-seen, then those nearest the plane's
    centre. Kept tiles stay in cover order.
    """
    size = params.tile_size
    requested = len(candidates)
    capped = requested + unchecked > params.max_tiles
    if requested > params.max_tiles:
        view_ids = np.array([c[0] for c in candidates])
        seen = np.array([c[2] for c in candidates])
        on_plane = np.array([c[3] for c in candidates])
        origins = np.array([c[1] for c in candidates])
        centres = np.array([view_centre(vi) for vi in view_ids]).reshape(-1, 2)
        centre_dist = np.linalg.norm(origins + size / 2 - centres, axis=1)
        within = np.lexsort((centre_dist, -seen, -on_plane, view_ids))  # by view, most on the plane, seen, central
        rank = np.empty(requested, np.int64)
        first_of_view = np.searchsorted(view_ids[within], view_ids[within])
        rank[within] = np.arange(requested) - first_of_view
        asked = np.unique(view_ids, return_counts=True)
        view_asked = dict(zip(asked[0].tolist(), asked[1].tolist()))
        per_view = np.array([view_asked[v] for v in view_ids.tolist()])
        keep = np.sort(np.lexsort((rank, view_ids, per_view))[:params.max_tiles])
        candidates = [candidates[i] for i in keep]
    corners = image_rectangle((size, size))
    # Footprints: each view's inverse maps all its tiles' corners in one go.
    footprints = np.zeros((len(candidates), 4, 2))
    view_ids = np.array([c[0] for c in candidates], np.int64)
    for vi in np.unique(view_ids):
        mine = np.flatnonzero(view_ids == vi)
        virtual = np.array([candidates[i][1] for i in mine])[:, None, :] + corners[None]
        footprints[mine] = apply_homography(np.linalg.inv(view_H(int(vi))), virtual.reshape(-1, 2)).reshape(-1, 4, 2)
    tiles = []
    for tid, (vi, origin, frac, on) in enumerate(candidates):
        H = translation(-origin[0], -origin[1]) @ view_H(vi)
        tiles.append(Tile(id=tid, view=vi, origin=origin.astype(np.float64), size=(size, size), H=H,
                          footprint=footprints[tid], valid_fraction=frac, plane_fraction=on))
    return TileSet(tiles=tuple(tiles), requested=requested + unchecked, capped=capped, size=(size, size))


def _seen_fractions(view: VirtualView, origins: np.ndarray, size: int,
                    image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Shares (T,) of each tile (origins (T, 2) in virtual px) that the original image sees, and
    that see the view's plane (its support; the seen share when the support is unknown).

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
    return seen.reshape(len(origins), -1).mean(axis=1), on_plane.reshape(len(origins), -1).mean(axis=1)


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
