"""Back-projection of tile boxes and the cross-tile merge, on hand-built tiles with known homographies."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hazviz.detect.merge import back_project, back_project_and_merge, detect_baseline, inside_polygon
from hazviz.detect.boxes import plain_detections
from hazviz.geometry.homography import translation
from hazviz.geometry.tileset import Tile, TileSet
from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import DetectorParams, MergeParams

TILE = 320


def make_tile(tid: int, view_H: np.ndarray, origin=(0.0, 0.0), view: int | None = 0) -> Tile:
    H = translation(-origin[0], -origin[1]) @ view_H
    corners = np.array([[0, 0], [TILE, 0], [TILE, TILE], [0, TILE]], np.float32)
    footprint = cv2.perspectiveTransform(corners[None], np.linalg.inv(H))[0]
    return Tile(id=tid, view=view, origin=np.array(origin), size=(TILE, TILE), H=H, footprint=footprint,
                valid_fraction=1.0)


def make_view(H: np.ndarray, outline) -> VirtualView:
    return VirtualView(plane=0, R=np.eye(3), center=np.zeros(3), K=np.eye(3), H=H,
                       outline=np.asarray(outline, float), box=np.array([0, 0, 1000, 1000], float))


def test_back_projection_maps_a_tile_box_onto_its_quadrilateral():
    # A perspective H chosen so that the known quadrilateral in the original image maps onto the box.
    quad = np.array([[410.0, 212.0], [555.0, 230.0], [548.0, 371.0], [402.0, 340.0]], np.float32)
    box = np.array([[100.0, 80.0, 220.0, 200.0]], np.float32)
    box_corners = np.array([[100, 80], [220, 80], [220, 200], [100, 200]], np.float32)
    H = cv2.getPerspectiveTransform(quad, box_corners).astype(np.float64)
    np.testing.assert_allclose(back_project(box, H)[0], quad, atol=1e-3)

    tile = make_tile(0, H)
    tiles = TileSet((tile,), 1, False)
    views = (make_view(H, [[0, 0], [320, 0], [320, 320], [0, 320]]),)
    dets = [plain_detections(box, [0.8], [4])]
    merged = back_project_and_merge(dets, tiles, views, (1280, 720), MergeParams(box_from="corners"))
    np.testing.assert_allclose(merged.quads[0], quad, atol=1e-3)
    np.testing.assert_allclose(merged.boxes[0], [quad[:, 0].min(), quad[:, 1].min(), quad[:, 0].max(), quad[:, 1].max()],
                               atol=1e-3)
    assert merged.classes.tolist() == [4] and merged.tiles.tolist() == [0]

    # box_from=tips: the box of the back-projected edge midpoints, i.e. of a diamond inscribed in the tile box
    tips_tile = np.array([[160, 80], [220, 140], [160, 200], [100, 140]], np.float32)
    tips = cv2.perspectiveTransform(tips_tile[None], np.linalg.inv(H))[0]
    diamond = back_project_and_merge(dets, tiles, views, (1280, 720), MergeParams(box_from="tips"))
    np.testing.assert_allclose(diamond.boxes[0], [*tips.min(0), *tips.max(0)], atol=1e-3)
    np.testing.assert_allclose(diamond.quads[0], quad, atol=1e-3)  # the display quad is still the box's corners
    inner = diamond.boxes[0]
    outer = merged.boxes[0]
    assert (inner[:2] >= outer[:2] - 1e-3).all() and (inner[2:] <= outer[2:] + 1e-3).all()
    assert (inner[2] - inner[0]) * (inner[3] - inner[1]) < 0.97 * (outer[2] - outer[0]) * (outer[3] - outer[1])


@pytest.fixture
def two_overlapping_tiles():
    """Two tiles of a view that is the original image scaled by 2, overlapping by half (160 px)."""
    view_H = np.diag([2.0, 2.0, 1.0])
    view = make_view(view_H, [[0, 0], [640, 0], [640, 320], [0, 320]])
    tiles = TileSet((make_tile(0, view_H, (0, 0)), make_tile(1, view_H, (160, 0))), 2, False)
    return tiles, (view,)


def test_merge_keeps_one_box_per_sign_across_overlapping_tiles(two_overlapping_tiles):
    tiles, views = two_overlapping_tiles
    # Sign A at virtual x 180..300: whole in both tiles (tile 1 sees it at 20..140).
    # Sign B at virtual x 250..370: whole in tile 1 (90..210), cut by tile 0's right edge (250..320),
    # and the cut box scores higher.
    tile0 = plain_detections([[180, 100, 300, 220], [250, 40, 320, 160]], [0.7, 0.95], [2, 5])
    tile1 = plain_detections([[20, 101, 140, 221], [90, 40, 210, 160]], [0.8, 0.6], [2, 5])
    merged = back_project_and_merge([tile0, tile1], tiles, views, (1280, 720), MergeParams(iou=0.4, edge_margin=8))
    assert len(merged) == 2
    by_class = {int(c): (b, t, s) for c, b, t, s in zip(merged.classes, merged.boxes, merged.tiles, merged.scores)}
    box_a, tile_a, score_a = by_class[2]
    np.testing.assert_allclose(box_a, [90, 50.5, 150, 110.5], atol=1e-4)  # the better-scoring tile-1 box, halved
    assert tile_a == 1 and score_a == pytest.approx(0.8)
    box_b, tile_b, _ = by_class[5]
    np.testing.assert_allclose(box_b, [125, 20, 185, 80], atol=1e-4)  # the whole box, not the higher-scoring cut one
    assert tile_b == 1


def test_merge_keeps_two_distinct_neighbouring_signs(two_overlapping_tiles):
    tiles, views = two_overlapping_tiles
    # Two signs of the same class side by side, 10 virtual px apart, both seen in both tiles.
    tile0 = plain_detections([[170, 100, 230, 160], [240, 100, 300, 160]], [0.9, 0.85], [10, 10])
    tile1 = plain_detections([[10, 100, 70, 160], [80, 100, 140, 160]], [0.88, 0.9], [10, 10])
    merged = back_project_and_merge([tile0, tile1], tiles, views, (1280, 720), MergeParams())
    assert len(merged) == 2
    np.testing.assert_allclose(np.sort(merged.boxes[:, 0]), [85, 120], atol=1e-4)


def test_edge_cut_box_survives_where_no_tile_sees_the_sign_whole(two_overlapping_tiles):
    tiles, views = two_overlapping_tiles
    tile1 = plain_detections([[260, 40, 320, 160]], [0.6], [3])  # cut by the right edge of the last tile
    merged = back_project_and_merge([plain_detections(np.zeros((0, 4)), [], []), tile1], tiles, views,
                                    (1280, 720), MergeParams())
    assert merged.classes.tolist() == [3]


def test_inside_plane_drops_boxes_centred_off_the_plane():
    view_H = np.eye(3)
    view = make_view(view_H, [[0, 0], [200, 0], [200, 320], [0, 320]])  # plane covers x < 200
    tiles = TileSet((make_tile(0, view_H),), 1, False)
    dets = plain_detections([[50, 50, 150, 150], [220, 50, 300, 150]], [0.9, 0.9], [1, 1])
    inside = back_project_and_merge([dets], tiles, (view,), (640, 480), MergeParams(inside_plane=True))
    assert inside.boxes[:, 0].tolist() == [50]
    everything = back_project_and_merge([dets], tiles, (view,), (640, 480), MergeParams(inside_plane=False))
    assert len(everything) == 2
    # grid tiles (view -1) have no plane to test against
    grid = TileSet((make_tile(0, view_H, view=None),), 1, False)
    assert len(back_project_and_merge([dets], grid, (), (640, 480), MergeParams(inside_plane=True))) == 2


class RecordingDetector:
    """A Detector that reports one box at fixed input pixels and records the image sizes it was given."""

    input_size = (320, 320)
    class_names = {1: "explosive"}

    def __init__(self):
        self.sizes = []

    def detect(self, images, confidence, nms_iou):
        self.sizes.append([im.shape[:2] for im in images])
        return [plain_detections([[64, 32, 128, 96]], [0.9], [1]) for _ in images]


def test_baseline_resizes_the_long_side_and_maps_boxes_back():
    det = RecordingDetector()
    out = detect_baseline(det, np.zeros((720, 1280, 3), np.uint8), DetectorParams(baseline_size=640))
    assert det.sizes == [[(360, 640)]]
    np.testing.assert_allclose(out.boxes[0], [128, 64, 256, 192], atol=1e-3)
    assert out.tiles.tolist() == [-1]


def _cv2_inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    contour = np.asarray(polygon, np.float32).reshape(-1, 1, 2)
    return np.array([cv2.pointPolygonTest(contour, (float(x), float(y)), False) >= 0 for x, y in points], bool)


def test_inside_polygon_agrees_with_opencv_inside_outside_and_on_the_boundary():
    rng = np.random.default_rng(3)
    concave = np.array([[0, 0], [10, 0], [10, 10], [5, 4], [0, 10]], np.float32)
    square = np.array([[2, 2], [8, 2], [8, 8], [2, 8]], np.float32)
    polygons = [concave, square, square[::-1]] + [rng.uniform(0, 10, (k, 2)).astype(np.float32) for k in (3, 5, 8, 8)]
    for poly in polygons:
        edges = np.roll(poly, -1, 0) - poly
        on_boundary = np.concatenate([poly, poly + 0.5 * edges, poly + 0.25 * edges])  # vertices and points on edges
        grid = np.stack(np.meshgrid(np.arange(-1, 12), np.arange(-1, 12)), -1).reshape(-1, 2)  # hits axis-aligned edges
        points = np.concatenate([rng.uniform(-2, 12, (400, 2)), on_boundary, grid]).astype(np.float32)
        got = inside_polygon(points, poly)
        assert np.array_equal(got, _cv2_inside(points, poly)), poly
    assert 0 < inside_polygon(points, polygons[0]).sum() < len(points)
    assert inside_polygon(square, square).all()  # vertices count as inside
    assert not inside_polygon(np.array([[5.0, 5.0]]), square[:2]).any()  # fewer than 3 vertices: nothing inside
    assert inside_polygon(np.zeros((0, 2)), square).shape == (0,)
