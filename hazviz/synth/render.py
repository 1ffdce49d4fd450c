"""Exact planar rendering: homography warps of per-plane textures, z-buffered, anti-aliased, lit.

Planes are rendered by ``cv2.warpPerspective`` of their texture, which is exact for planes. The board
(the only surface with fine detail) is warped at ``ss``x supersampling inside its bounding box, from a
texture whose texel counts along u and v are matched to the board's projected edge lengths (an
anisotropic mip level: an oblique board is minified along one axis only), then area-averaged down.
Floor and wall carry low-frequency textures and are warped at 1x. Depth per pixel is the analytic
ray-plane intersection, and the nearest plane wins (z-buffer).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hazviz.synth.placards import placard_level, printed_look
from hazviz.synth.scene import SIGN_SIZE_M, Camera, Plane, Scene, Sign
from hazviz.synth.textures import far_scene, smooth_noise, surface

PLANE_IDS = {"board": 0, "floor": 1, "wall": 2}
FLOOR_WALL_PX_PER_M = {"floor": 100.0, "wall": 80.0}
BOARD_MAX_PX_PER_M = 800.0  # background grain; the placards get their own full-resolution texels
MAX_TEXELS = 4096
_TO_LINEAR = np.power(np.linspace(0, 1, 4096, dtype=np.float32), np.float32(2.2))
_TO_SRGB = np.power(np.linspace(0, 1, 4096, dtype=np.float32), np.float32(1 / 2.2))


@dataclass
class Rendered:
    """A rendered frame before the sensor's depth model.

    Attributes (all (H, W)):
        rgb: (H, W, 3) uint8 colour as the camera outputs it (before JPEG).
        z: float32 true depth in metres of the visible surface, inf where only the far scene is seen.
        z_board: float32 board depth (inf off the board); z_behind: float32 depth behind the board.
        board_alpha: float32 board coverage in [0, 1] (anti-aliased edges).
        plane_id: int8 visible plane (-1 far scene, 0 board, 1 floor, 2 wall).
        cos_incidence: float32 |cos| of the angle between viewing ray and surface normal.
        labels: int16 index + 1 into scene.signs of the sign drawn at each pixel, 0 elsewhere
            (only with ``with_labels``).
    """

    rgb: np.ndarray
    z: np.ndarray
    z_board: np.ndarray
    z_behind: np.ndarray
    board_alpha: np.ndarray
    plane_id: np.ndarray
    cos_incidence: np.ndarray
    labels: np.ndarray | None = None


def ray_grid(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 x/z and y/z of each pixel centre's viewing ray."""
    K = camera.K
    xs = (np.arange(camera.width, dtype=np.float32) - K[0, 2]) / K[0, 0]
    ys = (np.arange(camera.height, dtype=np.float32) - K[1, 2]) / K[1, 1]
    return np.broadcast_to(xs[None, :], (camera.height, camera.width)), np.broadcast_to(ys[:, None], (camera.height, camera.width))


