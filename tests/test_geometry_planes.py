"""Point cloud and plane extraction: the board in a real-looking scene, determinism, degenerate input."""

import numpy as np
import pytest

import scenes
from hazviz.geometry.cloud import Cloud, backproject
from hazviz.geometry.planes import NoPlaneCause, PlaneRejection, find_planes
from hazviz.params import CloudParams, Params

SIZE = (640, 360)
K = scenes.intrinsics(*SIZE, f=460.0)
DEFAULTS = Params()


def cloud_of(specs, params=DEFAULTS, **render):
    rgb, depth, label = scenes.render(specs, K, SIZE, **render)
    return backproject(depth, K, rgb, params.cloud), label


def test_backproject_inverts_the_projection_and_keeps_pixels():
    rgb, depth, _ = scenes.render([scenes.board(20, 1.2, 0.6)], K, SIZE)
    cloud = backproject(depth, K, rgb, CloudParams(stride=3))
    uvw = cloud.points.astype(np.float64) @ K.T
    assert np.allclose(uvw[:, :2] / uvw[:, 2:], cloud.pixels, atol=1e-3)
    assert np.all(cloud.pixels % 3 == 0)
    assert np.array_equal(cloud.colors, rgb[cloud.pixels[:, 1], cloud.pixels[:, 0]])
    assert np.allclose(cloud.points[:, 2], depth[cloud.pixels[:, 1], cloud.pixels[:, 0]])


def test_backproject_depth_range_and_voxels():
    rgb, depth, _ = scenes.render([scenes.board(0, 1.0, 0.6)], K, SIZE)
    depth[:, :100] = 5.0  # beyond depth_max
    depth[:, 100:140] = 0.1  # nearer than depth_min
    depth[0, 300] = np.nan
    cloud = backproject(depth, K, rgb, CloudParams(stride=1, depth_min=0.2, depth_max=4.0))
    assert cloud.points[:, 2].min() >= 0.2 and cloud.points[:, 2].max() <= 4.0
    assert np.all(cloud.pixels[:, 0] >= 140)
    voxel = backproject(depth, K, rgb, CloudParams(stride=1, voxel_size=0.02))
    cells = np.floor(voxel.points / 0.02).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == len(voxel) < len(cloud) / 10


@pytest.mark.parametrize("yaw", [-70, -45, 45, 60, 70])
def test_defaults_find_the_board_in_front_of_a_wall_above_a_floor(yaw):
    specs = scenes.board_wall_floor(yaw, distance=1.5, side=0.5, camera_height=0.5)
    cloud, _ = cloud_of(specs, noise=0.0025, dropout=0.05, seed=yaw + 90)
    planes = find_planes(cloud, DEFAULTS.planes)
    board = specs[0]
    found = [planes.planes[i] for i in planes.accepted
             if abs(planes.planes[i].normal @ board.normal) > 0.995
             and np.linalg.norm(planes.planes[i].centroid - board.center) < 0.2]
    assert len(found) == 1
    assert any(p.rejected == "ground" for p in planes.planes)  # the floor is seen and dropped
    # With the paper's single plane the wall wins at these angles and the board is never rectified.
    single = find_planes(cloud, DEFAULTS.planes.__class__(**{**DEFAULTS.planes.__dict__, "max_planes": 1}))
    assert len(single.accepted) == 1
    assert np.linalg.norm(single.planes[single.accepted[0]].centroid - board.center) > 0.2


def test_normals_point_away_from_the_camera_and_labels_match_inliers():
    cloud, _ = cloud_of(scenes.board_wall_floor(-30, camera_height=0.5))
    planes = find_planes(cloud, DEFAULTS.planes)
    assert planes.reason is None
    for i, p in enumerate(planes.planes):
        assert p.normal @ p.centroid > 0 and np.isclose(np.linalg.norm(p.normal), 1)
        assert np.isclose(p.offset, -p.normal @ p.centroid)
        assert np.all(planes.labels[p.inliers] == i)
        assert np.abs(cloud.points[p.inliers] @ p.normal + p.offset).max() <= DEFAULTS.planes.distance_threshold + 1e-6
        # The polygon lies on the plane and encloses the inliers' projection (convex hull).
        assert np.abs(p.polygon @ p.normal + p.offset).max() < 1e-6
    assert np.count_nonzero(planes.labels >= 0) == sum(len(p.inliers) for p in planes.planes)


