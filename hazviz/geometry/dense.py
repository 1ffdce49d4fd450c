"""Dense detector input: one rectified region per cluster of overlapping tiles, each pixel once.

At a tile overlap ``o`` every plane pixel lies in about ``1 / (1 - o)²`` tiles, so the CNN sees it
that often. The detector is fully convolutional, so the same boxes come from running it once over
the union of a cluster's tiles. A region is that union clipped to its view's box (what the camera sees of the
plane) plus :data:`CONTEXT` pixels of context, rounded out to the detector's stride. Regions are
:class:`~hazviz.geometry.tileset.Tile` records of their own size, so their boxes go through the same
back-projection and merge as the tiles' (:func:`hazviz.detect.merge.back_project_and_merge`).
The tiles themselves stay: they are the paper's method, the app shows them, and they decide which
parts of a plane are detected at all (cover, validity, the tile cap).
"""

from __future__ import annotations

import cv2
import numpy as np

from hazviz.geometry.homography import apply_homography, image_rectangle, translation
from hazviz.geometry.tiles import overlapping_clusters
from hazviz.geometry.tileset import Tile, TileSet
from hazviz.geometry.viewpoint import VirtualView

CONTEXT = 16  # px of image kept around a view's box: the CNN sees a sign at the box edge with some surround
STRIDE = 8  # region sides are multiples of the detector's output stride, so it needs no padding
# A cluster whose box holds more than this times its tiles' union (an L or a staircase the tile
# cap or skipped tiles left) is split into blocks of whole tile rows, each one rectangle.
SPLIT_RATIO = 1.2


def dense_regions(tiles: TileSet, views: tuple[VirtualView, ...], stride: int = STRIDE) -> TileSet:
    """The regions the detector runs on in dense mode: one per cluster of overlapping tiles.

    Args:
        tiles: the frame's tiles (:func:`~hazviz.geometry.tiles.make_tiles`).
        views: the virtual views the tiles' ``view`` indices refer to.
        stride: region sides are rounded up to a multiple of this.

    Returns:
        A TileSet of regions, each a :class:`Tile` with its own ``size``, ``origin`` (virtual px),
        ``H`` (original px -> region px) and ``footprint``; ``valid_fraction`` and
        ``plane_fraction`` are the area-weighted means of its tiles'. ``size`` is (0, 0): regions
        differ in size. ``requested`` and ``capped`` are the tiles'.
    """
    regions: list[Tile] = []
    by_view: dict[int | None, list[Tile]] = {}
    for t in tiles.tiles:
        by_view.setdefault(t.view, []).append(t)
    for vi, group in by_view.items():
        for cluster in (block for c in overlapping_clusters(group) for block in rectangular_blocks(c)):
            origins = np.array([t.origin for t in cluster], np.float64)
            lo = origins.min(axis=0)
            hi = (origins + np.array([t.size for t in cluster], np.float64)).max(axis=0)
            if vi is not None:  # a raw-image grid tile has no plane box to clip to
                box = np.asarray(views[vi].box, np.float64)
                lo = np.maximum(lo, np.floor(box[:2]) - CONTEXT)
                hi = np.minimum(hi, np.ceil(box[2:]) + CONTEXT)
            lo = np.floor(lo)
            size = np.maximum(np.ceil((hi - lo) / stride), 1).astype(np.int64) * stride
            # rounding up grows the region around its centre, not only to the right and down
            lo = lo - np.floor((size - (hi - lo)) / 2)
            w, h = int(size[0]), int(size[1])
            view_H = views[vi].H if vi is not None else np.eye(3)
            H = translation(-lo[0], -lo[1]) @ view_H
            footprint = apply_homography(np.linalg.inv(H), image_rectangle((w, h)))
            areas = np.array([t.size[0] * t.size[1] for t in cluster], np.float64)
            regions.append(Tile(id=len(regions), view=vi, origin=lo, size=(w, h), H=H, footprint=footprint,
                                valid_fraction=float(np.average([t.valid_fraction for t in cluster], weights=areas)),
                                plane_fraction=float(np.average([t.plane_fraction for t in cluster], weights=areas))))
    return TileSet(tiles=tuple(regions), requested=tiles.requested, capped=tiles.capped, size=(0, 0))


