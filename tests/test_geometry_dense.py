"""Dense regions: one per cluster of overlapping tiles, covering what the tiles cover of the plane."""

import numpy as np
import pytest

import scenes
from hazviz.geometry.cloud import backproject
from hazviz.geometry.dense import CONTEXT, STRIDE, cut_tiles, dense_regions, pixels, rectangular_blocks, warp_regions
from hazviz.geometry.planes import find_planes
from hazviz.geometry.tiles import make_tiles, warp_tiles
from hazviz.geometry.tileset import Tile
from hazviz.geometry.viewpoint import virtual_view
from hazviz.params import Params

SIZE = (640, 360)
K = scenes.intrinsics(*SIZE, f=460.0)


@pytest.fixture(scope="module")
def board_and_wall():
    """A board at 45 degrees in front of a wall: two views, several tiles each."""
    specs = [scenes.PlaneSpec(np.array([0.1, 0.0, 1.3]), scenes.yawed_axes(45), half=(0.35, 0.3)),
             scenes.PlaneSpec(np.array([0, 0, 2.2]), scenes.yawed_axes(0), texture=scenes.checker(0.08))]
    rgb, depth, _ = scenes.render(specs, K, SIZE)
    params = Params()
    planes = find_planes(backproject(depth, K, rgb, params.cloud), params.planes)
    views = tuple(virtual_view(i, planes.planes[i], K, SIZE, params.view) for i in planes.accepted)
    tiles = make_tiles(views, SIZE, params.tiles)
    return rgb, views, tiles


def test_regions_cover_each_tile_inside_its_view_box_with_fewer_pixels(board_and_wall):
    _, views, tiles = board_and_wall
    regions = dense_regions(tiles, views)
    assert len(views) >= 2 and len(tiles) > len(regions) >= len(views)
    assert 0 < pixels(regions) < pixels(tiles)
    for r in regions.tiles:
        assert r.size[0] % STRIDE == 0 and r.size[1] % STRIDE == 0
        assert np.allclose(r.H, np.array([[1, 0, -r.origin[0]], [0, 1, -r.origin[1]], [0, 0, 1]]) @ views[r.view].H)
    for t in tiles.tiles:
        box = views[t.view].box
        lo = np.maximum(t.origin, np.floor(box[:2]) - CONTEXT)
        hi = np.minimum(t.origin + t.size, np.ceil(box[2:]) + CONTEXT)
        holders = [r for r in regions.tiles if r.view == t.view and np.all(r.origin <= lo)
                   and np.all(r.origin + r.size >= hi)]
        assert holders, f"tile {t.id}'s part inside its view's box is in no region"


def test_region_pixels_are_the_tile_warps_pixels(board_and_wall):
    rgb, views, tiles = board_and_wall
    regions = dense_regions(tiles, views)
    images = warp_regions(rgb, regions)
    assert [im.shape[:2] for im in images] == [(r.size[1], r.size[0]) for r in regions.tiles]
    cut, warped = cut_tiles(images, regions, tiles), warp_tiles(rgb, tiles)
    assert cut.shape == warped.shape
    covered = cut.any(axis=3)  # black outside the regions (beyond the box and its context)
    assert covered.mean() > 0.5
    diff = np.abs(cut.astype(np.int16) - warped.astype(np.int16))[covered]
    assert np.percentile(diff, 99) <= 2  # the same homography, warped over another window


def _tile(tid: int, x: float, y: float) -> Tile:
    return Tile(id=tid, view=0, origin=np.array([x, y]), size=(320, 320), H=np.eye(3),
                footprint=np.zeros((4, 2)), valid_fraction=1.0)


def test_an_l_shaped_cluster_is_split_into_row_blocks_that_cover_it():
    # three tiles in the top row, one below its left end: the box would hold 2.0x their union's rows
    step = 160
    cluster = [_tile(0, 0, 0), _tile(1, step, 0), _tile(2, 2 * step, 0), _tile(3, 4 * step, 0),
               _tile(4, 0, step), _tile(5, 0, 2 * step), _tile(6, 0, 3 * step)]
    blocks = rectangular_blocks(cluster)
    assert sorted(t.id for b in blocks for t in b) == list(range(7))  # every tile in exactly one block
    assert len(blocks) >= 2

    def box(tiles):
        o = np.array([t.origin for t in tiles])
        return np.concatenate([o.min(0), o.max(0) + 320])

    whole = box(cluster)
    area = sum(float(np.prod(box(b)[2:] - box(b)[:2])) for b in blocks)
    assert area < float(np.prod(whole[2:] - whole[:2]))
    # a compact cluster (a full 2 x 2 grid) stays one block
    grid = [_tile(i, x, y) for i, (x, y) in enumerate([(0, 0), (step, 0), (0, step), (step, step)])]
    assert rectangular_blocks(grid) == [grid]
