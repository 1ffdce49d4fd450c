"""Real sensor depth: invalid markers in every reader, quantisation that grows with distance, holes
along borders and on dark print, 640x480 frames, and depth not registered to colour.

The frames are rendered here and degraded by :mod:`real_depth` (a Kinect-style sensor)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import bags
import real_depth
import scenes
from hazviz.cli import main as cli_main
from hazviz.data.sources.folder import Dataset
from hazviz.data.depth_values import clean_metres, raw_depth_metres
from hazviz.data.registration import registration_check
from hazviz.data.sources import open_source
from hazviz.data.sources.encodings import IMAGE, decode_depth
from hazviz.geometry.cloud import backproject
from hazviz.geometry.planes import find_planes
from hazviz.geometry.ransac import depth_step_from_levels, fit_plane
from hazviz.params import Params

K = real_depth.kinect_intrinsics()
SIZE = real_depth.KINECT_SIZE
MARKER = 65535


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


# ------------------------------------------------------------------------------- markers
def test_raw_markers_are_no_measurement():
    raw = np.array([[0, 1, 5000, 65534, MARKER]], np.uint16)
    np.testing.assert_allclose(raw_depth_metres(raw, 5000.0), [[0, 0.0002, 1.0, 65534 / 5000, 0]], rtol=1e-6)
    floats = np.array([[np.nan, np.inf, -np.inf, -1.0, 0.0, 2.5]], np.float32)
    np.testing.assert_array_equal(clean_metres(floats), [[0, 0, 0, 0, 0, 2.5]])


def marked(depth: np.ndarray) -> np.ndarray:
    """``depth`` with a block of the 65535 marker (written as its metre value) and a block of 0."""
    out = depth.copy()
    out[10:40, 10:60] = MARKER / 5000.0
    out[50:70, 10:60] = 0
    return out


def test_tum_and_folder_readers_never_read_a_marker_as_metres(tmp_path, capsys):
    rgb, depth, _ = scenes.render(bags.board_scene(20.0), scenes.intrinsics(320, 240, 300.0), (320, 240))
    root = bags.write_tum(tmp_path / "rgbd_dataset_freiburg1_test", [(rgb, marked(depth))], K=scenes.intrinsics(320, 240, 300.0))
    raw = cv2.imread(str(next((root / "depth").glob("*.png"))), cv2.IMREAD_UNCHANGED)
    assert (raw == MARKER).sum() == 30 * 50  # the file really holds the marker
    tum = open_source(root)[0]
    assert np.all(tum.depth[10:40, 10:60] == 0) and np.all(tum.depth[50:70, 10:60] == 0)
    assert tum.depth.max() < 5.0
    assert cli_main(["info", str(root)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("depth "))
    assert "max 13.1" not in line and float(line.rsplit("max ", 1)[1].split()[0]) < 5.0
    in_millimetres = np.where(marked(depth) == MARKER / 5000.0, MARKER / 1000.0, marked(depth))  # 65535 at 1000 per m
    folder = Dataset(scenes.write_dataset(tmp_path / "ds", [(rgb, in_millimetres)], scenes.intrinsics(320, 240, 300.0)))
    assert np.all(folder[0].depth[10:40, 10:60] == 0) and folder[0].depth.max() < 5.0


def test_bag_depth_encodings_never_read_a_marker_as_metres():
    ts = bags.typestore(False)
    counts = np.full((4, 5), 1500, np.uint16)
    counts[0, 0], counts[1, 1] = MARKER, 0
    msg = bags.image(ts, 0, counts, "16UC1")
    depth = decode_depth(msg, IMAGE, "test", 0.001)
    assert depth[0, 0] == 0 and depth[1, 1] == 0 and np.allclose(depth[2:], 1.5)
    metres = np.full((4, 5), 1.5, np.float32)
    metres[0, :4] = (np.nan, np.inf, -np.inf, -2.0)
    depth = decode_depth(bags.image(ts, 0, metres, "32FC1"), IMAGE, "test")
    assert np.all(depth[0, :4] == 0) and np.allclose(depth[1:], 1.5)
    packed = bags.compressed_depth(ts, 0, np.where(np.arange(20).reshape(4, 5) == 3, MARKER / 1000.0, 1.5))
    depth = decode_depth(packed, "sensor_msgs/msg/CompressedImage", "test", 0.001)
    assert depth.reshape(-1)[3] == 0 and depth.max() == pytest.approx(1.5)


def test_backprojection_keeps_only_finite_positive_depth():
    depth = np.full((48, 64), 2.0, np.float32)
    depth[0, :5] = (np.nan, np.inf, -np.inf, -1.0, 0.0)
    cloud = backproject(depth, K, np.zeros((48, 64, 3), np.uint8), Params().replace(cloud__stride=1, cloud__depth_max=10.0).cloud)
    assert len(cloud) == 48 * 64 - 5 and np.all(np.isfinite(cloud.points)) and np.all(cloud.points[:, 2] == 2.0)


# ------------------------------------------------------------------------- quantisation
def far_wall():
    """A wall 4 m away, turned 20 degrees, 2.6 x 2.2 m."""
    return scenes.PlaneSpec(np.array([0.0, 0.0, 4.0]), scenes.yawed_axes(20.0), (1.3, 1.1),
                            scenes.checker(0.4, ((205, 200, 195), (185, 180, 175))))


def test_the_depth_step_is_read_from_the_frames_levels():
    rgb, exact, _ = scenes.render([far_wall(), scenes.board(45.0, 1.5, 0.8)], K, SIZE)
    sensor = real_depth.kinect_depth(exact, rgb, seed=1)
    assert depth_step_from_levels(sensor[sensor > 0]) == pytest.approx(real_depth.step_at_1m(1 / 3), rel=0.1)
    # depth stored in millimetres, finer than this frame's depth varies: the storage unit's step
    stored = np.round(exact * 1000) / 1000
    assert depth_step_from_levels(stored[stored > 0]) < 0.1 * real_depth.step_at_1m(1 / 3)


def wall_candidates(planes, spec, cloud, label, index=0):
    """Per candidate on the wall (normal within 10 degrees): (its share of the wall's cloud points, its normal)."""
    on_wall = label[cloud.pixels[:, 1], cloud.pixels[:, 0]] == index
    out = []
    for p in planes.planes:
        if angle_deg(p.normal, spec.normal) < 10:
            out.append((np.isin(np.flatnonzero(on_wall), p.inliers).mean(), p.normal))
    return out


def test_a_tolerance_that_follows_the_depth_step_keeps_a_plane_at_4m_whole():
    spec = far_wall()
    rgb, exact, label = scenes.render([spec], K, SIZE)
    depth = real_depth.kinect_depth(exact, rgb, seed=2)
    params = Params().replace(cloud__depth_max=6.0)
    cloud = backproject(depth, K, rgb, params.cloud)
    scaled = find_planes(cloud, params.planes, None, rgb, K)
    fixed = find_planes(cloud, params.replace(planes__step_tolerance=0.0).planes, None, rgb, K)
    assert scaled.depth_step == pytest.approx(real_depth.step_at_1m(1 / 3), rel=0.1)
    found = wall_candidates(scaled, spec, cloud, label)
    assert len(scaled.planes) == len(found) == 1 and found[0][0] > 0.95 and angle_deg(found[0][1], spec.normal) < 2.0
    # the fixed 4 cm misses the points a depth step (13.5 cm at 4 m) away: the wall comes apart in
    # slivers along its steps, the largest under 80 % of it
    on_wall = label[cloud.pixels[:, 1], cloud.pixels[:, 0]] == 0
    assert len(fixed.planes) >= 2 and all(on_wall[p.inliers].all() for p in fixed.planes)
    assert max(share for share, _ in wall_candidates(fixed, spec, cloud, label)) < 0.8


# ----------------------------------------------------------------- normals on a real-like room
def room():
    """A room corner 3-4 m away, a floor 1.6 m below a camera pitched 20 degrees down, and a crate
    (0.9 x 0.7 x 0.45 m) on the floor 2 m away with a placard on its front and one on its lid."""
    pitch = np.radians(20.0)
    R_cl = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])  # camera <- level
    left = scenes.PlaneSpec(np.array([-1.0, 0.3, 3.6]), scenes.yawed_axes(-55.0), (2.5, 1.3), scenes.solid((215, 212, 205)))
    right = scenes.PlaneSpec(np.array([1.2, 0.3, 3.7]), scenes.yawed_axes(35.0), (2.5, 1.3), scenes.solid((200, 200, 196)))
    floor = scenes.PlaneSpec(np.array([0.0, 1.6, 2.5]), scenes.floor_axes(), (3.0, 2.5),
                             scenes.checker(0.5, ((120, 110, 100), (105, 95, 88))))
    front_axes = scenes.yawed_axes(10.0)
    front = scenes.PlaneSpec(np.array([0.1, 1.375, 2.0]), front_axes, (0.45, 0.225), _placard_on((150, 120, 80)))
    lid_axes = np.stack([front_axes[:, 0], -front_axes[:, 2], np.array([0.0, 1.0, 0.0])], axis=1)
    lid = scenes.PlaneSpec(front.center + np.array([0.0, -0.225, 0.0]) + 0.35 * front_axes[:, 2], lid_axes, (0.45, 0.35),
                           _placard_on((160, 130, 90)))
    return [scenes.PlaneSpec(R_cl @ p.center, R_cl @ p.axes, p.half, p.texture) for p in (left, right, floor, front, lid)]