def test_two_boards_at_the_same_depth_are_two_planes():
    specs = [scenes.board(0, 1.5, 0.4, offset=(-0.35, 0)), scenes.board(0, 1.5, 0.4, offset=(0.35, 0))]
    cloud, _ = cloud_of(specs)
    planes = find_planes(cloud, DEFAULTS.planes)
    centres = sorted(planes.planes[i].centroid[0] for i in planes.accepted)
    assert len(centres) == 2 and np.allclose(centres, [-0.35, 0.35], atol=0.02)
    merged = find_planes(cloud, DEFAULTS.planes.__class__(**{**DEFAULTS.planes.__dict__, "split_regions": False}))
    assert len(merged.accepted) == 1


def test_ransac_is_deterministic_and_the_seed_matters_only_for_sampling():
    cloud, _ = cloud_of(scenes.board_wall_floor(45, camera_height=0.5), noise=0.0025, dropout=0.05)
    a, b = find_planes(cloud, DEFAULTS.planes), find_planes(cloud, DEFAULTS.planes)
    assert len(a.planes) == len(b.planes)
    for p, q in zip(a.planes, b.planes):
        assert np.array_equal(p.inliers, q.inliers) and np.array_equal(p.normal, q.normal)
    assert np.array_equal(a.labels, b.labels)
    other = find_planes(cloud, DEFAULTS.replace(planes__seed=7).planes)
    assert [p.rejected for p in other.planes] == [p.rejected for p in a.planes]


def test_statistical_outlier_removal_drops_flying_pixels():
    rgb, depth, _ = scenes.render([scenes.board(0, 1.2, 0.8)], K, SIZE)
    rng = np.random.default_rng(1)
    s = DEFAULTS.cloud.stride
    on_board = np.argwhere(depth[::s, ::s] > 0) * s
    rows, cols = on_board[rng.choice(len(on_board), 40, replace=False)].T
    depth[rows, cols] += 0.035  # flying pixels just inside the RANSAC threshold
    cloud = backproject(depth, K, rgb, DEFAULTS.cloud)
    flying = {(c, r) for r, c in zip(rows, cols)}
    plain = find_planes(cloud, DEFAULTS.planes)
    cleaned = find_planes(cloud, DEFAULTS.replace(planes__outlier_removal=True, planes__sor_sigma=2.0).planes)

    def kept_flying(ps):
        return sum((int(u), int(v)) in flying for u, v in cloud.pixels[ps.planes[ps.accepted[0]].inliers])

    assert kept_flying(plain) == 40
    assert kept_flying(cleaned) < kept_flying(plain) / 4
    assert len(cleaned.planes[cleaned.accepted[0]].inliers) > 0.95 * len(plain.planes[plain.accepted[0]].inliers)


def empty_cloud(n=0):
    return Cloud(np.zeros((n, 3), np.float32), np.zeros((n, 2), np.int32), np.zeros((n, 3), np.uint8))


@pytest.mark.parametrize("depth_value", [0.0, np.nan, 9.0])
def test_no_valid_depth_gives_no_plane_with_a_reason(depth_value):
    depth = np.full((SIZE[1], SIZE[0]), depth_value, np.float32)
    cloud = backproject(depth, K, np.zeros((SIZE[1], SIZE[0], 3), np.uint8), DEFAULTS.cloud)
    planes = find_planes(cloud, DEFAULTS.planes)
    assert len(cloud) == 0 and planes.planes == () and planes.reason.cause is NoPlaneCause.NO_DEPTH
    assert planes.reason.no_depth and "no valid depth" in str(planes.reason)


