"""A tiny ray-casting renderer of textured planes at known poses, with exact depth.

Tests build their own RGB-D frames with it: a board at a known yaw and distance, optionally in
front of a wall with a floor, with optional depth noise and dropouts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from hazviz.data.frame import Frame
from hazviz.data.sources.folder import write_intrinsics

FX = 920.0


def intrinsics(width: int = 640, height: int = 360, f: float = FX) -> np.ndarray:
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], np.float64)


def checker(cell: float = 0.05, colors=((230, 230, 230), (30, 30, 30))) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Texture: a checkerboard of ``cell`` metres in plane coordinates (a, b)."""
    c = np.array(colors, np.uint8)

    def texture(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return c[(np.floor(a / cell).astype(np.int64) + np.floor(b / cell).astype(np.int64)) % 2]

    return texture


def solid(color) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    return lambda a, b: np.broadcast_to(np.array(color, np.uint8), (len(a), 3))


@dataclass
class PlaneSpec:
    """A rectangle (or an infinite plane) in the camera frame.

    ``axes`` columns are the plane's a (right), b (down) and normal directions; ``center`` its
    centre; ``half`` its half extents along a and b in metres (inf for a wall or floor).
    """

    center: np.ndarray
    axes: np.ndarray
    half: tuple[float, float] = (np.inf, np.inf)
    texture: Callable = field(default_factory=checker)

    @property
    def normal(self) -> np.ndarray:
        return self.axes[:, 2]


def yawed_axes(yaw_deg: float) -> np.ndarray:
    """Axes of a vertical plane facing the camera, turned by ``yaw_deg`` about the camera's y."""
    t = np.radians(yaw_deg)
    return np.stack([[np.cos(t), 0, -np.sin(t)], [0, 1, 0], [np.sin(t), 0, np.cos(t)]], axis=1)


def floor_axes() -> np.ndarray:
    # a = camera x, b = camera -z (towards the camera), normal = +y (down, away from the camera)
    return np.stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]], axis=1).astype(np.float64)


def render(planes: list[PlaneSpec], K: np.ndarray, size: tuple[int, int], noise: float = 0.0,
           dropout: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray-cast the planes -> (rgb (H, W, 3) uint8, depth (H, W) float32 m, label (H, W) int: plane index or -1).

    ``noise`` is the k of sigma = k z^2 depth noise (0.0025 is a realistic stereo camera);
    ``dropout`` the share of depth pixels set to 0.
    """
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1) @ np.linalg.inv(K).T  # z = 1
    best = np.full(len(rays), np.inf)
    label = np.full(len(rays), -1)
    rgb = np.zeros((len(rays), 3), np.uint8)
    for i, p in enumerate(planes):
        n = p.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (n @ p.center) / (rays @ n)
        X = rays * lam[:, None] - p.center
        a, b = X @ p.axes[:, 0], X @ p.axes[:, 1]
        hit = (lam > 0) & (lam < best) & (np.abs(a) <= p.half[0]) & (np.abs(b) <= p.half[1])
        best[hit] = lam[hit]
        label[hit] = i
        rgb[hit] = p.texture(a[hit], b[hit])
    depth = np.where(np.isfinite(best), best, 0.0)  # the ray has z = 1, so lambda is the depth
    rng = np.random.default_rng(seed)
    if noise:
        depth = depth + rng.normal(size=depth.shape) * noise * depth ** 2
    if dropout:
        depth[rng.random(depth.shape) < dropout] = 0
    return rgb.reshape(h, w, 3), depth.reshape(h, w).astype(np.float32), label.reshape(h, w)


def frame(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, stem: str = "synthetic", index: int = 0) -> Frame:
    return Frame(index=index, stem=stem, rgb=rgb, depth=depth, K=K)


def board(yaw_deg: float = 0.0, distance: float = 1.5, side: float = 0.5, offset=(0.0, 0.0),
          texture: Callable | None = None) -> PlaneSpec:
    return PlaneSpec(center=np.array([offset[0], offset[1], distance]), axes=yawed_axes(yaw_deg),
                     half=(side / 2, side / 2), texture=texture or checker())


def board_wall_floor(yaw_deg: float, distance: float = 1.5, side: float = 0.5, gap: float = 0.3,
                     camera_height: float = 0.8) -> list[PlaneSpec]:
    """A board at ``yaw_deg`` ``gap`` metres in front of a wall with the same yaw, above a floor."""
    axes = yawed_axes(yaw_deg)
    wall = PlaneSpec(center=np.array([0, 0, distance]) + gap * axes[:, 2], axes=axes,
                     texture=checker(0.2, ((150, 120, 90), (110, 90, 70))))
    floor = PlaneSpec(center=np.array([0.0, camera_height, 0.0]), axes=floor_axes(),
                      texture=checker(0.3, ((90, 90, 100), (60, 60, 70))))
    return [board(yaw_deg, distance, side), wall, floor]


def write_dataset(root: Path, frames: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray,
                  annotations: dict | None = None, depth_scale: float = 1000.0) -> Path:
    """Write (rgb, depth metres) pairs as a dataset in the layout of docs/dataset-format.md: stems 000000, ..."""
    (root / "color").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    h, w = frames[0][0].shape[:2]
    write_intrinsics(root / "camera_intrinsic.json", w, h, K, depth_scale)
    for i, (rgb, depth) in enumerate(frames):
        cv2.imwrite(str(root / "color" / f"{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"{i:06d}.png"), np.round(depth * depth_scale).astype(np.uint16))
    if annotations is not None:
        import json

        (root / "annotations.json").write_text(json.dumps(annotations), encoding="utf-8")
    return root


def v8_output(rows, nc: int = 13, n: int = 32, background: float = 0.0) -> np.ndarray:
    """A YOLOv8 raw head's (1, 4 + nc, n) output holding ``rows`` of ``(cx, cy, w, h, class
    index, score)`` in input pixels; the other anchors score ``background`` for every class."""
    out = np.zeros((1, 4 + nc, n), np.float32)
    for j, (cx, cy, w, h, c, s) in enumerate(rows):
        out[0, :4, j] = (cx, cy, w, h)
        out[0, 4 + c % nc, j] = s
    out[0, 4:, len(rows):] = background
    return out


def v5_output(rows, nc: int = 13, n: int = 32, split_score: bool = False) -> np.ndarray:
    """A YOLOv5 raw head's (1, n, 5 + nc) output holding ``rows`` (as :func:`v8_output`). The
    objectness is 1, or with ``split_score`` 0.5 for a score up to 0.5, so that objectness times
    class score is still the row's score."""
    out = np.zeros((1, n, 5 + nc), np.float32)
    for j, (cx, cy, w, h, c, s) in enumerate(rows):
        low = split_score and s <= 0.5
        out[0, j, :4] = (cx, cy, w, h)
        out[0, j, 4] = 0.5 if low else 1.0
        out[0, j, 5 + c % nc] = s * 2 if low else s
    return out
