"""Does the geometry hand every ground-truth sign to the detector? (no detector needed)

    .venv/bin/python examples/geometry_coverage.py DATASET [--set tiles.max_tiles=48 ...]

For each annotated sign (its outline, ``segmentation`` in the COCO file) it checks that
  1. its centre lies on an accepted plane: inside that view's outline, that plane is the first
     one the pixel's ray meets, and the measured depth there agrees with the plane's (a sign on
     a board that was not found does not count as lying on the wall behind it);
  2. the whole outline lies inside one tile of that view;
and prints the sign's tip-to-tip size in the rectified view (the detector was trained on ~115 px).
"""

import argparse
from collections import Counter, defaultdict

import numpy as np

from hazviz.data.sources.folder import Dataset
from hazviz.detect.merge import inside_polygon
from hazviz.geometry.homography import apply_homography
from hazviz.params_cli import add_cli_arguments, from_cli
from hazviz.pipeline import Pipeline

DEPTH_TOLERANCE = 0.05  # metres between the plane and the measured depth at the sign's centre

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("dataset")
add_cli_arguments(parser)
args = parser.parse_args()
dataset, params = Dataset(args.dataset), from_cli(args)
pipeline = Pipeline(params)

counts: dict = defaultdict(Counter)
sizes, rectify_ms = [], []
for frame in dataset:
    result = pipeline.run(frame)
    rectify_ms.append(result.rectify_ms)
    angle = frame.meta.get("angle_deg", "-")
    for outline in frame.gt_polygons:
        if len(outline) < 3:
            continue
        counts[angle]["signs"] += 1
        centre = outline.mean(axis=0, keepdims=True)
        ray = np.linalg.inv(frame.K) @ np.array([centre[0, 0], centre[0, 1], 1.0])
        u, v = np.round(centre[0]).astype(int)
        measured = np.nan
        for r in (2, 8, 16):  # the sign's centre may have no depth (dropouts): look a little wider
            patch = frame.depth[max(v - r, 0):v + r + 1, max(u - r, 0):u + r + 1]
            if (patch > 0).any():
                measured = float(np.median(patch[patch > 0]))
                break
        view, nearest = None, np.inf
        for vi, vv in enumerate(result.views):
            plane = result.planes.planes[vv.plane]
            depth = (plane.normal @ plane.centroid) / (plane.normal @ ray)  # z of the ray's hit (ray z = 1)
            if 0 < depth < nearest and inside_polygon(apply_homography(vv.H, centre), vv.outline)[0]:
                view, nearest = vi, depth
        # The sign must really lie on that plane: its measured depth agrees with the plane's.
        if view is None or not abs(nearest - measured) < DEPTH_TOLERANCE:
            continue
        counts[angle]["on a plane"] += 1
        rectified = apply_homography(result.views[view].H, outline)
        sizes.append(np.linalg.norm(rectified[0] - rectified[len(rectified) // 2]))
        for t in result.tiles.tiles:
            in_tile = apply_homography(t.H, outline)
            if t.view == view and in_tile.min() >= 0 and in_tile.max() <= t.size[0] - 1:
                counts[angle]["inside a tile"] += 1
                break

total = sum(counts.values(), Counter())
print(f"{args.dataset}: {len(dataset)} frames, params {args.params or 'defaults'} {' '.join(args.set_params)}")
print(f"  {'angle':>6} {'signs':>6} {'on a plane':>11} {'inside a tile':>14}")
for angle in sorted(counts, key=lambda a: (isinstance(a, str), a if not isinstance(a, str) else 0, str(a))):
    c = counts[angle]
    print(f"  {angle!s:>6} {c['signs']:6d} {c['on a plane']:11d} {c['inside a tile']:14d}")
print(f"  {'all':>6} {total['signs']:6d} {total['on a plane']:11d} {total['inside a tile']:14d}")
if sizes:
    p10, p50, p90 = np.percentile(sizes, [10, 50, 90])
    print(f"rectified sign size (tip to tip): median {p50:.1f} px, 10-90 % {p10:.1f}-{p90:.1f} px")
print(f"median geometry time {np.median(rectify_ms):.1f} ms per frame (cloud..warp, this machine now)")
