"""Homography maths and the convex-polygon clipping it needs. Pure functions, float64.

Conventions: pixels are ``(u, v)`` with (0, 0) the centre of the top-left pixel, so an image of
size (W, H) covers ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``. A homography maps column vectors
``(u, v, 1)``; :func:`apply_homography` is the one place that divides by w, and every module
that maps points (tiles, back-projection of detections, outlines) goes through it.
"""

from __future__ import annotations

import numpy as np


def plane_homography(K: np.ndarray, K_v: np.ndarray, R: np.ndarray, center: np.ndarray,
                     normal: np.ndarray, distance: float) -> np.ndarray:
    """Closed-form homography induced by a plane, original pixel -> virtual pixel.

    A point X (camera frame) on the plane ``normal . X = distance`` seen at pixel x = K X / z
    has virtual coordinates ``X_v = R^T (X - center)``. On the plane ``normal . X / distance = 1``,
    so ``X - center = (I - center normal^T / distance) X`` and X is ``K^-1 x`` up to scale:

        H = K_v R^T (I - center normal^T / distance) K^-1

    Args:
        K: (3, 3) original intrinsics.
        K_v: (3, 3) virtual intrinsics.
        R: (3, 3) rotation camera <- virtual (columns: virtual x, y, z axes in the camera frame).
        center: (3,) virtual camera centre in the camera frame, metres.
        normal: (3,) unit plane normal, pointing away from the camera.
        distance: distance of the original camera from the plane (``normal . centroid``), > 0.

    Returns:
        (3, 3) H, scaled so that w > 0 exactly for the pixels whose rays hit the plane in
        front of the camera.
    """
    normal = np.asarray(normal, np.float64).reshape(3)
    center = np.asarray(center, np.float64).reshape(3)
    M = np.eye(3) - np.outer(center, normal) / float(distance)
    return np.asarray(K_v, np.float64) @ np.asarray(R, np.float64).T @ M @ np.linalg.inv(np.asarray(K, np.float64))


def dlt_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Normalised direct linear transform: the H with ``dst ~ H src`` (least squares for N > 4).

    Args:
        src: (N, 2) points, N >= 4, no three collinear.
        dst: (N, 2) corresponding points.

    Returns:
        (3, 3) H with ``H[2, 2] = 1`` when possible.
    """
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)
    if len(src) < 4 or len(src) != len(dst):
        raise ValueError(f"dlt_homography needs >= 4 point pairs, got {len(src)} and {len(dst)}")
    Ts, Td = _normaliser(src), _normaliser(dst)
    s = apply_homography(Ts, src)
    d = apply_homography(Td, dst)
    zeros, ones = np.zeros(len(s)), np.ones(len(s))
    rows_u = np.stack([-s[:, 0], -s[:, 1], -ones, zeros, zeros, zeros, d[:, 0] * s[:, 0], d[:, 0] * s[:, 1], d[:, 0]], 1)
    rows_v = np.stack([zeros, zeros, zeros, -s[:, 0], -s[:, 1], -ones, d[:, 1] * s[:, 0], d[:, 1] * s[:, 1], d[:, 1]], 1)
    _, _, vt = np.linalg.svd(np.concatenate([rows_u, rows_v]))
    H = np.linalg.inv(Td) @ vt[-1].reshape(3, 3) @ Ts
    return H / H[2, 2] if abs(H[2, 2]) > 1e-12 else H / np.linalg.norm(H)


def _normaliser(pts: np.ndarray) -> np.ndarray:
    """Hartley's similarity moving (N, 2) points to centroid 0, mean distance sqrt(2)."""
    c = pts.mean(axis=0)
    scale = np.sqrt(2) / max(np.linalg.norm(pts - c, axis=1).mean(), 1e-12)
    return np.array([[scale, 0, -scale * c[0]], [0, scale, -scale * c[1]], [0, 0, 1]])


def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map (N, 2) points through the (3, 3) homography H -> (N, 2) float64.

    Points with w = 0 (on the horizon) come back as inf; points with w < 0 lie behind the
    target camera and come back mirrored, so callers that may see them check :func:`homogeneous_w`.
    """
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    H = np.asarray(H, np.float64)
    u, v = pts[:, 0], pts[:, 1]  # written out: a BLAS matmul is slower here and thrashes on a busy machine
    w = H[2, 0] * u + H[2, 1] * v + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack([(H[0, 0] * u + H[0, 1] * v + H[0, 2]) / w, (H[1, 0] * u + H[1, 1] * v + H[1, 2]) / w], axis=1)


def homogeneous_w(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """The w (third coordinate) of ``H (u, v, 1)`` for (N, 2) points -> (N,)."""
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    H = np.asarray(H, np.float64)
    return H[2, 0] * pts[:, 0] + H[2, 1] * pts[:, 1] + H[2, 2]


def translation(dx: float, dy: float) -> np.ndarray:
    """(3, 3) homography adding (dx, dy) to a pixel."""
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def image_rectangle(image_size: tuple[int, int]) -> np.ndarray:
    """(4, 2) corners TL, TR, BR, BL of the area an image of size (W, H) covers."""
    w, h = image_size
    return np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])


def clip_polygon(poly: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Clip a convex polygon to the half-planes ``a u + b v + c >= 0`` (Sutherland-Hodgman).

    Args:
        poly: (P, 2) vertices in order.
        lines: (L, 3) rows ``(a, b, c)``.

    Returns:
        (Q, 2) the clipped polygon, Q = 0 when nothing is left.
    """
    out = np.asarray(poly, np.float64).reshape(-1, 2)
    for line in np.asarray(lines, np.float64).reshape(-1, 3):
        if len(out) == 0:
            break
        s = out @ line[:2] + line[2]
        inside = s >= 0
        if inside.all():
            continue
        if not inside.any():
            return np.zeros((0, 2))
        nxt = np.roll(np.arange(len(out)), -1)
        kept = []
        for i, j in zip(range(len(out)), nxt):
            if inside[i]:
                kept.append(out[i])
            if inside[i] != inside[j]:
                t = s[i] / (s[i] - s[j])
                kept.append(out[i] + t * (out[j] - out[i]))
        out = np.array(kept)
    return out


def box_lines_through(H: np.ndarray, box: np.ndarray, w_min: float = 1e-6) -> np.ndarray:
    """Half-planes in the *source* image of H whose intersection maps inside ``box`` in the target.

    ``u_t >= x0`` is ``(h1 - x0 h3) . x >= 0`` when ``w = h3 . x > 0``, so a box in the target
    view becomes four linear constraints in the source, plus ``w >= w_min`` that keeps points in
    front of the target camera. Clipping in the source avoids mapping points near the horizon,
    which go to infinity.

    Args:
        H: (3, 3) source pixel -> target pixel, scaled so that w > 0 in front (see
            :func:`plane_homography`).
        box: (4,) ``x0, y0, x1, y1`` in target pixels.
        w_min: smallest w kept.

    Returns:
        (5, 3) lines for :func:`clip_polygon`.
    """
    H = np.asarray(H, np.float64)
    x0, y0, x1, y1 = np.asarray(box, np.float64)
    h1, h2, h3 = H
    return np.stack([h3 - np.array([0.0, 0.0, w_min]), h1 - x0 * h3, x1 * h3 - h1, h2 - y0 * h3, y1 * h3 - h2])


def polygon_area(poly: np.ndarray) -> float:
    """Unsigned area of a simple (P, 2) polygon (shoelace)."""
    p = np.asarray(poly, np.float64).reshape(-1, 2)
    if len(p) < 3:
        return 0.0
    x, y = p[:, 0], p[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2)
