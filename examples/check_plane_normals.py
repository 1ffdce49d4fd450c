"""Check the planes hazviz finds against planes fitted by hand, on any source hazviz reads.

For each ``--region FRAME:X0,Y0,X1,Y1`` (a rectangle of colour pixels that you picked inside one
flat surface), every valid depth pixel in the rectangle is back-projected (the same depth and
intrinsics the pipeline reads) and a plane is fitted to them by least squares (SVD). The plane
hazviz found there is the candidate holding most of the rectangle's cloud points; the script prints
the angle between the two normals, and the hand fit's RMS residual (the depth's own scatter).

Two more figures tell the plane finder's error from the surface's own shape: the angle between the
hand fit and a least-squares fit to hazviz's inliers inside the rectangle only (how its inlier
choice moves the normal on the same pixels), and ``bends``, the largest angle between the hand fit
and fits to the rectangle's four quarters (how far the depth itself is from one plane: a real
sensor's depth of a flat wall can bend by degrees, and then no fit is within 2 degrees of every
other).

    python examples/check_plane_normals.py SOURCE --region 0:200,80,360,400 --region 9:200,80,380,440
"""

from __future__ import annotations

import argparse

import numpy as np

from hazviz.data.sources import open_source
from hazviz.params import Params
from hazviz.pipeline import Pipeline


def fit_by_hand(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (normal (3,), offset) through (M, 3) points: the singular vector of the
    centred points with the smallest singular value."""
    centroid = points.mean(axis=0)
    normal = np.linalg.svd(points - centroid, full_matrices=False)[2][-1]
    return normal, float(-normal @ centroid)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)), 0.0, 1.0))))


def quarter_bend(points: np.ndarray, pixels: np.ndarray, box: tuple[int, int, int, int], normal: np.ndarray) -> float:
    """The largest angle between ``normal`` and least-squares fits to the (M, 3) ``points`` of each
    quarter of ``box`` (their (M, 2) ``pixels`` u, v), quarters with at least 50 points."""
    x0, y0, x1, y1 = box
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    worst = 0.0
    for left in (True, False):
        for top in (True, False):
            sel = ((pixels[:, 0] < xm) == left) & ((pixels[:, 1] < ym) == top)
            if sel.sum() >= 50:
                worst = max(worst, angle_deg(fit_by_hand(points[sel])[0], normal))
    return worst


def region(text: str) -> tuple[int, tuple[int, int, int, int]]:
    frame, box = text.split(":")
    x0, y0, x1, y1 = (int(v) for v in box.split(","))
    return int(frame), (x0, y0, x1, y1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source")
    parser.add_argument("--region", type=region, action="append", required=True, metavar="FRAME:X0,Y0,X1,Y1")
    args = parser.parse_args()
    source = open_source(args.source)
    pipeline = Pipeline(Params())
    worst = 0.0
    for index, (x0, y0, x1, y1) in args.region:
        frame = source[index]
        result = pipeline.run(frame, outputs=())
        K = frame.K
        v, u = np.mgrid[y0:y1, x0:x1]
        z = frame.depth[y0:y1, x0:x1]
        ok = (z > 0) & (z <= result.params.cloud.depth_max)
        points = np.stack([(u[ok] - K[0, 2]) * z[ok] / K[0, 0], (v[ok] - K[1, 2]) * z[ok] / K[1, 1], z[ok]], axis=1)
        points = points.astype(np.float64)
        by_hand, offset = fit_by_hand(points)
        rms = float(np.sqrt(np.mean((points @ by_hand + offset) ** 2)))
        bend = quarter_bend(points, np.stack([u[ok], v[ok]], axis=1), (x0, y0, x1, y1), by_hand)
        px = result.cloud.pixels
        inside = (px[:, 0] >= x0) & (px[:, 0] < x1) & (px[:, 1] >= y0) & (px[:, 1] < y1)
        labels = result.planes.labels[inside]
        labels = labels[labels >= 0]
        if not len(labels):
            print(f"frame {index} [{x0},{y0},{x1},{y1}]: {len(points)} valid px, no plane found there")
            continue
        k = int(np.bincount(labels).argmax())
        plane = result.planes.planes[k]
        angle = angle_deg(plane.normal, by_hand)
        own = result.cloud.points[inside][result.planes.labels[inside] == k].astype(np.float64)
        on_same = angle_deg(fit_by_hand(own)[0], by_hand) if len(own) >= 3 else float("nan")
        worst = max(worst, angle)
        print(f"frame {index} [{x0},{y0},{x1},{y1}]: {len(points)} valid px, hand fit n={np.round(by_hand, 3)} "
              f"(rms {rms * 1e3:.1f} mm, bends {bend:.1f} deg); hazviz plane {k} n={np.round(plane.normal, 3)} "
              f"({np.mean(labels == k):.0%} of the region's cloud points): {angle:.2f} deg; "
              f"its inliers in the rectangle alone: {on_same:.2f} deg")
    print(f"largest angle {worst:.2f} deg")


if __name__ == "__main__":
    main()
