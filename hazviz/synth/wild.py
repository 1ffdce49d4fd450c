"""The ``wild`` protocol: scenes a robot meets that the paper's single-board protocol leaves out.

Each frame is one :data:`CONDITIONS` entry (its ``condition`` metadata key):

* ``far``: a board 2.5-4 m away.
* ``pitch_roll``: the camera looks 15-35 degrees down and is rolled 10-25 degrees; a floor is seen.
* ``tilted_back``: a board leaning back 20-40 degrees, seen by a camera looking 15-30 degrees down.
* ``wall``: signs scattered over a large wall that fills the view, turned 40-70 degrees away.
* ``corner``: two walls meeting in a room corner, with signs on both.
* ``two_boards``: two boards at different yaws in one frame.
* ``occluded``: a pole or a box in front of part of a board.
* ``low_light``: a dim scene brought back by sensor gain (noise) and a moving camera (motion blur).
* ``glare``: a specular highlight on the board near a sign.
* ``wide_camera``: a second camera model, wide angle (fx 600 at 1280x720); the frame's record
  carries its own ``intrinsic_matrix``.

Scenes are built in a gravity-aligned frame (x right, y down, z forward, level camera) and turned
into the camera frame by the camera's pitch and roll, so every frame also knows the true gravity
direction in the camera frame (its ``gravity`` record, what an IMU would report).

Several planes with signs are rendered one by one with the exact planar renderer and composited by
depth; the camera response (light, white balance, vignetting, lens blur, sensor noise) is applied
once to the composite, then the condition's own degradations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hazviz.synth import photometric
from hazviz.synth.render import Rendered, camera_response, ray_grid, render
from hazviz.synth.scene import (SIGN_SIZE_M, Camera, Plane, Scene, Sign, board_plane, d435,
                                MIN_VISIBLE, layout_signs, project, rotation, sign_annotation, visible_fraction,
                                wall_plane)

CONDITIONS = ("far", "pitch_roll", "tilted_back", "wall", "corner", "two_boards", "occluded", "low_light", "glare",
              "wide_camera")
WIDE_K = np.array([[600.0, 0.0, 640.0], [0.0, 600.0, 360.0], [0.0, 0.0, 1.0]])
NORMAL_UP = np.array([0.0, -1.0, 0.0])  # the floor's normal in the level frame (towards the camera)


@dataclass
class WildScene:
    """Planes in the camera frame. ``layers[0]`` is the main scene (its board, floor and back wall);
    the other layers are further planes (boards, walls with signs, occluders), each drawn as a board."""

    camera: Camera
    layers: list[Scene]
    gravity: np.ndarray  # (3,) unit vector, gravity in the camera frame
    meta: dict = field(default_factory=dict)


def _turn(plane: Plane | None, R: np.ndarray) -> Plane | None:
    """``plane`` with its points rotated by R (level -> camera)."""
    if plane is None:
        return None
    return Plane(plane.kind, plane.texture, R @ plane.origin, R @ plane.ex, R @ plane.ey, plane.size)


def level_floor(height: float, rng: np.random.Generator) -> Plane:
    """A level floor ``height`` metres below the camera, in the level frame, from 0.2 m to 14 m ahead."""
    ex, ey = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])  # ex x ey = (0, -1, 0): up, towards the camera
    return Plane("floor", str(rng.choice(["concrete", "tiles", "linoleum"])), np.array([-7.0, height, 0.2]), ex, ey,
                 (14.0, 14.0))


def _camera_pose(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) rotation level <- camera of a camera looking ``pitch_deg`` down and rolled ``roll_deg``."""
    return rotation(0, -pitch_deg, roll_deg)


def _board_in_view(cam: Camera, R_lc: np.ndarray, px: tuple[float, float], dist: float) -> np.ndarray:
    """The level-frame point ``dist`` metres along the camera ray through pixel ``px``."""
    ray = np.linalg.inv(cam.K) @ np.array([px[0], px[1], 1.0])
    return R_lc @ (ray / ray[2] * dist)


