"""Tiles: cover of the clipped box, overlap, cap, visibility, footprints and warps."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

import scenes
from hazviz.geometry.cloud import backproject
from hazviz.geometry.homography import apply_homography, box_lines_through, clip_polygon, image_rectangle, polygon_area
from hazviz.geometry.planes import find_planes
from hazviz.geometry.tiles import grid_tiles, make_tiles, tile_stride, warp_tiles
from hazviz.geometry.viewpoint import virtual_view, visible_box
from hazviz.params import Params, TileParams

SIZE = (640, 360)
K = scenes.intrinsics(*SIZE, f=460.0)
ALL = dict(max_tiles=1000, min_valid_fraction=0.0, max_magnification=0.0)  # every tile of the cover


def views_of(specs, params=Params()):
    rgb, depth, _ = scenes.render(specs, K, SIZE)
    planes = find_planes(backproject(depth, K, rgb, params.cloud), params.planes)
    return rgb, tuple(virtual_view(i, planes.planes[i], K, SIZE, params.view) for i in planes.accepted)


@pytest.fixture(scope="module")
def wall():
    """A wall seen straight on, larger than the image: its box is clipped to what the camera sees."""
    return views_of([scenes.PlaneSpec(np.array([0, 0, 1.5]), scenes.yawed_axes(0))])


@pytest.fixture(scope="module")
def slanted():
    """A wall at 60 degrees: its visible region in the virtual view is not a rectangle."""
    return views_of([scenes.PlaneSpec(np.array([0, 0, 1.5]), scenes.yawed_axes(60))])


def test_the_box_is_clipped_to_what_the_camera_sees(wall):
    _, (view,) = wall
    # Fronto-parallel at 1.5 m, virtual camera at 1.2 m: the image grows by 1.5 / 1.2. The
    # outline spans the sample pixels of the stride grid, 0 .. (W - 1) // s * s.
    s = Params().cloud.stride
    span = np.array([(SIZE[0] - 1) // s * s, (SIZE[1] - 1) // s * s])
    assert np.allclose(view.box, [0, 0, *(span * 1.25)], atol=0.5)
    everything = np.array([-1e5, -1e5, 1e5, 1e5])
    expected = apply_homography(view.H, image_rectangle(SIZE))
    assert np.allclose(visible_box(view.H, SIZE, everything), [*expected.min(0), *expected.max(0)])


def test_clipping_stops_at_the_horizon(slanted):
    """At 60 degrees part of the image plane's rays miss the wall's visible half; nothing maps to infinity."""
    _, (view,) = slanted
    everything = np.array([-1e7, -1e7, 1e7, 1e7])
    box = visible_box(view.H, SIZE, everything)
    assert np.all(np.isfinite(box)) and box[2] - box[0] > view.box[2] - view.box[0]
    inside = visible_box(view.H, SIZE, view.box)
    assert np.all(inside[:2] >= view.box[:2] - 1e-6) and np.all(inside[2:] <= view.box[2:] + 1e-6)


@pytest.mark.parametrize("tile_size, overlap", [(128, 0.0), (128, 0.3), (128, 0.5), (128, 0.75), (320, 0.0),
                                                (320, 0.25), (320, 0.5), (320, 0.9), (1280, 0.5)])
def test_tiles_are_a_minimal_cover_of_the_box_at_the_requested_overlap(wall, overlap, tile_size):
    _, views = wall
    params = TileParams(tile_size=tile_size, overlap=overlap, **ALL)
    tiles = make_tiles(views, SIZE, params)
    assert not tiles.capped and tiles.requested == len(tiles)
    x0, y0, x1, y1 = views[0].box
    stride = tile_stride(params)
    assert stride == round((1 - overlap) * tile_size)
    origins = np.array([t.origin for t in tiles.tiles])
    for axis, (lo, hi) in enumerate([(x0, x1), (y0, y1)]):
        starts = np.unique(origins[:, axis])
        assert np.all(np.diff(starts) == stride)  # neighbours overlap by exactly size - stride
        n, length = len(starts), hi - lo
        assert starts[0] <= lo and starts[-1] + tile_size >= hi  # covered
        assert n == 1 or (n - 2) * stride + tile_size < length  # one fewer would not cover
    assert len(tiles) == len(np.unique(origins[:, 0])) * len(np.unique(origins[:, 1]))
    for t in tiles.tiles:
        assert np.allclose(t.H, np.array([[1, 0, -t.origin[0]], [0, 1, -t.origin[1]], [0, 0, 1]]) @ views[0].H)
        corners = image_rectangle(t.size)
        assert np.allclose(apply_homography(t.H, t.footprint), corners, atol=1e-6)


def test_original_cover_count(wall):
    _, views = wall
    tiles = make_tiles(views, SIZE, TileParams(tile_size=320, overlap=0.5, cover="original", **ALL))
    w, h = views[0].box[2:]
    assert len(tiles) == (math.floor(2 * w / 320) + 1) * (math.floor(2 * h / 320) + 1)
    assert np.allclose(np.array([t.origin for t in tiles.tiles]).min(axis=0), 0)


def test_valid_fraction_is_the_share_of_the_tile_the_camera_sees(slanted):
    _, views = slanted
    tiles = make_tiles(views, SIZE, TileParams(tile_size=160, overlap=0.0, **ALL))
    fractions = []
    for t in tiles.tiles:
        tile_box = np.array([-0.5, -0.5, t.size[0] - 0.5, t.size[1] - 0.5])
        seen = clip_polygon(image_rectangle(SIZE), box_lines_through(t.H, tile_box))
        exact = polygon_area(apply_homography(t.H, seen)) / (t.size[0] * t.size[1]) if len(seen) >= 3 else 0.0
        assert abs(t.valid_fraction - exact) < 0.1
        fractions.append(exact)
    assert min(fractions) < 0.6 and max(fractions) > 0.99  # the test does see partial tiles
    strict = make_tiles(views, SIZE, TileParams(tile_size=160, overlap=0.0, max_tiles=1000, min_valid_fraction=0.6))
    assert 0 < len(strict) < len(tiles) and all(t.valid_fraction >= 0.6 for t in strict.tiles)


def test_the_plain_cap_keeps_the_small_plane_and_says_so():
    # without the image (and the magnification skip off) the cap is the plain sliding window's
    rgb, views = views_of(scenes.board_wall_floor(45, 1.5, 0.5, camera_height=0.5))
    assert len(views) == 2
    full = make_tiles(views, SIZE, TileParams(tile_size=128, **ALL))
    per_view = np.bincount([t.view for t in full.tiles])
    small = int(np.argmin(per_view))
    cap = per_view[small] + 1  # the small plane is served first, whole
    capped = make_tiles(views, SIZE, TileParams(tile_size=128, max_tiles=cap, min_valid_fraction=0.0, max_magnification=0.0))
    assert capped.capped and capped.requested == len(full) > cap == len(capped)
    assert np.bincount([t.view for t in capped.tiles])[small] == per_view[small]
    assert [t.id for t in capped.tiles] == list(range(cap))
    images = warp_tiles(rgb, capped)
    assert images.shape == (cap, 128, 128, 3)


def test_warps_match_a_direct_warp_per_tile(slanted):
    rgb, views = slanted
    tiles = make_tiles(views, SIZE, TileParams(tile_size=128, overlap=0.5, **ALL))
    images = warp_tiles(rgb, tiles)
    assert images.dtype == np.uint8 and images.shape == (len(tiles), 128, 128, 3)
    for t, img in zip(tiles.tiles, images):
        direct = cv2.warpPerspective(rgb, t.H, t.size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        assert np.abs(direct.astype(int) - img).max() <= 1


def test_rectified_tile_shows_the_checkerboard_square():
    """A 60-degree checkerboard comes out with square cells of f / virtual_distance px per metre."""
    cell = 0.1
    spec = scenes.board(60, 1.5, 0.6, texture=scenes.checker(cell))
    rgb, views = views_of([spec])
    tiles = make_tiles(views, SIZE, TileParams(tile_size=320, overlap=0.5, **ALL))
    img = cv2.cvtColor(warp_tiles(rgb, tiles)[0], cv2.COLOR_RGB2GRAY)
    dark = img < 128
    # Runs of equal colour along a row and a column have the same length: cells are square.
    row = dark[160, 20:300].astype(int)
    col = dark[20:300, 160].astype(int)
    run = lambda a: np.median(np.diff(np.flatnonzero(np.diff(a))))
    expected = cell * K[0, 0] / 1.2
    assert abs(run(row) - expected) < 3 and abs(run(col) - expected) < 3


def test_footprints_are_the_camera_rays_of_the_virtual_tile_corners():
    """Each footprint corner is where the virtual camera's ray through that tile corner meets the
    plane, seen by the real camera: 3-D ray casting, independent of the homographies."""
    spec = scenes.board(60, 1.5, 0.6)
    _, views = views_of([spec])
    tiles = make_tiles(views, SIZE, TileParams(tile_size=128, overlap=0.5, **ALL))
    assert len(tiles) > 4
    for t in tiles.tiles:
        view = views[t.view]
        normal = view.R[:, 2]  # the virtual camera looks straight at the plane, virtual_distance away
        assert np.degrees(np.arccos(min(1.0, abs(normal @ spec.normal)))) < 2.0
        on_plane = view.center + Params().view.virtual_distance * normal
        side = t.size[0]
        corners = t.origin + np.array([[-0.5, -0.5], [side - 0.5, -0.5], [side - 0.5, side - 0.5], [-0.5, side - 0.5]])
        rays = (view.R @ np.linalg.inv(view.K) @ np.c_[corners, np.ones(4)].T).T  # (4, 3) camera frame
        depth = ((on_plane - view.center) @ normal) / (rays @ normal)
        hits = view.center + depth[:, None] * rays
        seen = hits[:, 2] > 1e-6  # a corner past the horizon has no footprint point in front of the camera
        pixels = (K @ hits.T).T
        pixels = pixels[:, :2] / pixels[:, 2:]
        assert np.allclose(t.footprint[seen], pixels[seen], atol=1e-3 * (1 + np.abs(pixels[seen]))), t.id


def test_grid_tiles_cover_the_raw_image():
    params = TileParams(tile_size=320, overlap=0.5, max_tiles=1000, min_valid_fraction=0.0)
    tiles = grid_tiles((1280, 720), params)
    assert len(tiles) == 7 * 4 and all(t.view is None for t in tiles.tiles)
    for t in tiles.tiles:
        assert np.allclose(t.H[:2, :2], np.eye(2)) and np.allclose(t.H[2], [0, 0, 1])
        assert np.allclose(t.footprint[0], t.origin - 0.5)
    origins = np.array([t.origin for t in tiles.tiles])
    assert origins[:, 1].min() < 0 and origins[:, 1].max() + 320 > 720  # centred, overhanging equally
    edge = [t for t in tiles.tiles if t.origin[1] < 0][0]
    assert np.isclose(edge.valid_fraction, (320 + edge.origin[1]) / 320)
    images = warp_tiles(np.full((720, 1280, 3), 200, np.uint8), tiles)
    assert images.shape == (28, 320, 320, 3) and images[0, -1, 0, 0] == 200


def test_no_views_no_tiles():
    tiles = make_tiles((), SIZE, TileParams())
    assert len(tiles) == 0 and not tiles.capped and tiles.requested == 0
    assert warp_tiles(np.zeros((360, 640, 3), np.uint8), tiles).shape == (0, 320, 320, 3)


def test_an_absurd_cover_is_capped_without_measuring_every_tile():
    params = Params().replace(view__focal_scale=4.0)
    _, views = views_of([scenes.PlaneSpec(np.array([0, 0, 1.5]), scenes.yawed_axes(0))], params)
    tiny = TileParams(tile_size=64, overlap=0.9, max_tiles=50, min_valid_fraction=0.0)
    tiles = make_tiles(views, SIZE, tiny)
    w, h = views[0].box[2:]
    assert tiles.capped and len(tiles) == 50
    assert tiles.requested >= (w - 64) // 6 * ((h - 64) // 6) > 10_000


def test_tiles_that_see_none_of_their_plane_are_skipped():
    """A wall behind a big board: the wall's convex outline covers the board, its support does not."""
    specs = [scenes.board(0, 1.2, 0.8), scenes.PlaneSpec(np.array([0, 0, 1.5]), scenes.yawed_axes(0))]
    _, views = views_of(specs)
    wall = max(views, key=lambda v: v.box[2])
    params = TileParams(tile_size=96, overlap=0.0, max_tiles=1000, min_valid_fraction=0.01)
    with_support = make_tiles((wall,), SIZE, params)
    without = make_tiles((dataclasses.replace(wall, support=None),), SIZE, params)
    assert len(with_support) < len(without)
    assert len(make_tiles((wall,), SIZE, TileParams(tile_size=96, overlap=0.0, **ALL))) == len(without)  # paper: all
    assert all(t.plane_fraction > 0 for t in with_support.tiles)
    assert min(t.plane_fraction for t in with_support.tiles) < 0.5 < max(t.plane_fraction for t in with_support.tiles)
    # Capped, the wall keeps the tiles that see the most wall.
    capped = make_tiles((wall,), SIZE, TileParams(tile_size=96, overlap=0.0, max_tiles=5, min_valid_fraction=0.01))
    kept = sorted(t.plane_fraction for t in capped.tiles)
    assert kept[0] >= sorted((t.plane_fraction for t in with_support.tiles), reverse=True)[4] - 1e-9