def rectangular_blocks(cluster: list[Tile]) -> list[list[Tile]]:
    """``cluster`` itself when its box is nearly its tiles' union, else its tiles in blocks whose
    boxes are their unions: each row of tiles is cut at its gaps into runs, and the runs of
    consecutive rows with the same horizontal extent make one block.

    Neighbouring blocks overlap by the tiles' own overlap, so a sign that fits in a tile still
    fits whole in one block.
    """
    if len(cluster) < 3:
        return [cluster]
    origins = np.array([t.origin for t in cluster], np.float64)
    sizes = np.array([t.size for t in cluster], np.float64)
    lo, hi = origins.min(axis=0), (origins + sizes).max(axis=0)
    cell = 8.0
    mask = np.zeros((int(np.ceil((hi[1] - lo[1]) / cell)), int(np.ceil((hi[0] - lo[0]) / cell))), bool)
    for o, sz in zip(origins - lo, sizes):
        x0, y0 = int(o[0] // cell), int(o[1] // cell)
        mask[y0:y0 + int(np.ceil(sz[1] / cell)), x0:x0 + int(np.ceil(sz[0] / cell))] = True
    if mask.size <= SPLIT_RATIO * mask.sum():
        return [cluster]
    runs: list[tuple[float, tuple[float, float], list[Tile]]] = []  # (row y, x extent, tiles)
    for y in sorted({float(t.origin[1]) for t in cluster}):
        row = sorted((t for t in cluster if float(t.origin[1]) == y), key=lambda t: float(t.origin[0]))
        run = [row[0]]
        for t in row[1:]:
            if t.origin[0] < run[-1].origin[0] + run[-1].size[0]:
                run.append(t)
            else:
                runs.append((y, (float(run[0].origin[0]), float(run[-1].origin[0] + run[-1].size[0])), run))
                run = [t]
        runs.append((y, (float(run[0].origin[0]), float(run[-1].origin[0] + run[-1].size[0])), run))
    blocks: list[tuple[float, tuple[float, float], list[Tile]]] = []  # (last row y, x extent, tiles)
    for y, extent, tiles in runs:
        for k, (last_y, block_extent, block) in enumerate(blocks):
            if block_extent == extent and y - last_y < block[0].size[1]:
                blocks[k] = (y, extent, block + tiles)
                break
        else:
            blocks.append((y, extent, list(tiles)))
    return [block for _, _, block in blocks]


def warp_regions(rgb: np.ndarray, regions: TileSet) -> list[np.ndarray]:
    """Warp every region out of ``rgb`` (H, W, 3) -> one (h, w, 3) uint8 image per region,
    bilinear with a black border, exactly as the tiles are warped."""
    return [cv2.warpPerspective(rgb, r.H, r.size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=(0, 0, 0)) for r in regions.tiles]


def cut_tiles(region_images: list[np.ndarray], regions: TileSet, tiles: TileSet) -> np.ndarray:
    """The tile images cut out of the warped regions -> (T, h, w, 3) uint8, for display.

    A tile's pixels outside its region (beyond the view's box and its context) are black. Each
    tile lies in the region of its own cluster, found by its origin.
    """
    w, h = tiles.size
    out = np.zeros((len(tiles), h, w, 3), np.uint8)
    for t in tiles.tiles:
        for r, img in zip(regions.tiles, region_images):
            if r.view != t.view:
                continue
            off = np.round(t.origin - r.origin).astype(np.int64)
            x0, y0 = max(off[0], 0), max(off[1], 0)
            x1, y1 = min(off[0] + w, r.size[0]), min(off[1] + h, r.size[1])
            if x1 <= x0 or y1 <= y0:
                continue
            out[t.id, y0 - off[1]:y1 - off[1], x0 - off[0]:x1 - off[0]] = img[y0:y1, x0:x1]
    return out


def pixels(tileset: TileSet) -> int:
    """Detector input pixels of a TileSet: the sum of its tiles' or regions' areas."""
    return int(sum(t.size[0] * t.size[1] for t in tileset.tiles))