def _placard_on(base):
    def texture(a, b):
        rgb = np.broadcast_to(np.array(base, np.uint8), (len(a), 3)).copy()
        inside = np.abs(a) + np.abs(b) <= 0.19
        rgb[inside] = (240, 240, 240)
        rgb[inside & (b < -0.03) & (np.abs(a) < 0.05)] = (10, 10, 10)  # the skull: dark print, no depth
        rgb[inside & (np.abs(np.abs(a) + np.abs(b) - 0.16) < 0.01)] = (200, 30, 30)
        return rgb

    return texture


def test_normals_stay_within_2_degrees_of_the_truth_and_of_a_fit_by_hand():
    specs = room()
    rgb, exact, label = scenes.render(specs, K, SIZE)
    depth = real_depth.kinect_depth(exact, rgb, seed=4)
    assert (depth[cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) < 45] == 0).all()  # holes on the dark print
    params = Params()
    cloud = backproject(depth, K, rgb, params.cloud)
    planes = find_planes(cloud, params.planes, None, rgb, K)
    labels = label[cloud.pixels[:, 1], cloud.pixels[:, 0]]
    for index, spec in enumerate(specs):
        mine = labels == index
        if mine.sum() < 60:
            continue
        by_hand, _ = fit_plane(cloud.points[mine])  # every valid point the renderer says is this plane
        found = [p for p in planes.planes if angle_deg(p.normal, spec.normal) < 10
                 and np.isin(np.flatnonzero(mine), p.inliers).mean() > 0.3]
        assert found, (index, planes.selection())
        assert angle_deg(by_hand, spec.normal) < 2.0, index
        assert angle_deg(found[0].normal, spec.normal) < 2.0 and angle_deg(found[0].normal, by_hand) < 2.0, index
    lid = [p for p in planes.planes if p.horizontal and angle_deg(p.normal, specs[4].normal) < 2.0
           and np.linalg.norm(p.centroid - specs[4].center) < 0.3]
    assert len(lid) == 1 and lid[0].rejected is None, planes.selection()  # the crate lid carries a placard


# ------------------------------------------------------------------------- registration
def test_unregistered_depth_is_detected_and_said():
    frames = []
    for yaw in (15.0, 25.0, 35.0):
        rgb, exact, _ = scenes.render(scenes.board_wall_floor(yaw, 1.6, 0.6, camera_height=0.6), K, SIZE)
        frames.append((rgb, real_depth.kinect_depth(exact, rgb, seed=int(yaw))))
    check = registration_check(frames)
    assert check.registered is True and "within" in check.describe()
    shifted = registration_check([(rgb, np.roll(d, 12, axis=1)) for rgb, d in frames])
    assert shifted.registered is False and abs(shifted.shift[0] + 12) <= 1 and abs(shifted.shift[1]) <= 1
    assert "NOT registered" in shifted.describe()
    bare = scenes.render([scenes.PlaneSpec(np.array([0.0, 0.0, 2.0]), scenes.yawed_axes(0.0),
                                           texture=scenes.solid((200, 200, 200)))], K, SIZE)
    assert registration_check([(bare[0], bare[1])]).registered is None
