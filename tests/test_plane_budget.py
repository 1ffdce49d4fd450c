"""The plane budget on real-like depth: planes chosen by what they can yield, and horizontal planes
(table tops, floors) rectified from straight above, upright for a camera that faces them."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import real_depth
import scenes
from hazviz.geometry.cloud import backproject
from hazviz.geometry.planes import PlaneRejection, find_planes
from hazviz.geometry.viewpoint import virtual_rotation
from hazviz.params import Params
from hazviz.pipeline import Pipeline

K = real_depth.kinect_intrinsics()
SIZE = real_depth.KINECT_SIZE
SIGN_HALF_DIAGONAL = 0.27 / np.sqrt(2)  # a 0.27 m placard turned 45 degrees


def placards(centres, base=(205, 200, 190)):
    """Texture: bare paint with hazmat-like placards (orange diamond, black symbol, white band) at
    ``centres`` [(a, b)] in plane coordinates."""

    def texture(a, b):
        rgb = np.broadcast_to(np.array(base, np.uint8), (len(a), 3)).copy()
        for ca, cb in centres:
            da, db = a - ca, b - cb
            inside = np.abs(da) + np.abs(db) <= SIGN_HALF_DIAGONAL
            rgb[inside] = (235, 120, 25)
            rgb[inside & (np.abs(db) < 0.025)] = (250, 250, 250)
            rgb[inside & (np.abs(da) < 0.04) & (db > -0.11) & (db < -0.04)] = (15, 15, 15)  # symbol: no depth
            rgb[inside & (np.abs(np.abs(da) + np.abs(db) - 0.17) < 0.008)] = (20, 20, 20)  # inner border
        return rgb

    return texture


def corridor(with_cabinet: bool = True) -> list[scenes.PlaneSpec]:
    """Four bare wall pieces (two side walls, a back wall in two recesses), a bare floor and
    ceiling, and a small cabinet face with two placards 3.2 m away (about 44 px across)."""
    side = lambda x, yaw, col: scenes.PlaneSpec(np.array([x, 0.0, 2.5]), scenes.yawed_axes(yaw), (3.0, 3.0), scenes.solid(col))
    back = lambda x, z, col: scenes.PlaneSpec(np.array([x, 0.0, z]), scenes.yawed_axes(0.0), (0.6, 3.0), scenes.solid(col))
    floor = scenes.PlaneSpec(np.array([0.0, 1.0, 2.5]), scenes.floor_axes(), (1.2, 3.0), scenes.solid((120, 115, 110)))
    ceiling = scenes.PlaneSpec(np.array([0.0, -1.2, 2.5]), scenes.floor_axes() * [1, 1, -1], (1.2, 3.0), scenes.solid((230, 230, 230)))
    planes = [side(-1.2, -90.0, (200, 198, 190)), side(1.2, 90.0, (190, 192, 200)), back(-0.6, 3.9, (210, 205, 200)),
              back(0.6, 3.6, (185, 185, 180)), floor, ceiling]
    if with_cabinet:
        planes.insert(0, scenes.PlaneSpec(np.array([0.25, 0.2, 3.2]), scenes.yawed_axes(10.0), (0.3, 0.45),
                                          placards([(0.0, -0.2), (0.0, 0.2)], base=(170, 170, 175))))
    return planes


def real_like(planes, K=K, size=SIZE, seed=0):
    rgb, depth, label = scenes.render(planes, K, size)
    return rgb, real_depth.kinect_depth(depth, rgb, seed=seed), label


def cabinet_of(planeset, spec):
    return [i for i, p in enumerate(planeset.planes)
            if abs(p.normal @ spec.normal) > 0.99 and np.linalg.norm(p.centroid - spec.center) < 0.3]


def test_a_small_cabinet_face_with_signs_wins_over_a_bare_wall_piece():
    specs = corridor()
    rgb, depth, _ = real_like(specs)
    params = Params().replace(planes__max_planes=4)  # fewer than the corridor's five standing candidates
    cloud = backproject(depth, K, rgb, params.cloud)
    planes = find_planes(cloud, params.planes, None, rgb, K)
    cabinet = cabinet_of(planes, specs[0])
    assert len(cabinet) == 1, planes.selection()
    kept = planes.planes[cabinet[0]]
    assert kept.rejected is None and kept.expected_yield.score > 0
    assert 30 <= kept.expected_yield.sign_px <= 48  # the signs are 30-45 px wide
    vertical = [p for p in planes.planes if not p.horizontal]
    assert len(vertical) > params.planes.max_planes  # more standing candidates than the budget keeps
    skipped = [p for p in vertical if p.rejected is not None]
    assert skipped and all(p.rejected is PlaneRejection.BUDGET and p.expected_yield.score < kept.expected_yield.score
                           for p in skipped)
    assert all(p.rejected is PlaneRejection.BLANK for p in planes.planes if p.horizontal)  # bare floor, ceiling
    assert len(planes.accepted) == params.planes.max_planes
    lines = planes.selection()
    assert f"plane {cabinet[0]} (vertical" in lines[cabinet[0]] and "kept" in lines[cabinet[0]]
    assert any("not kept (budget)" in line for line in lines) and any("not kept (blank)" in line for line in lines)
    # By size and count (peel the largest, stop at four) the cabinet never becomes a plane.
    by_size = find_planes(cloud, params.replace(planes__max_candidates=4, planes__horizontal_prior=0.0).planes, None, rgb, K)
    assert not [i for i in cabinet_of(by_size, specs[0]) if by_size.planes[i].rejected is None]


def printed_all_over(a, b):
    """Texture: a placard's busy print (dark text lines on orange) from edge to edge of its face."""
    rgb = np.broadcast_to(np.array((235, 120, 25), np.uint8), (len(a), 3)).copy()
    rgb[((b * 40) % 1.0 < 0.45) & ((a * 25) % 1.0 < 0.7)] = (20, 20, 20)
    return rgb