@pytest.mark.parametrize("n", [1, 2])
def test_fewer_than_three_points(n):
    cloud = Cloud(np.array([[0, 0, 1], [0.1, 0, 1]], np.float32)[:n], np.array([[0, 0], [4, 0]], np.int32)[:n],
                  np.zeros((n, 3), np.uint8), stride=4, grid_shape=(1, 2))
    planes = find_planes(cloud, DEFAULTS.planes)
    assert planes.planes == () and planes.reason.no_depth and planes.labels.shape == (n,)
    assert f"only {n} point" in str(planes.reason)


def test_collinear_points_and_too_few_inliers():
    rgb, depth, _ = scenes.render([scenes.board(0, 1.2, 2.0)], K, SIZE)
    line = np.zeros_like(depth)
    line[180] = depth[180]  # one image row of a plane: a 3D line
    cloud = backproject(line, K, rgb, CloudParams(stride=1))
    planes = find_planes(cloud, DEFAULTS.replace(planes__min_inliers=3).planes)
    assert not planes.accepted and planes.reason.cause is NoPlaneCause.DEGENERATE and "collinear" in str(planes.reason)
    few = find_planes(backproject(depth, K, rgb, CloudParams(stride=16)), DEFAULTS.replace(planes__min_inliers=1000).planes)
    assert not few.accepted and few.reason.cause is NoPlaneCause.TOO_FEW_INLIERS and not few.reason.no_depth
    assert "min_inliers" in str(few.reason)


def test_all_planes_rejected_as_ground():
    floor = scenes.PlaneSpec(np.array([0.0, 0.5, 0.0]), scenes.floor_axes())
    ceiling = scenes.PlaneSpec(np.array([0.0, -0.6, 0.0]), scenes.floor_axes() * [1, 1, -1])
    cloud, _ = cloud_of([floor, ceiling])
    planes = find_planes(cloud, DEFAULTS.planes)
    assert len(planes.planes) == 2 and not planes.accepted
    assert all(p.rejected is PlaneRejection.GROUND for p in planes.planes)
    assert planes.reason.cause is NoPlaneCause.ALL_REJECTED and "rejected (ground)" in str(planes.reason)
    kept = find_planes(cloud, DEFAULTS.replace(planes__ground_threshold=1.0).planes)
    assert len(kept.accepted) == 2


def test_voxel_thinned_cloud_still_finds_the_board():
    specs = scenes.board_wall_floor(50, distance=1.5, side=0.5, camera_height=0.5)
    params = DEFAULTS.replace(cloud__stride=1, cloud__voxel_size=0.02)
    cloud, _ = cloud_of(specs, params, noise=0.0025, dropout=0.05)
    assert cloud.stride > 1  # the region grid follows the voxel footprint
    planes = find_planes(cloud, params.planes)
    board = specs[0]
    assert any(np.linalg.norm(planes.planes[i].centroid - board.center) < 0.2 for i in planes.accepted)


def test_paper_preset_runs_at_full_resolution_and_keeps_one_plane():
    params = Params.load("paper")
    specs = scenes.board_wall_floor(0, distance=1.5, side=0.5, camera_height=0.5)
    cloud, _ = cloud_of(specs, params, noise=0.0025, dropout=0.05)
    planes = find_planes(cloud, params.planes)
    assert len(cloud) > 150_000 and len(planes.accepted) == 1


def test_cloud_arrays_have_the_documented_types():
    rgb, depth, _ = scenes.render([scenes.board(10, 1.2, 0.6)], K, SIZE)
    for params in (CloudParams(stride=4), CloudParams(stride=2, voxel_size=0.01)):
        cloud = backproject(depth, K, rgb, params)
        assert cloud.points.dtype == np.float32 and cloud.points.flags["C_CONTIGUOUS"] and cloud.points.shape[1] == 3
        assert cloud.pixels.dtype == np.int32 and cloud.colors.dtype == np.uint8