def _board(layout_rng: np.random.Generator, rng: np.random.Generator, layout: str, background: str,
           centre_level: np.ndarray, R_level: np.ndarray) -> tuple[Plane, list[Sign]]:
    ids = [int(rng.integers(1, 14))] if layout != "all13" else [int(c) for c in rng.permutation(np.arange(1, 14))]
    size, signs = layout_signs(layout, ids, layout_rng)
    return board_plane(size, centre_level, R_level, background), signs


def _scatter_signs(plane: Plane, cam: Camera, R_cl: np.ndarray, count: int, rng: np.random.Generator,
                   margin_px: float = 40.0, tries: int = 400) -> list[Sign]:
    """Up to ``count`` signs on ``plane`` (level frame) where the camera sees them whole, at least
    0.3 m apart, with random classes."""
    cam_plane = _turn(plane, R_cl)
    n, d = cam_plane.normal, cam_plane.offset
    Kinv = np.linalg.inv(cam.K)
    signs: list[Sign] = []
    for _ in range(tries):
        if len(signs) >= count:
            break
        px = np.array([rng.uniform(margin_px, cam.width - margin_px), rng.uniform(margin_px, cam.height - margin_px), 1.0])
        ray = Kinv @ px
        denom = float(ray @ n)
        if abs(denom) < 1e-6 or d / denom <= 0:
            continue
        X = ray * (d / denom)
        uv = (X - cam_plane.origin) @ np.column_stack([cam_plane.ex, cam_plane.ey])
        r = SIGN_SIZE_M / 2 + 0.03
        if not (r <= uv[0] <= plane.size[0] - r and r <= uv[1] <= plane.size[1] - r):
            continue
        if any(np.hypot(uv[0] - s.center[0], uv[1] - s.center[1]) < 0.3 for s in signs):
            continue
        sign = Sign(int(rng.integers(1, 14)), (float(uv[0]), float(uv[1])))
        tips = project(cam.K, cam_plane.points(sign.tips_uv()))
        if visible_fraction(tips, cam.width, cam.height) < 1.0 or np.ptp(tips[:, 0]) < 18 or np.ptp(tips[:, 1]) < 24:
            continue  # fully in view and at least 18 x 24 px: a sign a camera can resolve
        signs.append(sign)
    return signs


@dataclass(frozen=True)
class _Planes:
    """The planes of one wild frame in the level frame, before the camera's pitch and roll.

    Attributes:
        main: the main board or wall; main_signs its signs.
        extra: further planes with their signs (a second board or wall, an occluder).
        floor_height: the floor's height below the camera in metres, None without a floor.
        back_wall: whether a wall stands behind the main board.
        pose: the frame's pose metadata (yaw, distance).
    """

    main: Plane
    main_signs: list[Sign]
    extra: list[tuple[Plane, list[Sign]]]
    floor_height: float | None
    back_wall: bool
    pose: dict