def test_a_face_that_its_print_covers_is_rectified_beside_four_bare_wall_pieces():
    # Structure is measured beyond the plane's own texture, its median; where the print covers the
    # whole face that median is the print, so the face yields 0, as the bare wall pieces do, and
    # the larger pieces win the ties. The default budget keeps more planes than a corridor's four
    # bare standing pieces, so the face is rectified all the same.
    specs = corridor(with_cabinet=False)
    specs.insert(0, scenes.PlaneSpec(np.array([0.25, 0.2, 2.5]), scenes.yawed_axes(10.0), (0.2, 0.25), printed_all_over))
    rgb, depth, _ = real_like(specs)
    params = Params()
    planes = find_planes(backproject(depth, K, rgb, params.cloud), params.planes, None, rgb, K)
    face = cabinet_of(planes, specs[0])
    assert len(face) == 1, planes.selection()
    bare_standing = [p for i, p in enumerate(planes.planes) if not p.horizontal and i != face[0]]
    assert len(bare_standing) >= 4 and all(len(p.inliers) > len(planes.planes[face[0]].inliers) for p in bare_standing)
    assert planes.planes[face[0]].rejected is None, planes.selection()
    narrow = params.replace(planes__max_planes=4).planes
    assert find_planes(backproject(depth, K, rgb, params.cloud), narrow, None, rgb, K).planes[face[0]].rejected \
        is PlaneRejection.BUDGET


def test_the_cabinets_signs_get_tiles():
    specs = corridor()
    rgb, depth, _ = real_like(specs)
    result = Pipeline(Params()).run(scenes.frame(rgb, depth, K, stem="corridor"))
    cabinet = cabinet_of(result.planes, specs[0])
    views = [k for k, v in enumerate(result.views) if v.plane in cabinet]
    assert len(views) == 1 and any(t.view == views[0] for t in result.tiles.tiles)
    assert "plane" in result.summary()


def rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) level <- camera: the camera pitched down by ``pitch_deg``, then rolled by ``roll_deg``."""
    p, r = np.radians([pitch_deg, roll_deg])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return Rx @ Rz


TOP_TIP = np.array([0.0, -SIGN_HALF_DIAGONAL])  # the sign's top, away from the camera (b runs towards it)


def sign_reading_away(a, b):
    """A table top with one placard lying on it, its top away from the camera: the upper half dark."""
    rgb = np.broadcast_to(np.array((165, 125, 90), np.uint8), (len(a), 3)).copy()
    inside = np.abs(a) + np.abs(b) <= SIGN_HALF_DIAGONAL
    rgb[inside & (b < 0)] = (25, 25, 25)  # dark print: no depth there
    rgb[inside & (b >= 0)] = (250, 225, 40)
    return rgb


def table_scene(roll_deg: float = 0.0):
    """A camera 1.3 m above the floor, pitched 30 degrees down at a table top 0.55 m below it and
    1.1 m ahead, with a bare wall behind; the planes in the camera frame and level <- camera."""
    R_lc = rotation(-30.0, roll_deg)
    table = scenes.PlaneSpec(np.array([0.0, 0.55, 1.1]), scenes.floor_axes(), (0.5, 0.35), sign_reading_away)
    floor = scenes.PlaneSpec(np.array([0.0, 1.3, 0.0]), scenes.floor_axes(), texture=scenes.solid((110, 105, 100)))
    wall = scenes.PlaneSpec(np.array([0.0, 0.0, 2.6]), scenes.yawed_axes(0.0), texture=scenes.solid((200, 200, 195)))
    planes = [scenes.PlaneSpec(R_lc.T @ p.center, R_lc.T @ p.axes, p.half, p.texture) for p in (table, floor, wall)]
    return planes, R_lc


def table_result(roll_deg: float = 0.0, params: Params | None = None):
    planes, R_lc = table_scene(roll_deg)
    rgb, depth, _ = real_like(planes, seed=3)
    result = Pipeline(params or Params()).run(scenes.frame(rgb, depth, K, stem=f"table{roll_deg}"), outputs=())
    table = [i for i, p in enumerate(result.planes.planes)
             if abs(p.normal @ planes[0].normal) > 0.99 and abs(-p.offset - planes[0].normal @ planes[0].center) < 0.05]
    return result, planes, table


def project(view, K, X):
    x = K @ X
    p = view.H @ np.array([x[0] / x[2], x[1] / x[2], 1.0])
    return p[:2] / p[2]


@pytest.mark.parametrize("roll", [0.0, 25.0])
def test_a_sign_lying_on_a_table_is_rectified_upright(roll):
    result, planes, table = table_result(roll)
    assert len(table) == 1, result.planes.selection()
    plane = result.planes.planes[table[0]]
    assert plane.horizontal and plane.rejected is None
    view = next(v for v in result.views if v.plane == table[0])
    spec = planes[0]
    assert view.R[:, 2] @ spec.normal > 0.999  # the virtual camera looks straight down at it
    top = project(view, K, spec.center + TOP_TIP[0] * spec.axes[:, 0] + TOP_TIP[1] * spec.axes[:, 1])
    bottom = project(view, K, spec.center - TOP_TIP[0] * spec.axes[:, 0] - TOP_TIP[1] * spec.axes[:, 1])
    up = top - bottom
    assert up[1] < 0 and abs(np.degrees(np.arctan2(up[0], -up[1]))) < 3.0  # its top is up, whatever the roll
    # and in the pixels: the dark (top) half is above the light half in the rectified view
    warped = cv2.warpPerspective(result.frame.rgb, view.H, view.size).astype(np.float64).mean(axis=2)
    centre = (top + bottom) / 2
    half = np.abs(up[1]) / 4
    above = warped[int(centre[1] - 1.5 * half):int(centre[1] - 0.5 * half), int(centre[0] - 4):int(centre[0] + 4)]
    below = warped[int(centre[1] + 0.5 * half):int(centre[1] + 1.5 * half), int(centre[0] - 4):int(centre[0] + 4)]
    assert above.mean() < 60 and below.mean() > 150  # the dark print and the light half (mean of the channels)


def test_the_standing_rule_would_turn_the_table_view():
    # the rule for standing planes projects "down" on the plane; for a table it says nothing, and a
    # rolled camera turns the view with it
    _, R_lc = table_scene(25.0)
    down = R_lc.T @ np.array([0.0, 1.0, 0.0])
    normal = down + R_lc.T @ np.array([0.03, 0.0, 0.0])  # a table a little off level
    normal /= np.linalg.norm(normal)
    forward_on_table = np.array([0.0, 0.0, 1.0]) - normal[2] * normal
    standing, lying = virtual_rotation(normal, -down), virtual_rotation(normal, -down, horizontal=True)
    angle = lambda R: np.degrees(np.arccos(np.clip(-R[:, 1] @ forward_on_table / np.linalg.norm(forward_on_table), -1, 1)))
    assert angle(lying) < 1.0 and angle(standing) > 30.0


def test_the_paper_preset_rejects_the_table_as_ground():
    paper = Params.load("paper")
    assert paper.planes.horizontal_prior == 0.0 and paper.planes.max_candidates == paper.planes.max_planes == 1
    planes, _ = table_scene()
    rgb, depth, _ = real_like(planes, seed=3)
    for params in (paper, Params().replace(planes__horizontal_prior=0.0)):
        found = find_planes(backproject(depth, K, rgb, params.cloud), params.planes, None, rgb, K)
        horizontal = [p for p in found.planes if p.horizontal]
        assert horizontal and all(p.rejected is PlaneRejection.GROUND for p in horizontal)
        assert all(not found.planes[i].horizontal for i in found.accepted)


def test_a_bare_table_is_not_rectified():
    planes, R_lc = table_scene()
    bare = [scenes.PlaneSpec(planes[0].center, planes[0].axes, planes[0].half, scenes.solid((165, 125, 90)))] + planes[1:]
    rgb, depth, _ = real_like(bare, seed=3)
    found = find_planes(backproject(depth, K, rgb, Params().cloud), Params().planes, None, rgb, K)
    horizontal = [p for p in found.planes if p.horizontal]
    assert horizontal and all(p.rejected is PlaneRejection.BLANK for p in horizontal)


def tiled_floor(signs=(), tile=0.4, grout=0.012, base=(150, 140, 128)):
    """Texture: floor tiles of ``tile`` metres with dark grout, and composite-sized placards (0.27 m
    tip to tip: 0.19 m a side) lying on it at ``signs`` [(a, b)], each straddling a grout line."""
    half_diagonal = 0.27 / 2

    def texture(a, b):
        rgb = np.broadcast_to(np.array(base, np.uint8), (len(a), 3)).copy()
        on_grout = (np.abs((a + tile / 2) % tile - tile / 2) < grout / 2) | (np.abs((b + tile / 2) % tile - tile / 2) < grout / 2)
        rgb[on_grout] = (105, 98, 90)
        for ca, cb in signs:
            da, db = a - ca, b - cb
            inside = np.abs(da) + np.abs(db) <= half_diagonal
            rgb[inside] = (240, 200, 30)
            rgb[inside & (np.abs(np.abs(da) + np.abs(db) - 0.11) < 0.006)] = (20, 20, 20)  # inner border
            rgb[inside & (np.abs(da) < 0.03) & (db > -0.09) & (db < -0.03)] = (20, 20, 20)  # symbol
            rgb[inside & (np.abs(da) < 0.025) & (db > 0.04) & (db < 0.08)] = (20, 20, 20)  # class digit
        return rgb

    return texture


def tiled_floor_scene(signs=()):
    """A camera 1.2 m above a tiled floor, pitched 40 degrees down, a bare wall 3.5 m ahead."""
    R_lc = rotation(-40.0, 0.0)
    floor = scenes.PlaneSpec(np.array([0.0, 1.2, 0.0]), scenes.floor_axes(), texture=tiled_floor(signs))
    wall = scenes.PlaneSpec(np.array([0.0, 0.0, 3.5]), scenes.yawed_axes(0.0), texture=scenes.solid((200, 200, 195)))
    return [scenes.PlaneSpec(R_lc.T @ p.center, R_lc.T @ p.axes, p.half, p.texture) for p in (floor, wall)]


@pytest.mark.parametrize("with_signs", [True, False])
def test_signs_lying_on_a_tiled_floor_keep_it_and_its_bare_grout_does_not(with_signs):
    # the signs touch the grout net; the tiles it encloses are larger than a sign, so they are not
    # filled in, and the signs stay pieces of their own
    planes = tiled_floor_scene([(0.2, -1.2), (-0.4, -1.0)] if with_signs else [])
    rgb, depth, _ = real_like(planes, seed=5)
    found = find_planes(backproject(depth, K, rgb, Params().cloud), Params().planes, None, rgb, K)
    floor = [p for p in found.planes if p.horizontal and abs(p.normal @ planes[0].normal) > 0.99]
    assert floor, found.selection()
    if with_signs:
        assert any(p.rejected is None and p.expected_yield.structured_px2 > 0 for p in floor), found.selection()
    else:
        assert all(p.rejected is PlaneRejection.BLANK for p in floor), found.selection()


def test_two_placards_one_behind_the_other_on_a_floor_keep_it():
    # two placards 3 cm apart, one behind the other, 2 m ahead of a camera 1 m above the floor:
    # their structure blurs into one blob, longer than a single sign's may be, but it covers two
    # placards' area: a row of signs, not a plank's edge. One of them alone was kept already.
    R_lc = rotation(-20.0, 0.0)
    for signs in ([(0.0, -2.0)], [(0.0, -2.0), (0.08, -2.3)], [(-0.05, -1.8), (0.05, -2.09)]):
        floor = scenes.PlaneSpec(np.array([0.0, 1.0, 0.0]), scenes.floor_axes(),
                                 texture=tiled_floor(signs, tile=50.0, grout=0.0))
        wall = scenes.PlaneSpec(np.array([0.0, 0.0, 5.0]), scenes.yawed_axes(0.0), texture=scenes.solid((200, 200, 195)))
        planes = [scenes.PlaneSpec(R_lc.T @ p.center, R_lc.T @ p.axes, p.half, p.texture) for p in (floor, wall)]
        rgb, depth, _ = real_like(planes, seed=5)
        found = find_planes(backproject(depth, K, rgb, Params().cloud), Params().planes, None, rgb, K)
        on_floor = [p for p in found.planes if p.horizontal and abs(p.normal @ planes[0].normal) > 0.99]
        assert on_floor and any(p.rejected is None for p in on_floor), (signs, found.selection())
