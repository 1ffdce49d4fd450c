"""The geometry of hazviz on one frame, step by step: depth -> planes -> virtual views -> tiles.

    .venv/bin/python examples/geometry_walkthrough.py                     # the bundled sample, frame 0
    .venv/bin/python examples/geometry_walkthrough.py DATASET --frame 5 --out data/walkthrough

Without the bundled sample (and no DATASET) it renders a board in front of a wall above a floor.
The rectified tiles are written as PNGs to --out.
"""

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.geometry.cloud import backproject
from hazviz.geometry.planes import find_planes
from hazviz.geometry.tiles import make_tiles, warp_tiles
from hazviz.geometry.viewpoint import virtual_view
from hazviz.params import Params

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("dataset", nargs="?", help=f"dataset folder (default: {SAMPLE_DIR})")
parser.add_argument("--frame", type=int, default=0)
parser.add_argument("--out", default="data/walkthrough", help="folder for the tile PNGs")
parser.add_argument("--figure", help="also write an overview image: plane outlines and tile footprints, "
                                     "next to the tiles of the smallest plane")
args = parser.parse_args()

# 1. One RGB-D frame: rgb (H, W, 3) uint8, depth (H, W) metres, K (3, 3).
if args.dataset or SAMPLE_DIR.is_dir():
    frame = Dataset(args.dataset or SAMPLE_DIR)[args.frame]
else:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    import scenes  # the tests' tiny renderer of textured planes

    K = scenes.intrinsics(1280, 720)
    rgb, depth, _ = scenes.render(scenes.board_wall_floor(50, 1.5, 0.5, camera_height=0.6), K, (1280, 720),
                                  noise=0.0025, dropout=0.05)
    frame = scenes.frame(rgb, depth, K, stem="rendered")
    print("no bundled sample yet: rendered a board at 50 degrees in front of a wall, above a floor")
print(f"frame {frame.stem}: {frame.size[0]}x{frame.size[1]}, fx={frame.K[0, 0]:.1f}")

# Every tunable value lives in Params; Params.load("paper") gives the paper's settings.
params = Params()

# 2. Back-project the depth on a pixel grid: points (N, 3) in the camera frame, and their pixels.
cloud = backproject(frame.depth, frame.K, frame.rgb, params.cloud)
print(f"cloud: {len(cloud)} points (stride {params.cloud.stride})")

# 3. Peel candidate planes off by RANSAC, each split into regions; the plane budget keeps those of
#    the highest expected yield (a floor or table top only where its region carries structure).
planes = find_planes(cloud, params.planes, None, frame.rgb, frame.K)
for i, plane in enumerate(planes.planes):
    status = f"rejected ({plane.rejected})" if plane.rejected else "accepted"
    print(f"plane {i}: {status}, normal {np.round(plane.normal, 3)}, centroid {np.round(plane.centroid, 2)} m, "
          f"{len(plane.inliers)} points")
print("\n".join(planes.selection()))
if planes.reason:
    print(f"no plane: {planes.reason}")

# 4. A virtual camera 1.2 m in front of each accepted plane, looking straight at it, and the
#    homography H that maps original pixels into it.
views = tuple(virtual_view(i, planes.planes[i], frame.K, frame.size, params.view) for i in planes.accepted)
for v in views:
    print(f"view of plane {v.plane}: rectified box {v.size[0]}x{v.size[1]} px")

# 5. Cover each view's box with detector-sized tiles, and warp them out of the original image.
tiles = make_tiles(views, frame.size, params.tiles)
images = warp_tiles(frame.rgb, tiles)
capped = f", capped from {tiles.requested}" if tiles.capped else ""
print(f"tiles: {len(tiles)} of {params.tiles.tile_size} px at {params.tiles.overlap:.0%} overlap{capped}")
for t in tiles.tiles:
    print(f"  tile {t.id}: view {t.view}, origin {t.origin.astype(int)}, {t.valid_fraction:.0%} seen by the camera, "
          f"{t.plane_fraction:.0%} on its plane")

out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
for t, image in zip(tiles.tiles, images):
    cv2.imwrite(str(out / f"{frame.stem}_view{t.view}_tile{t.id:02d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
print(f"wrote {len(images)} tile PNGs to {out}/")

# 6. Optional overview: the planes and tile footprints in the original image, and the smallest
#    plane rectified (warped with its view's H) with its tiles drawn on it.
if args.figure and len(views):
    from hazviz.geometry.homography import apply_homography

    from hazviz.viz import style

    canvas = frame.rgb.copy()
    # each plane in its colour of the recording and the panel (never an outcome's green, red or yellow)
    colours = [style.plane_color(v.plane) for v in views]
    for k, v in enumerate(views):
        outline = apply_homography(np.linalg.inv(v.H), v.outline)
        cv2.polylines(canvas, [np.round(outline).astype(np.int32)], True, colours[k], 4)
    for t in tiles.tiles:
        cv2.polylines(canvas, [np.round(t.footprint).astype(np.int32)], True, colours[t.view], 1)
    board = min(range(len(views)), key=lambda k: views[k].box[2] * views[k].box[3])
    rectified = cv2.warpPerspective(frame.rgb, views[board].H, views[board].size)
    for t in tiles.tiles:
        if t.view == board:
            x, y = t.origin.astype(int)
            cv2.rectangle(rectified, (x, y), (x + t.size[0] - 1, y + t.size[1] - 1), colours[board], 2)
    height = 540
    def fit(img):
        return cv2.resize(img, (round(img.shape[1] * height / img.shape[0]), height), interpolation=cv2.INTER_AREA)
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    figure = np.hstack([fit(canvas), np.full((height, 8, 3), 255, np.uint8), fit(rectified)])
    cv2.imwrite(args.figure, cv2.cvtColor(figure, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"wrote the overview {args.figure}")