def build_wild_scene(condition: str, layout: str, background: str, rng: np.random.Generator) -> WildScene:
    """The scene of one ``wild`` frame (see the module docstring for the conditions)."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown wild condition {condition!r}; choose from {CONDITIONS}")
    cam = Camera(1280, 720, WIDE_K.copy()) if condition == "wide_camera" else d435()
    pitch, roll = _camera_tilt(condition, rng)
    R_lc = _camera_pose(pitch, roll)
    R_cl = R_lc.T
    W, H = cam.width, cam.height
    layout_rng = np.random.default_rng(int(rng.integers(2**31)))
    aim = (W / 2 + rng.uniform(-0.12, 0.12) * W, H / 2 + rng.uniform(-0.1, 0.1) * H)
    meta: dict = {"condition": condition, "layout": layout, "background": background}
    if condition in ("wall", "corner"):
        meta["layout"] = "scattered"
        planes = _walls(condition, cam, R_cl, rng)
    else:
        planes = _boards(condition, layout, background, cam, R_lc, aim, pitch, layout_rng, rng)
    # a dict: the eval groups by scalar keys only
    meta["pose"] = {**planes.pose, "camera_pitch_deg": round(float(pitch), 1), "camera_roll_deg": round(float(roll), 1)}

    floor = _turn(level_floor(planes.floor_height, rng), R_cl) if planes.floor_height is not None else None
    main_cam = _turn(planes.main, R_cl)
    wall = wall_plane(main_cam, rng) if planes.back_wall else None
    layers = [Scene(cam, main_cam, planes.main_signs, floor, wall, {})]
    for plane, signs in planes.extra:
        layers.append(Scene(cam, _turn(plane, R_cl), signs, None, None, {}))
    gravity = R_cl @ np.array([0.0, 1.0, 0.0])
    return WildScene(cam, layers, gravity, meta)


def _camera_tilt(condition: str, rng: np.random.Generator) -> tuple[float, float]:
    """(pitch, roll) of the camera in degrees: looking down and rolled for ``pitch_roll``, looking
    down at a leaning board for ``tilted_back``, nearly level otherwise."""
    if condition == "pitch_roll":
        return rng.uniform(15, 35), rng.choice([-1, 1]) * rng.uniform(10, 25)
    if condition == "tilted_back":
        return rng.uniform(15, 30), rng.uniform(-4, 4)
    return rng.uniform(-4, 6), rng.uniform(-3, 3)


def _walls(condition: str, cam: Camera, R_cl: np.ndarray, rng: np.random.Generator) -> _Planes:
    """A long wall turned 40-70 degrees away (``wall``) or two walls meeting in a room corner
    (``corner``), 1.6-2.6 m ahead, with scattered signs, over a floor 1.6 m down."""
    dist = rng.uniform(1.6, 2.6)
    if condition == "wall":
        yaw = rng.choice([-1, 1]) * rng.uniform(40, 70)
        R = rotation(yaw, 0, 0)
        ex = R[:, 0] if yaw < 0 else -R[:, 0]  # along the wall, away from the camera
        # long enough to leave the view, short enough to stay in front of the camera
        near = min(4.0, (dist - 0.3) / np.sin(np.radians(abs(yaw))))
        far = 6.0
        anchor = np.array([0.0, -1.6, dist])
        start = anchor - ex * near if yaw < 0 else anchor + ex * far
        main = Plane("board", str(rng.choice(["painted", "concrete", "plain"])), start,
                     ex if yaw < 0 else -ex, np.array([0.0, 1.0, 0.0]), (float(near + far), 3.2))
        main_signs = _scatter_signs(main, cam, R_cl, int(rng.integers(5, 9)), rng)
        return _Planes(main, main_signs, [], 1.6, False, {"yaw_deg": round(float(yaw), 1)})
    # the corner edge is a vertical line ahead; each wall recedes from it towards the camera
    phi, psi = rng.uniform(30, 60), rng.uniform(30, 60)
    corner = np.array([rng.uniform(-0.3, 0.3), -1.6, dist + 0.8])
    texture = str(rng.choice(["painted", "concrete", "plain"]))
    left_dir = np.array([-np.sin(np.radians(phi)), 0.0, -np.cos(np.radians(phi))])
    right_dir = np.array([np.sin(np.radians(psi)), 0.0, -np.cos(np.radians(psi))])
    down = np.array([0.0, 1.0, 0.0])
    # long enough to leave the view, short enough to stay in front of the camera
    left_len = min(5.0, (corner[2] - 0.3) / np.cos(np.radians(phi)))
    right_len = min(5.0, (corner[2] - 0.3) / np.cos(np.radians(psi)))
    main = Plane("board", texture, corner + left_dir * left_len, -left_dir, down, (float(left_len), 3.2))
    right = Plane("board", texture, corner.copy(), right_dir, down, (float(right_len), 3.2))
    main_signs = _scatter_signs(main, cam, R_cl, int(rng.integers(3, 5)), rng)
    extra = [(right, _scatter_signs(right, cam, R_cl, int(rng.integers(3, 5)), rng))]
    return _Planes(main, main_signs, extra, 1.6, False, {"yaw_deg": round(float(phi), 1)})


def _boards(condition: str, layout: str, background: str, cam: Camera, R_lc: np.ndarray, aim: tuple[float, float],
            pitch: float, layout_rng: np.random.Generator, rng: np.random.Generator) -> _Planes:
    """The main board centred on the image point ``aim`` (and for ``two_boards`` a second one),
    its distance and yaw by condition, with a floor below it and maybe a wall behind it."""
    if condition == "far":
        dist = rng.uniform(2.5, 4.0)
    elif condition == "wide_camera":
        dist = rng.uniform(0.9, 2.2)
    else:
        dist = rng.uniform(1.2, 2.0)
    yaw = rng.uniform(-45, 45) if condition not in ("pitch_roll", "tilted_back") else rng.uniform(-30, 30)
    lean = rng.uniform(20, 40) if condition == "tilted_back" else rng.uniform(-3, 3)
    pose = {"distance_m": round(float(dist), 2)}
    extra: list[tuple[Plane, list[Sign]]] = []
    if condition == "two_boards":
        main_px, other_px = (cam.width * rng.uniform(0.25, 0.35), aim[1]), (cam.width * rng.uniform(0.65, 0.75), aim[1])
        yaw = rng.uniform(-50, 0)
        other_yaw = yaw + rng.uniform(30, 60)
        other_rng_layout = "all13" if rng.random() < 0.5 else "single-centre"
        other_centre = _board_in_view(cam, R_lc, other_px, dist + rng.uniform(-0.3, 0.3))
        extra.append(_board(layout_rng, rng, other_rng_layout, background, other_centre, rotation(other_yaw, 0, 0)))
    else:
        main_px = aim
    pose["yaw_deg"] = round(float(yaw), 1)
    centre = _board_in_view(cam, R_lc, main_px, dist)
    main, main_signs = _board(layout_rng, rng, layout, background, centre, rotation(yaw, -lean, 0))
    lowest = max(float(c[1]) for c in main.corners())
    floor_height = max(0.5, lowest + rng.uniform(0.05, 0.5)) if (pitch > 10 or rng.random() < 0.6) else None
    back_wall = condition != "two_boards" and rng.random() < 0.5
    if condition == "occluded":
        extra.append(_occluder(main, rng))
    return _Planes(main, main_signs, extra, floor_height, back_wall, pose)


def _occluder(board: Plane, rng: np.random.Generator) -> tuple[Plane, list[Sign]]:
    """A pole (10-15 cm wide, tall) or a box face (30-50 cm) 0.2-0.6 m in front of ``board``
    (level frame), covering a part of it from the camera's point of view."""
    centre = board.points(np.array([[board.size[0] * rng.uniform(0.2, 0.8), board.size[1] / 2]]))[0]
    towards = -centre / np.linalg.norm(centre)
    pos = centre + towards * rng.uniform(0.2, 0.6)
    R = rotation(rng.uniform(-20, 20), 0, 0)
    if rng.random() < 0.5:
        size = (rng.uniform(0.10, 0.15), 3.0)
        pos = pos + np.array([0.0, 0.3, 0.0])
        texture = str(rng.choice(["plain", "concrete", "painted"]))
    else:
        size = (rng.uniform(0.3, 0.5), rng.uniform(0.3, 0.5))
        pos = pos + np.array([0.0, board.size[1] / 2, 0.0])  # a box standing in front, its top over the board's lower half
        texture = "cardboard"
    return board_plane(size, pos, R, texture), []


