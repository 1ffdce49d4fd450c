"""A sign-free stand-in for a recording of a room, to composite floor and table signs onto.

    .venv/bin/python examples/room_source.py OUT [--count 16] [--seed 0]
    hazviz synth OUT_COMP --protocol composite --onto OUT --seed 0
    hazviz eval OUT_COMP --diagnose

Real recordings at hand may show no floor with depth (a camera at a wall corner sees none), so the
horizontal half of a composite benchmark would be empty. This renders, with the synthetic
protocols' renderer and depth model, 640x480 frames of a room: a Kinect-like camera 0.9-1.4 m above
a textured floor (concrete, tiles, linoleum), pitched 20-45 degrees down and rolled up to 8, a
wall 2.4-4 m ahead turned up to 30 degrees, and a table top (plywood, painted or plain) 0.45-0.75 m
below the camera, 0.9-1.6 m ahead. Nothing carries a sign. Each image record holds the true
gravity (as an IMU gives it), so the composite tells floors from walls by it. The output is a
dataset folder (docs/dataset-format.md) without annotations.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from hazviz.data.sources.folder import write_intrinsics
from hazviz.synth.depth import DepthModel, sensor_depth
from hazviz.synth.render import render
from hazviz.synth.scene import Camera, Plane, Scene, rotation
from hazviz.synth.writer import coco_categories, encode_depth_png, encode_jpeg

WIDTH, HEIGHT = 640, 480
K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
# Structured-light-like: few isolated dropouts, depth lost only at the most grazing angles (a
# Kinect keeps a floor seen at 70 degrees); the composite wants fully measured spots.
DEPTH_MODEL = DepthModel(dropout=(0.0, 0.0005), hole_area=(0.001, 0.004), grazing_start_deg=78.0, grazing_max_drop=0.3)
LEVEL_DOWN = np.array([0.0, 1.0, 0.0])  # gravity: y points down in the level frame


def _turn(plane: Plane, R: np.ndarray) -> Plane:
    return Plane(plane.kind, plane.texture, R @ plane.origin, R @ plane.ex, R @ plane.ey, plane.size)


def room_scene(rng: np.random.Generator) -> tuple[Scene, np.ndarray]:
    """One room seen by the camera: (scene in the camera frame, gravity (3,) in the camera frame)."""
    pitch, roll = rng.uniform(20, 45), rng.uniform(-8, 8)
    R_lc = rotation(0, -pitch, roll)  # level <- camera
    R_cl = R_lc.T
    flat_x, flat_z = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])  # ex x ey = (0, -1, 0): up
    height = rng.uniform(0.9, 1.4)
    floor = Plane("floor", str(rng.choice(["concrete", "tiles", "linoleum"])), np.array([-7.0, height, 0.2]),
                  flat_x, flat_z, (14.0, 14.0))
    yaw = rng.uniform(-30, 30)
    Rw = rotation(yaw, 0, 0)
    ahead = rng.uniform(2.4, 4.0)
    wall_ex, wall_ey = Rw[:, 0], np.array([0.0, 1.0, 0.0])
    wall = Plane("wall", str(rng.choice(["painted", "painted", "concrete"])),
                 np.array([0.0, -3.0, ahead]) - 8.0 * wall_ex, wall_ex, wall_ey, (16.0, 3.0 + height))
    table_size = (float(rng.uniform(0.9, 1.4)), float(rng.uniform(0.6, 0.9)))
    table_centre = np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.45, 0.75), rng.uniform(0.9, 1.6)])
    Rt = rotation(rng.uniform(-40, 40), 0, 0)
    tx, tz = Rt @ flat_x, Rt @ flat_z
    table = Plane("board", str(rng.choice(["plywood", "painted", "plain"])),
                  table_centre - tx * table_size[0] / 2 - tz * table_size[1] / 2, tx, tz, table_size)
    scene = Scene(Camera(WIDTH, HEIGHT, K.copy()), _turn(table, R_cl), [], _turn(floor, R_cl), _turn(wall, R_cl),
                  {"pitch_deg": round(pitch, 1), "roll_deg": round(roll, 1)})
    return scene, R_cl @ LEVEL_DOWN


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="output dataset folder (created)")
    parser.add_argument("--count", type=int, default=16, help="frames")
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same bytes)")
    args = parser.parse_args()
    (args.out / "color").mkdir(parents=True, exist_ok=False)
    (args.out / "depth").mkdir()
    images = []
    for i in range(args.count):
        rng = np.random.default_rng([args.seed, i])
        scene, gravity = room_scene(rng)
        rendered = render(scene, rng)
        depth = sensor_depth(rendered, float(K[0, 0]), rng, DEPTH_MODEL)
        stem = f"{i:06d}"
        (args.out / "color" / f"{stem}.jpg").write_bytes(encode_jpeg(rendered.rgb, 92))
        (args.out / "depth" / f"{stem}.png").write_bytes(encode_depth_png(depth))
        images.append({"id": i + 1, "file_name": f"color/{stem}.jpg", "width": WIDTH, "height": HEIGHT,
                       "gravity": [round(float(g), 6) for g in gravity], **scene.meta})
    write_intrinsics(args.out / "camera_intrinsic.json", WIDTH, HEIGHT, K)
    coco = {"info": {"description": "sign-free room stand-in (examples/room_source.py)", "seed": args.seed},
            "images": images, "annotations": [], "categories": coco_categories()}
    (args.out / "annotations.json").write_text(json.dumps(coco, indent=1))
    print(f"{args.count} frames in {args.out}")


if __name__ == "__main__":
    main()
