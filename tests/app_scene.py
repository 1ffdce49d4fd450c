"""A tiny RGB-D dataset for the app tests: an oblique wall in front of the camera, written to disk.

Small (320x240) so the app tests stay fast on two cores; the depth is exact ray-plane geometry,
so RANSAC finds the wall at any sensible threshold.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from hazviz.data.sources.folder import write_intrinsics

W, H, F = 320, 240, 260.0


def wall_depth(yaw_deg: float, distance: float = 1.6) -> np.ndarray:
    """(H, W) float32 metres of a wall yawed by ``yaw_deg`` about the camera's y axis."""
    yaw = np.deg2rad(yaw_deg)
    n = np.array([np.sin(yaw), 0.0, -np.cos(yaw)])  # normal towards the camera
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.stack([(u - W / 2) / F, (v - H / 2) / F, np.ones_like(u)], axis=-1)
    # the plane through (0, 0, distance): n . x = n . (0, 0, distance)
    t = (-np.cos(yaw) * distance) / (rays @ n)
    z = np.where(t > 0, t, 0.0)
    return z.astype(np.float32)


def write_dataset(root: Path, yaws: tuple[float, ...] = (35.0, 20.0, 45.0), *, no_depth: tuple[int, ...] = ()) -> Path:
    """Write one frame per yaw; frames listed in ``no_depth`` get an unreadable depth file."""
    root = Path(root)
    (root / "color").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    write_intrinsics(root / "camera_intrinsic.json", W, H, K)
    rng = np.random.default_rng(0)
    for i, yaw in enumerate(yaws):
        rgb = rng.integers(60, 200, (H, W, 3), dtype=np.uint8)
        rgb[::16] = 255  # a grid, so the rectified views show something
        rgb[:, ::16] = 255
        cv2.imwrite(str(root / "color" / f"{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        depth_path = root / "depth" / f"{i:06d}.png"
        if i in no_depth:
            depth_path.write_bytes(b"this is not a PNG")
        else:
            cv2.imwrite(str(depth_path), np.round(wall_depth(yaw) * 1000).astype(np.uint16))
    return root
