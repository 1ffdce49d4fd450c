"""Tile boxes back to the original image, the cross-tile "extended NMS", and the raw-image baseline.

The extended NMS of the paper was never published; hazviz's rule (:func:`back_project_and_merge`):

1. Every tile box's four corners go through ``H_tile⁻¹`` to a quadrilateral in the original image
   (kept for display). The box that is compared and evaluated is, with ``merge.box_from = tips``,
   the axis-aligned box of the back-projected *edge midpoints* of the tile box, clipped
   to the image: a diamond placard's tips are the midpoints of its box's edges, so this is the box
   of the projected diamond, which is how the ground truth is defined. The box around the
   back-projected corners (``corners``) is wider and taller than the sign under strong perspective,
   because the corners of a diamond's box lie off the sign, at other depths.
2. A box closer than ``merge.edge_margin`` tile pixels to an edge of its tile is *edge-cut*: the
   sign probably continues past the tile edge, and where tiles overlap a neighbouring tile sees it whole.
3. With ``merge.inside_plane``, a box whose centre falls outside its plane's outline is dropped
   (tested in virtual pixels, where the outline lives; raw-image grid tiles, whose ``view`` is None, skip this).
4. One greedy class-aware NMS over the boxes of every tile and every plane. Inner boxes go first,
   best score first, then edge-cut boxes, best score first. A box is suppressed by an earlier kept
   box of its class when their IoU exceeds ``merge.iou``; an edge-cut box is also suppressed when
   more than ``merge.iou`` of its own area lies inside an earlier kept box (a half sign inside the
   whole one has a small IoU with it). So an edge-cut box survives only where no tile saw that sign
   whole, e.g. at the image border, and it never suppresses an inner box.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from hazviz.detect import Detections, Detector
from hazviz.detect.boxes import box_corners, letterbox, nms, plain_detections
from hazviz.geometry.homography import apply_homography
from hazviz.geometry.tileset import TileSet
from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import DetectorParams, MergeParams


def back_project(boxes: np.ndarray, H_tile: np.ndarray) -> np.ndarray:
    """(D, 4) tile-pixel boxes -> (D, 4, 2) quadrilaterals (TL, TR, BR, BL) in original pixels.

    ``H_tile`` (3, 3) maps original pixels to tile pixels, so the corners go through its inverse.
    """
    corners = box_corners(np.asarray(boxes, np.float32).reshape(-1, 4)).reshape(-1, 2)
    return apply_homography(np.linalg.inv(H_tile), corners).reshape(-1, 4, 2).astype(np.float32)


def box_tips(boxes: np.ndarray) -> np.ndarray:
    """(D, 4) ``x0, y0, x1, y1`` -> (D, 4, 2) edge midpoints: top, right, bottom, left (a diamond's tips)."""
    x0, y0, x1, y1 = (boxes[:, i] for i in range(4))
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    return np.stack([np.stack([xm, y0], 1), np.stack([x1, ym], 1), np.stack([xm, y1], 1), np.stack([x0, ym], 1)], 1)


def edge_cut(boxes: np.ndarray, tile_size: tuple[int, int], margin: float) -> np.ndarray:
    """(D,) True for (D, 4) tile-pixel boxes within ``margin`` px of an edge of a (width, height) tile."""
    w, h = tile_size
    return ((boxes[:, 0] < margin) | (boxes[:, 1] < margin)
            | (boxes[:, 2] > w - margin) | (boxes[:, 3] > h - margin))


def back_project_and_merge(tile_dets: Sequence[Detections], tiles: TileSet, views: Sequence[VirtualView],
                           image_size: tuple[int, int], params: MergeParams) -> Detections:
    """Per-tile detections -> merged detections in original pixels (the rule is in the module docstring).

    Args:
        tile_dets: one :class:`Detections` per tile, in that tile's pixels.
        tiles: the tiles, ``tiles.tiles[t]`` for ``tile_dets[t]``.
        views: the virtual views the tiles' ``view`` indices refer to.
        image_size: (width, height) of the original image.
        params: the merge parameters.

    Returns:
        Detections with ``quads`` (D, 4, 2) the back-projected quadrilaterals, ``boxes`` their
        clipped axis-aligned boxes and ``tiles`` the tile each came from, best score first.
    """
    if len(tile_dets) != len(tiles):
        raise ValueError(f"{len(tile_dets)} per-tile detections for {len(tiles)} tiles")
    w, h = image_size
    parts: list[tuple[np.ndarray, ...]] = []
    for tile, dets in zip(tiles.tiles, tile_dets):
        if len(dets) == 0:
            continue
        keep = np.ones(len(dets), bool)
        if params.inside_plane and tile.view is not None:
            centres = (dets.boxes[:, :2] + dets.boxes[:, 2:]) / 2 + np.asarray(tile.origin, np.float32)
            keep = inside_polygon(centres, views[tile.view].outline)
        if not keep.any():
            continue
        tile_boxes = dets.boxes[keep]
        quads = back_project(tile_boxes, tile.H)
        if params.box_from == "tips":
            tips = apply_homography(np.linalg.inv(tile.H), box_tips(tile_boxes).reshape(-1, 2)).reshape(-1, 4, 2)
        else:
            tips = quads
        boxes = np.concatenate([tips.min(1), tips.max(1)], 1)
        boxes = np.clip(boxes, 0, [w, h, w, h]).astype(np.float32)
        parts.append((boxes, dets.scores[keep], dets.classes[keep], quads,
                      np.full(len(boxes), tile.id, np.int64), edge_cut(tile_boxes, tile.size, params.edge_margin)))
    if not parts:
        return Detections.empty()
    boxes, scores, classes, quads, tile_ids, cut = (np.concatenate(p) for p in zip(*parts))
    seen = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])  # a box wholly outside the image clips to nothing
    boxes, scores, classes, quads, tile_ids, cut = (a[seen] for a in (boxes, scores, classes, quads, tile_ids, cut))
    order = np.lexsort((-scores, cut))  # inner boxes first, then by score
    keep = nms(boxes, scores, classes, params.iou, order=order, containment=cut)
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    return Detections(boxes=boxes[keep], scores=scores[keep], classes=classes[keep], quads=quads[keep],
                      tiles=tile_ids[keep])