def plane_depth(plane: Plane, rx: np.ndarray, ry: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ray-plane intersection. Returns (H, W) float32 z (inf where the plane is behind the camera)
    and (H, W) float32 |cos| of the incidence angle."""
    n, d = plane.normal.astype(np.float32), np.float32(plane.offset)
    denom = n[0] * rx + n[1] * ry + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = d / denom
        cos = np.abs(denom) / np.sqrt(rx * rx + ry * ry + 1)
    z = np.where(z > 1e-3, z, np.inf).astype(np.float32)
    return z, cos.astype(np.float32)


def texel_to_image(plane: Plane, K: np.ndarray, texels: tuple[int, int], ss: int = 1, offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(3, 3) homography from texel (column, row) of a ``texels`` = (Nu, Nv) texture of ``plane`` to
    pixels of an ``ss``x supersampled image whose 1x pixel ``offset`` is its origin (pixel centres at
    integers, OpenCV convention, at both ends)."""
    w, h = plane.size
    su, sv = w / texels[0], h / texels[1]
    T = np.array([[su, 0, 0.5 * su], [0, sv, 0.5 * sv], [0, 0, 1.0]])
    S = np.array([[ss, 0, 0.5 * ss - 0.5 - ss * offset[0]], [0, ss, 0.5 * ss - 0.5 - ss * offset[1]], [0, 0, 1.0]])
    return S @ plane.homography(K) @ T


def board_texels(board: Plane, K: np.ndarray, ss: int) -> tuple[int, int]:
    """Texel counts (Nu, Nv) that sample the board about once per supersampled pixel where it is
    largest in the image."""
    c = (K @ board.corners().T).T
    p = c[:, :2] / c[:, 2:3]
    lu = max(np.linalg.norm(p[1] - p[0]), np.linalg.norm(p[2] - p[3]))
    lv = max(np.linalg.norm(p[3] - p[0]), np.linalg.norm(p[2] - p[1]))
    return int(np.clip(np.ceil(lu * ss * 1.05), 8, MAX_TEXELS)), int(np.clip(np.ceil(lv * ss * 1.05), 8, MAX_TEXELS))


def _visible_window(board: Plane, cam: Camera, signs: list[Sign] = ()) -> tuple[Plane, list[Sign]]:
    """The part of a plane that can be seen (a sub-rectangle, with the signs moved into its
    coordinates), so a plane much larger than the image (a close-up crop) is not textured in full.

    The window is the plane's intersection with the back-projected image rectangle, when all four
    image corners' rays hit the plane in front of the camera; else the whole plane."""
    signs = list(signs)
    corners = np.array([[-1, -1], [cam.width, -1], [cam.width, cam.height], [-1, cam.height]], np.float64)
    rays = np.column_stack([corners, np.ones(4)]) @ np.linalg.inv(cam.K).T
    n, d = board.normal, board.offset
    t = d / (rays @ n)
    if not np.all(t > 0):
        return board, signs
    uv = (rays * t[:, None] - board.origin) @ np.column_stack([board.ex, board.ey])
    u0, v0 = np.maximum(uv.min(axis=0) - 0.01, 0)
    u1, v1 = np.minimum(uv.max(axis=0) + 0.01, board.size)
    if u1 <= u0 or v1 <= v0 or (u0 == 0 and v0 == 0 and (u1, v1) == tuple(board.size)):
        return board, signs
    window = Plane(board.kind, board.texture, board.points(np.array([[u0, v0]]))[0], board.ex, board.ey,
                   (float(u1 - u0), float(v1 - v0)))
    signs = [Sign(s.category_id, (s.center[0] - u0, s.center[1] - v0)) for s in signs]
    return window, signs


def board_texture(board: Plane, signs: list[Sign], texels: tuple[int, int], rng: np.random.Generator,
                  with_text: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The board's texture: background plus printed placards.

    Returns:
        (Nv, Nu, 3) float32 sRGB and (Nv, Nu) int16 sign labels (index + 1 into ``signs``, 0 = board).
    """
    nu, nv = texels
    w, h = board.size
    density = min(max(nu / w, nv / h), BOARD_MAX_PX_PER_M)
    bg = surface(board.texture, rng, (w, h), density)
    interp = cv2.INTER_AREA if bg.shape[1] >= nu and bg.shape[0] >= nv else cv2.INTER_LINEAR
    tex = cv2.resize(bg, (nu, nv), interpolation=interp)
    labels = np.zeros((nv, nu), np.int16)
    print_seed = int(rng.integers(2**31))
    r = SIGN_SIZE_M / 2
    for k, sign in enumerate(signs):
        u, v = sign.center
        i0, i1 = int(round((u - r) * nu / w)), int(round((u + r) * nu / w))
        j0, j1 = int(round((v - r) * nv / h)), int(round((v + r) * nv / h))
        cj0, cj1, ci0, ci1 = max(j0, 0), min(j1, nv), max(i0, 0), min(i1, nu)
        if i1 - i0 < 1 or j1 - j0 < 1 or cj1 <= cj0 or ci1 <= ci0:
            continue
        master = placard_level(sign.category_id, max(i1 - i0, j1 - j0), with_text)
        art = cv2.resize(master, (i1 - i0, j1 - j0), interpolation=cv2.INTER_AREA)
        art = art.astype(np.float32) / 255.0
        rgb = printed_look(art[..., :3], np.random.default_rng(print_seed))  # one printer for all signs
        a = art[..., 3:]
        sl = (slice(cj0 - j0, cj1 - j0), slice(ci0 - i0, ci1 - i0))
        region = tex[cj0:cj1, ci0:ci1]
        tex[cj0:cj1, ci0:ci1] = a[sl] * rgb[sl] + (1 - a[sl]) * region
        labels[cj0:cj1, ci0:ci1][a[sl][..., 0] > 0.05] = k + 1  # any ink or paper of the sign
    return tex, labels


def _warp(tex: np.ndarray, M: np.ndarray, size: tuple[int, int], interp: int = cv2.INTER_LINEAR) -> np.ndarray:
    return cv2.warpPerspective(tex, M, size, flags=interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _with_alpha(rgb: np.ndarray) -> np.ndarray:
    """(h, w, 3) float32 -> (h, w, 4) uint8 RGBA with alpha 255 (the warp's coverage channel)."""
    out = np.empty(rgb.shape[:2] + (4,), np.uint8)
    out[..., :3] = np.clip(rgb * 255 + 0.5, 0, 255)
    out[..., 3] = 255
    return out


def render(scene: Scene, rng: np.random.Generator, *, ss: int = 2, with_labels: bool = False,
           with_text: bool = True, photometric: bool = True) -> Rendered:
    """Render ``scene``: colour, true depth and per-pixel geometry.

    Args:
        ss: supersampling factor of the board.
        with_labels: also return the per-pixel sign labels (for tests and masks).
        with_text: draw the placards' ``<text>`` digits (the tests turn them off to prove they render).
        photometric: apply lighting, white balance, vignetting, blur and sensor noise.
    """
    cam = scene.camera
    K = cam.K
    rx, ry = ray_grid(cam)
    colour, z_bg, plane_id, cos_inc, normals = _floor_and_wall(scene, rx, ry, rng)

    board, signs = _visible_window(scene.board, cam, scene.signs)
    z_board_full, cos_board = plane_depth(board, rx, ry)
    texels = board_texels(board, K, ss)
    tex, tex_labels = board_texture(board, signs, texels, rng, with_text=with_text)
    alpha = _paint_board(colour, board, tex, texels, K, ss, z_board_full, z_bg)
    on_board = alpha >= 0.5
    z_board = np.where(alpha > 0, z_board_full, np.inf).astype(np.float32)
    z = np.where(on_board, z_board_full, z_bg).astype(np.float32)
    plane_id[on_board] = 0
    cos_inc[on_board] = cos_board[on_board]
    normals[on_board] = _towards_camera(board.normal)

    labels = None
    if with_labels:
        M1 = texel_to_image(board, K, texels, 1)
        labels = _warp(tex_labels, M1, (cam.width, cam.height), cv2.INTER_NEAREST)
        labels[~on_board] = 0

    if photometric:
        colour = camera_response(colour, z, normals, rx, ry, scene, rng, behind_board=~on_board & np.isfinite(z))
    rgb = np.clip(colour * 255 + 0.5, 0, 255).astype(np.uint8)
    return Rendered(rgb, z, z_board, z_bg, alpha, plane_id, cos_inc, labels)


def _floor_and_wall(scene: Scene, rx: np.ndarray, ry: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """The scene without its board: the far background, then the floor and the wall z-tested over it.

    Returns (H, W, 3) float32 colour in 0..1, (H, W) float32 depth (inf where only the far
    background is seen), (H, W) int8 plane ids (-1 none), (H, W) float32 cosine of incidence and
    (H, W, 3) float32 normals facing the camera.
    """
    cam = scene.camera
    H, W, K = cam.height, cam.width, cam.K
    colour = far_scene(rng, H, W)
    z_bg = np.full((H, W), np.inf, np.float32)
    plane_id = np.full((H, W), -1, np.int8)
    cos_inc = np.ones((H, W), np.float32)
    normals = np.zeros((H, W, 3), np.float32)
    normals[..., 2] = -1.0
    for plane in (scene.floor, scene.wall):
        if plane is None:
            continue
        plane = _visible_window(plane, cam)[0]
        density = FLOOR_WALL_PX_PER_M[plane.kind]
        tex = _with_alpha(surface(plane.texture, rng, plane.size, density))
        warped = _warp(tex, texel_to_image(plane, K, (tex.shape[1], tex.shape[0])), (W, H))
        z, cos = plane_depth(plane, rx, ry)
        sel = (warped[..., 3] > 127) & (z < z_bg)
        colour[sel] = warped[..., :3][sel].astype(np.float32) / 255.0
        z_bg[sel], cos_inc[sel], plane_id[sel] = z[sel], cos[sel], PLANE_IDS[plane.kind]
        normals[sel] = _towards_camera(plane.normal)
    return colour, z_bg, plane_id, cos_inc, normals


def _paint_board(colour: np.ndarray, board: Plane, tex: np.ndarray, texels: tuple[int, int], K: np.ndarray, ss: int,
                 z_board: np.ndarray, z_bg: np.ndarray) -> np.ndarray:
    """Paint the board's texture over ``colour`` ((H, W, 3), in place) where the board is nearer
    than ``z_bg``, warped at ``ss``-fold supersampling and averaged down; returns its (H, W)
    float32 coverage."""
    H, W = colour.shape[:2]
    alpha = np.zeros((H, W), np.float32)
    corners = (K @ board.corners().T).T
    if not np.all(corners[:, 2] > 1e-3):
        return alpha
    p = corners[:, :2] / corners[:, 2:3]
    x0, y0 = (int(np.clip(np.floor(p[:, i].min()) - 2, 0, n)) for i, n in ((0, W), (1, H)))
    x1, y1 = (int(np.clip(np.ceil(p[:, i].max()) + 3, 0, n)) for i, n in ((0, W), (1, H)))
    if x1 <= x0 or y1 <= y0:
        return alpha
    M = texel_to_image(board, K, texels, ss, (x0, y0))
    big = _warp(_with_alpha(tex), M, ((x1 - x0) * ss, (y1 - y0) * ss))
    small = cv2.resize(big, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA) if ss > 1 else big
    small = small.astype(np.float32) / 255.0
    a = small[..., 3]
    in_front = z_board[y0:y1, x0:x1] < z_bg[y0:y1, x0:x1]  # z-test against floor and wall
    a = np.where(in_front, a, 0).astype(np.float32)
    alpha[y0:y1, x0:x1] = a
    # premultiplied board over the background
    colour[y0:y1, x0:x1] = small[..., :3] * in_front[..., None] + (1 - a[..., None]) * colour[y0:y1, x0:x1]
    return alpha


def _towards_camera(n: np.ndarray) -> np.ndarray:
    """The plane normal flipped to face the camera at the origin (valid for planes in front)."""
    n = np.asarray(n, np.float32)
    return -n if n[2] > 0 else n


def _board_shadow(X: tuple[np.ndarray, np.ndarray, np.ndarray], light: np.ndarray, board: Plane) -> np.ndarray:
    """(H, W) float32 1 where the segment from the point X = (x, y, z) arrays, each (H, W), to the
    light crosses the board, else 0."""
    n = board.normal.astype(np.float32)
    ex, ey = board.ex.astype(np.float32), board.ey.astype(np.float32)
    sx, sy, sz = light[0] - X[0], light[1] - X[1], light[2] - X[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.float32(board.offset) - (n[0] * X[0] + n[1] * X[1] + n[2] * X[2])) / (n[0] * sx + n[1] * sy + n[2] * sz)
    hx, hy, hz = X[0] + t * sx - board.origin[0], X[1] + t * sy - board.origin[1], X[2] + t * sz - board.origin[2]
    u = ex[0] * hx + ex[1] * hy + ex[2] * hz
    v = ey[0] * hx + ey[1] * hy + ey[2] * hz
    inside = (t > 1e-3) & (t < 1) & (u >= 0) & (u <= board.size[0]) & (v >= 0) & (v <= board.size[1])
    return inside.astype(np.float32)


def camera_response(srgb: np.ndarray, z: np.ndarray, normals: np.ndarray, rx: np.ndarray, ry: np.ndarray,
                     scene: Scene, rng: np.random.Generator, behind_board: np.ndarray | None = None) -> np.ndarray:
    """Lighting and the camera: point-light Lambert shading with ambient and the board's soft shadow
    on floor and wall, uneven room light, exposure and white balance jitter, vignetting, lens blur and
    shot + read noise. (H, W, 3) float32 in/out."""
    H, W = z.shape
    lin = _TO_LINEAR[np.clip(srgb * 4095 + 0.5, 0, 4095).astype(np.uint16)]  # LUTs: 10x faster than power
    zc = np.where(np.isfinite(z), z, np.float32(6.0))
    X = (rx * zc, ry * zc, zc)
    light = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-2.5, -0.8), rng.uniform(-0.5, 1.5)], np.float32)
    lx, ly, lz = light[0] - X[0], light[1] - X[1], light[2] - X[2]
    dist2 = lx * lx + ly * ly + lz * lz
    lam = np.clip((normals[..., 0] * lx + normals[..., 1] * ly + normals[..., 2] * lz) / np.sqrt(dist2), 0, 1)
    centre = scene.board.points(np.array([[scene.board.size[0] / 2, scene.board.size[1] / 2]]))[0].astype(np.float32)
    ref2 = np.float32(np.sum((light - centre) ** 2))
    ambient = np.float32(rng.uniform(0.35, 0.6))
    direct = lam * np.minimum(ref2 / dist2, np.float32(3.0))
    if behind_board is not None and behind_board.any():
        shadow = cv2.GaussianBlur(_board_shadow(X, light, scene.board) * behind_board, (0, 0), 4.0)
        direct *= 1 - np.float32(0.85) * shadow
    shading = ambient + (1 - ambient) * direct
    shading[~np.isfinite(z)] = rng.uniform(0.5, 1.0)  # the far scene is lit by the room, not the lamp
    room = 1 + 0.08 * smooth_noise(rng, H, W, W / 3)
    exposure = np.exp(rng.uniform(np.log(0.8), np.log(1.3)))
    wb = np.array([rng.uniform(0.92, 1.08), 1.0, rng.uniform(0.90, 1.08)], np.float32)
    # radial falloff about the image centre (a crop's principal point may lie outside it)
    yy = (np.arange(H, dtype=np.float32) - (H - 1) / 2)[:, None] / (H / 2)
    xx = (np.arange(W, dtype=np.float32) - (W - 1) / 2)[None, :] / (W / 2)
    r2 = (xx * xx * W * W + yy * yy * H * H) / float(W * W + H * H)
    vignette = 1 - rng.uniform(0.15, 0.35) * r2
    lin = lin * (shading * room * vignette * exposure)[..., None] * wb
    lin = cv2.GaussianBlur(lin, (0, 0), rng.uniform(0.45, 0.8))
    sigma = np.sqrt(rng.uniform(0.0003, 0.0008) * np.clip(lin, 0, None) + rng.uniform(1e-5, 4e-5))
    lin = lin + sigma * rng.standard_normal(lin.shape, dtype=np.float32)
    return _TO_SRGB[np.clip(lin * 4095 + 0.5, 0, 4095).astype(np.uint16)]
