"""Metric rectification: the virtual view of a plane is a similarity of its metric coordinates."""

import numpy as np
import pytest

import scenes
from hazviz.geometry.cloud import backproject
from hazviz.geometry.homography import apply_homography, dlt_homography, homogeneous_w
from hazviz.geometry.planes import find_planes
from hazviz.geometry.viewpoint import virtual_rotation, virtual_view
from hazviz.params import Params

SIZE = (640, 360)
K = scenes.intrinsics(*SIZE, f=460.0)
SIDE = 0.5
PARAMS = Params().replace(cloud__stride=2)


def rectify(yaw, distance, noise=0.0, dropout=0.0, params=PARAMS, seed=0):
    spec = scenes.board(yaw, distance, SIDE)
    rgb, depth, _ = scenes.render([spec], K, SIZE, noise=noise, dropout=dropout, seed=seed)
    planes = find_planes(backproject(depth, K, rgb, params.cloud), params.planes)
    assert planes.accepted, planes.reason
    i = planes.accepted[0]
    return spec, virtual_view(i, planes.planes[i], K, SIZE, params.view)


def board_points(spec, ab):
    """(N, 2) metric board coordinates -> (N, 2) original pixels."""
    X = spec.center + ab[:, :1] * spec.axes[:, 0] + ab[:, 1:] * spec.axes[:, 1]
    x = X @ K.T
    return x[:, :2] / x[:, 2:]


def similarity_fit(src, dst):
    """Least-squares dst ~ s Q src + t with Q a rotation: (s, Q, residuals (N,))."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a)
    Q = U @ Vt
    s = S.sum() / (a ** 2).sum()
    return s, Q, np.linalg.norm(b - s * a @ Q.T, axis=1)


GRID = np.stack(np.meshgrid(np.linspace(-0.24, 0.24, 9), np.linspace(-0.24, 0.24, 9)), -1).reshape(-1, 2)


@pytest.mark.parametrize("distance", [1.0, 2.0])
@pytest.mark.parametrize("yaw", [-75, -60, -45, -30, -15, 0, 15, 30, 45, 60, 75])
def test_exact_depth_gives_a_metric_similarity(yaw, distance):
    spec, view = rectify(yaw, distance)
    virtual = apply_homography(view.H, board_points(spec, GRID))
    s, Q, residual = similarity_fit(GRID, virtual)
    expected = K[0, 0] / PARAMS.view.virtual_distance
    assert abs(s / expected - 1) < 0.005
    assert residual.max() < 0.005 * SIDE * expected  # 0.5 % of the plane's size
    assert np.linalg.det(Q) > 0  # not mirrored
    assert abs(np.degrees(np.arctan2(Q[1, 0], Q[0, 0]))) < 0.5  # upright: board "down" is image down


@pytest.mark.parametrize("yaw", [-75, -45, 0, 30, 60, 75])
@pytest.mark.parametrize("distance", [1.0, 2.0])
def test_a_square_stays_square_under_realistic_noise(yaw, distance):
    spec, view = rectify(yaw, distance, noise=0.0025, dropout=0.05, seed=yaw + 100)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * 0.2
    q = apply_homography(view.H, board_points(spec, corners))
    sides = np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)
    diagonals = np.linalg.norm(q[:2] - q[2:], axis=1)
    assert np.ptp(sides) / sides.mean() < 0.03
    assert abs(diagonals[0] / diagonals[1] - 1) < 0.03  # right angles


@pytest.mark.parametrize("yaw", [-60, 0, 45])
def test_closed_form_and_dlt_agree(yaw):
    _, closed = rectify(yaw, 1.5)
    _, dlt = rectify(yaw, 1.5, params=PARAMS.replace(view__homography="dlt"))
    pts = np.stack(np.meshgrid(np.linspace(0, SIZE[0] - 1, 9), np.linspace(0, SIZE[1] - 1, 9)), -1).reshape(-1, 2)
    pts = pts[homogeneous_w(closed.H, pts) > 0.2]
    assert np.abs(apply_homography(closed.H, pts) - apply_homography(dlt.H, pts)).max() < 0.05
    assert np.allclose(closed.box, dlt.box, atol=0.05)


def test_dlt_recovers_a_known_homography():
    H = np.array([[1.2, 0.1, 5.0], [-0.05, 0.9, -3.0], [1e-4, 2e-4, 1.0]])
    src = np.array([[0, 0], [100, 0], [100, 80], [0, 80], [50, 40]], float)
    assert np.allclose(dlt_homography(src, apply_homography(H, src)), H, atol=1e-9)


@pytest.mark.parametrize("normal", [[0, 1, 0], [0, -1, 0], [0, 1, 1e-9], [1e-7, -1, 1e-7], [0.6, 0, 0.8]])
def test_virtual_rotation_is_a_rotation_even_along_the_camera_y(normal):
    n = np.array(normal, float) / np.linalg.norm(normal)
    R = virtual_rotation(n)
    assert np.all(np.isfinite(R))
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(R[:, 2], n)


def test_virtual_camera_sits_in_front_of_the_centroid():
    spec, view = rectify(30, 1.5)
    centroid = view.center + PARAMS.view.virtual_distance * view.R[:, 2]
    assert np.allclose(view.R[:, 2], spec.normal, atol=1e-3)
    # On the board (the inlier centroid leans towards the near side: pixels sample it unevenly).
    assert abs((centroid - spec.center) @ spec.normal) < 1e-3
    assert np.abs((centroid - spec.center) @ spec.axes[:, :2]).max() < SIDE / 4
    # The box starts at the origin and holds the whole board: 0.5 m at f / 1.2 m px per metre.
    assert np.allclose(view.box[:2], 0)
    side_px = SIDE * K[0, 0] / PARAMS.view.virtual_distance
    assert np.allclose(view.box[2:], side_px, rtol=0.03)