def detections_in_tiles(region_dets: Sequence[Detections], regions: TileSet, tiles: TileSet) -> list[Detections]:
    """Dense-mode detections seen per tile: for each tile, the region detections of its view that
    lie wholly inside it, in that tile's pixels (what the tile view and the diagnosis show).

    Args:
        region_dets: one :class:`Detections` per region, in that region's pixels.
        regions: the dense regions (:func:`hazviz.geometry.dense.dense_regions`).
        tiles: the tiles the regions were made from.
    """
    out = []
    for t in tiles.tiles:
        w, h = t.size
        parts = []
        for r, dets in zip(regions.tiles, region_dets):
            if r.view != t.view or not len(dets):
                continue
            boxes = dets.boxes + np.tile(np.asarray(r.origin - t.origin, np.float32), 2)
            inside = (boxes[:, 0] >= -0.5) & (boxes[:, 1] >= -0.5) & (boxes[:, 2] <= w + 0.5) & (boxes[:, 3] <= h + 0.5)
            if inside.any():
                parts.append(plain_detections(np.clip(boxes[inside], 0, [w, h, w, h]), dets.scores[inside],
                                              dets.classes[inside], np.full(int(inside.sum()), t.id)))
        if not parts:
            out.append(Detections.empty())
            continue
        d = Detections(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("boxes", "scores", "classes", "quads", "tiles")))
        out.append(d.select(np.argsort(-d.scores, kind="stable")))
    return out


def inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(N,) True for (N, 2) points inside or on the (P, 2) polygon (even-odd rule).

    The same answer as ``cv2.pointPolygonTest(polygon, point, False) >= 0`` for every point,
    vertices and edges included: the same crossing test on float32 coordinates, for all points
    and edges at once.
    """
    poly = np.asarray(polygon, np.float32).reshape(-1, 2)
    pts = np.asarray(points, np.float32).reshape(-1, 2)
    if len(poly) < 3 or not len(pts):
        return np.zeros(len(pts), bool)
    px, py = pts[:, :1], pts[:, 1:]                        # (N, 1)
    vx, vy = poly[None, :, 0], poly[None, :, 1]            # (1, P) edge ends
    v0x, v0y = np.roll(vx, 1, axis=1), np.roll(vy, 1, axis=1)  # (1, P) edge starts
    # edges that cannot cross the ray to the right of the point; on one of them only an exact hit counts
    skip = ((v0y <= py) & (vy <= py)) | ((v0y > py) & (vy > py)) | ((v0x < px) & (vx < px))
    on_vertex_or_flat_edge = skip & (py == vy) & (
        (px == vx) | ((py == v0y) & (((v0x <= px) & (px <= vx)) | ((vx <= px) & (px <= v0x)))))
    dist = ((py - v0y).astype(np.float64) * (vx - v0x).astype(np.float64)
            - (px - v0x).astype(np.float64) * (vy - v0y).astype(np.float64))
    on_edge = ~skip & (dist == 0)
    crossings = (~skip & (np.where(vy < v0y, -dist, dist) > 0)).sum(1)
    return (on_vertex_or_flat_edge | on_edge).any(1) | (crossings % 2 == 1)


def detect_baseline(detector: Detector, rgb: np.ndarray, params: DetectorParams) -> Detections:
    """The paper's baseline: the same detector on the raw (H, W, 3) image, its long side resized to
    ``detector.baseline_size``, with the same thresholds; boxes in original pixels."""
    h, w = rgb.shape[:2]
    s = params.baseline_size / max(w, h)
    resized, lb = letterbox(rgb, (max(1, round(w * s)), max(1, round(h * s))))
    det = detector.detect([resized], params.confidence, params.nms_iou)[0]
    return plain_detections(lb.to_image(det.boxes, (w, h)), det.scores, det.classes)