def wild_ground_truth(scene: WildScene, layer_labels: list[np.ndarray], winner: np.ndarray) -> list[dict]:
    """COCO-style annotations of the signs at least half visible: inside the image and not hidden
    by a nearer plane (``winner`` (H, W) int, the layer seen at each pixel; ``layer_labels[i]`` the
    sign labels of layer i's own render)."""
    W, H = scene.camera.width, scene.camera.height
    out = []
    for li, (layer, labels) in enumerate(zip(scene.layers, layer_labels)):
        for k, sign in enumerate(layer.signs):
            tips = project(scene.camera.K, layer.board.points(sign.tips_uv()))
            if visible_fraction(tips, W, H) < MIN_VISIBLE:
                continue
            own = labels == k + 1
            n_own = int(own.sum())
            if n_own == 0 or (own & (winner == li)).sum() < MIN_VISIBLE * n_own:
                continue
            out.append(sign_annotation(sign.category_id, tips, W, H))
    return out


def render_wild(scene: WildScene, rng: np.random.Generator) -> tuple[Rendered, list[dict]]:
    """Render every layer, composite them by depth, apply the camera and the condition.

    Returns:
        the composite :class:`Rendered` (``board_alpha`` the coverage of the nearest sign-carrying
        plane, for the depth model's edge pixels) and the ground truth.
    """
    cam = scene.camera
    H, W = cam.height, cam.width
    parts = [render(layer, rng, with_labels=True, photometric=False) for layer in scene.layers]
    base = parts[0]
    colour = base.rgb.astype(np.float32) / 255
    z = base.z.copy()
    z_behind = base.z_behind.copy()
    alpha = base.board_alpha.copy()
    z_board = base.z_board.copy()
    plane_id = base.plane_id.copy()
    cos_inc = base.cos_incidence.copy()
    winner = np.where(base.board_alpha >= 0.5, 0, -1)
    normal_of = {0: scene.layers[0].board.normal}
    for kind, pid in (("floor", 1), ("wall", 2)):
        plane = getattr(scene.layers[0], kind)
        if plane is not None:
            normal_of[-1 - pid] = plane.normal
    normal_key = np.where(plane_id == 0, 0, np.where(plane_id > 0, -1 - plane_id.astype(np.int64), 99))
    for li, part in enumerate(parts[1:], start=1):
        a = np.where(part.z_board < z, part.board_alpha, 0).astype(np.float32)
        front = a >= 0.5
        colour = a[..., None] * (part.rgb.astype(np.float32) / 255) + (1 - a[..., None]) * colour
        z_behind = np.where(front, z, z_behind)
        z = np.where(front, part.z_board, z)
        alpha = np.where(a > 0, a, alpha)
        z_board = np.where(a > 0, part.z_board, z_board)
        plane_id[front] = 0
        cos_inc = np.where(front, part.cos_incidence, cos_inc)
        winner[front] = li
        normal_key[front] = li
        normal_of[li] = scene.layers[li].board.normal
    normals = np.zeros((H, W, 3), np.float32)
    normals[..., 2] = -1.0
    for key, n in normal_of.items():
        n = np.asarray(n, np.float32)
        normals[normal_key == key] = -n if n[2] > 0 else n
    rx, ry = ray_grid(cam)
    colour = camera_response(colour, z, normals, rx, ry, scene.layers[0], rng)
    condition = scene.meta.get("condition")
    if condition == "low_light":
        colour = photometric.low_light(colour, rng, rng.uniform(2.0, 3.5))
        colour = photometric.motion_blur(colour, rng.uniform(3, 9), rng.uniform(0, 180))
    elif condition == "glare":
        colour = _glare_near_a_sign(colour, scene, rng)
    rgb = np.clip(colour * 255 + 0.5, 0, 255).astype(np.uint8)
    composite = Rendered(rgb, z.astype(np.float32), z_board.astype(np.float32), z_behind.astype(np.float32),
                         alpha.astype(np.float32), plane_id, cos_inc.astype(np.float32))
    return composite, wild_ground_truth(scene, [p.labels for p in parts], winner)


def _glare_near_a_sign(colour: np.ndarray, scene: WildScene, rng: np.random.Generator) -> np.ndarray:
    """A specular spot on the main board, beside one of its signs (it may reach into the sign)."""
    layer = scene.layers[0]
    if layer.signs:
        sign = layer.signs[int(rng.integers(len(layer.signs)))]
        tips = project(scene.camera.K, layer.board.points(sign.tips_uv()))
        centre = tips.mean(axis=0)
        radius = max(float(np.ptp(tips[:, 0])), 8.0) / 2
    else:
        centre = project(scene.camera.K, layer.board.points(np.array([[layer.board.size[0] / 2, layer.board.size[1] / 2]])))[0]
        radius = 40.0
    angle = rng.uniform(0, 2 * np.pi)
    offset = rng.uniform(0.8, 1.6) * radius * np.array([np.cos(angle), np.sin(angle)])
    return photometric.glare(colour, tuple(centre + offset), rng.uniform(0.5, 0.9) * radius, rng.uniform(0.6, 1.2))
