"""Up from the scene: the floor (or an IMU) gives gravity, which the ground filter and the virtual
camera use, so a sign stays upright in the rectified view when the camera is rolled."""

from __future__ import annotations

import numpy as np
import pytest

import scenes
from hazviz.synth.scene import rotation
from hazviz.params import Params
from hazviz.pipeline import Pipeline

K = scenes.intrinsics(640, 360, 500.0)
SIZE = (640, 360)


def half_dark(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A board whose upper half (b < 0, b runs down the board) is dark: its edge is level when upright."""
    out = np.full((len(a), 3), 220, np.uint8)
    out[b < 0] = 30
    return out


def rolled_scene(roll_deg: float, pitch_deg: float = 10.0, floor: bool = True):
    """An upright board 1.6 m ahead of a camera 0.9 m above a floor, seen rolled and pitched down."""
    R_lc = rotation(0, -pitch_deg, roll_deg)   # level <- camera
    R_cl = R_lc.T
    level_board = scenes.PlaneSpec(np.array([0.0, 0.2, 1.6]), scenes.yawed_axes(0.0), (0.35, 0.35), half_dark)
    level_floor = scenes.PlaneSpec(np.array([0.0, 0.9, 0.0]), scenes.floor_axes(),
                                   texture=scenes.checker(0.3, ((90, 90, 100), (60, 60, 70))))
    planes = [level_board] + ([level_floor] if floor else [])
    in_camera = [scenes.PlaneSpec(R_cl @ p.center, R_cl @ p.axes, p.half, p.texture) for p in planes]
    rgb, depth, _ = scenes.render(in_camera, K, SIZE)
    gravity = R_cl @ np.array([0.0, 1.0, 0.0])
    return scenes.frame(rgb, depth, K, stem=f"rolled{roll_deg}-{floor}"), gravity


def board_view(result):
    views = [v for v in result.views if abs(result.planes.planes[v.plane].normal[1]) < 0.6]
    assert len(views) == 1
    return views[0]


def edge_angle_deg(img: np.ndarray) -> float:
    """Angle of the dominant edge's normal from the image's vertical (0 = a level edge), from the
    structure tensor of the image's grey levels."""
    g = img.astype(np.float64).mean(axis=2)
    gy, gx = np.gradient(g)
    jxx, jyy, jxy = (gx * gx).sum(), (gy * gy).sum(), (gx * gy).sum()
    theta = 0.5 * np.degrees(np.arctan2(2 * jxy, jyy - jxx))  # 0 when the gradient is vertical
    return float(theta)


@pytest.mark.parametrize("roll", [-20.0, 15.0])
def test_the_floor_makes_a_rolled_cameras_sign_upright(roll):
    frame, gravity = rolled_scene(roll)
    params = Params().replace(tiles__max_tiles=64)
    scene_up = Pipeline(params).run(frame)
    camera_up = Pipeline(params.replace(planes__up="camera")).run(frame)
    assert scene_up.planes.up_source == "floor" and camera_up.planes.up_source == "camera"
    floor = scene_up.planes.planes[scene_up.planes.floor]
    assert floor.horizontal  # judged against the up it gave, whether its checker pattern kept it or not
    assert np.degrees(np.arccos(np.clip(-scene_up.planes.up @ gravity, -1, 1))) < 2.0  # up is gravity
    # the virtual camera's y axis is gravity on the board; the camera rule is off by the roll
    for result, expected in ((scene_up, 0.0), (camera_up, abs(roll))):
        R = board_view(result).R
        down_on_board = gravity - (gravity @ R[:, 2]) * R[:, 2]
        off = np.degrees(np.arccos(np.clip(R[:, 1] @ down_on_board / np.linalg.norm(down_on_board), -1, 1)))
        assert off == pytest.approx(expected, abs=2.5)
    # and in the pixels: the board's dark/light edge is level in the tiles only with the scene's up
    angles = []
    for result in (scene_up, camera_up):
        view = board_view(result)
        tiles = [i for i, t in enumerate(result.tiles.tiles) if t.view == result.views.index(view)]
        edge_tile = max(tiles, key=lambda i: np.abs(np.diff(result.tile_images[i].astype(float).mean(2), axis=0)).sum())
        angles.append(edge_angle_deg(result.tile_images[edge_tile]))
    assert abs(angles[0]) < 3.0
    assert abs(angles[1]) > abs(roll) - 3.0


def test_no_floor_falls_back_to_the_camera_axis_and_says_so():
    frame, _ = rolled_scene(20.0, floor=False)
    result = Pipeline(Params()).run(frame)
    assert result.planes.up_source == "camera" and result.planes.floor is None
    np.testing.assert_allclose(result.planes.up, [0, -1, 0])
    assert "up from camera" in result.summary()


def test_an_imu_gravity_wins_when_asked_for():
    frame, gravity = rolled_scene(20.0, floor=False)
    frame.meta["gravity"] = gravity.tolist()
    result = Pipeline(Params().replace(planes__up="imu")).run(frame)
    assert result.planes.up_source == "imu"
    np.testing.assert_allclose(-result.planes.up, gravity, atol=1e-9)
    view = result.views[0]
    assert abs(view.R[:, 1] @ gravity) > 0.99  # the board is vertical: its y axis is gravity


def test_a_floor_the_camera_axis_misses_is_still_horizontal():
    # pitched 35 degrees down and rolled 25: the floor is 42 degrees off the camera's -y, past the
    # 0.8 threshold of the camera rule; with the floor as up it is horizontal, so the paper's rule
    # rejects it and the board is alone
    frame, _ = rolled_scene(25.0, pitch_deg=35.0)
    scene_up = Pipeline(Params()).run(frame)
    camera_up = Pipeline(Params().replace(planes__up="camera")).run(frame)
    floor = scene_up.planes.planes[scene_up.planes.floor]
    as_camera_sees = [p for p in camera_up.planes.planes if p.normal @ floor.normal > 0.99]
    assert floor.horizontal and len(as_camera_sees) == 1 and not as_camera_sees[0].horizontal  # it stands, to the camera
    assert sum(not p.horizontal for p in scene_up.planes.planes) == 1
    rejecting = Pipeline(Params().replace(planes__horizontal_prior=0.0)).run(frame)
    assert len(rejecting.planes.accepted) == 1 and rejecting.planes.planes[rejecting.planes.floor].rejected == "ground"
    assert len(Pipeline(Params().replace(planes__up="camera", planes__horizontal_prior=0.0)).run(frame).planes.accepted) == 2


def corner_frame(pitch: float, roll: float, lean: float = 0.0):
    """Two walls meeting 2.4 m ahead of a camera pitched and rolled by these degrees, the left wall
    leaning ``lean`` degrees back from vertical; and the true up in the camera frame."""
    R_cl = rotation(0, -pitch, roll).T  # camera <- level
    texture = scenes.checker(0.25, ((200, 198, 190), (170, 168, 160)))
    walls = [scenes.PlaneSpec(np.array([-0.9, 0.0, 2.4]), scenes.yawed_axes(-50.0) @ rotation(0, lean, 0).T, texture=texture),
             scenes.PlaneSpec(np.array([0.9, 0.0, 2.4]), scenes.yawed_axes(50.0), texture=texture)]
    rgb, depth, _ = scenes.render([scenes.PlaneSpec(R_cl @ p.center, R_cl @ p.axes, p.half, p.texture) for p in walls],
                                  K, SIZE, noise=0.002, seed=1)
    return scenes.frame(rgb, depth, K, stem="corner"), R_cl @ np.array([0.0, -1.0, 0.0])


@pytest.mark.parametrize("pitch, roll", [(30.0, 0.0), (20.0, 12.0), (0.0, 4.0)])
def test_a_corner_of_two_walls_gives_up_without_a_floor(pitch, roll):
    # walls stand upright: the line two of them meet along is up, where neither floor nor IMU says
    frame, true_up = corner_frame(pitch, roll)
    rgb, depth = frame.rgb, frame.depth
    result = Pipeline(Params()).run(scenes.frame(rgb, depth, K, stem="corner"), outputs=())
    assert result.planes.up_source == "walls", result.planes.selection()
    assert np.degrees(np.arccos(np.clip(result.planes.up @ true_up, -1, 1))) < 2.0
    camera = Pipeline(Params().replace(planes__up="camera")).run(scenes.frame(rgb, depth, K, stem="corner"), outputs=())
    assert camera.planes.up_source == "camera"


def test_a_corner_that_agrees_with_a_level_camera_keeps_the_camera_axis():
    # a level camera and a corner whose line is a degree and a half off vertical (one wall leans back,
    # as a board propped against a wall does): the two agree within the corner's own error, so the
    # camera's -y stays up and the view of the upright wall is not turned by the leaning one
    frame, true_up = corner_frame(0.0, 0.0, lean=1.5)
    result = Pipeline(Params()).run(frame, outputs=())
    assert result.planes.up_source == "camera", result.planes.selection()
    np.testing.assert_allclose(result.planes.up, true_up, atol=1e-12)
    # the same corner seen by a camera rolled 6 degrees is a tilted camera: the corner gives up
    rolled, rolled_up = corner_frame(0.0, 6.0, lean=1.5)
    result = Pipeline(Params()).run(rolled, outputs=())
    assert result.planes.up_source == "walls"
    assert np.degrees(np.arccos(np.clip(result.planes.up @ rolled_up, -1, 1))) < 3.0
