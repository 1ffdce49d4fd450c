"""Vectorised RANSAC for one plane, its least-squares refit, and the inlier tolerance of real depth.

Every hypothesis is scored at once on a small random subsample, the best ones on a larger one, the
last few on (nearly) all points, and the winner is refitted by least squares. It runs from a seeded
``numpy.random.Generator``, so it is deterministic, unlike Open3D's legacy ``segment_plane`` under
two OpenMP threads; it is also several times faster than Open3D's on the same cloud
(``examples/bench_geometry.py --open3d``).

The inlier test takes one tolerance per point (:func:`point_tolerance`): a depth camera that
quantises disparity measures depth in steps that grow with the square of the distance
(dz = z^2 q / (f b)), so a fixed tolerance that suits a board at 1 m cuts a floor at 4 m into
slivers along its depth steps.
"""

from __future__ import annotations

import numpy as np

# Preemptive RANSAC scoring rounds: (points sampled, hypotheses that survive the round).
SCORE_ROUNDS = ((192, 40), (1536, 4), (16384, 1))
FIT_SAMPLE = 8192  # most points a least-squares refit uses (an even subsample beyond)
MIN_LEVELS = 8  # distinct depth values a frame needs before its depth step is read from them


def depth_step_from_levels(z: np.ndarray) -> float:
    """The sensor's depth step at 1 m (metres), read from the distinct depth values ``z`` (N,) of a frame.

    A sensor that quantises disparity reports depth on levels ``c z^2`` apart; between neighbouring
    levels of one surface the gap is exactly that step, so the median of ``gap / z^2`` over the
    frame's sorted distinct values is ``c``. Gaps between surfaces are few and do not move the
    median. Depth stored finer than the sensor's step (rendered or interpolated depth) gives the
    storage unit's step instead, which is what that depth can resolve. 0 with too few levels.
    """
    levels = np.unique(np.asarray(z, np.float32))
    levels = levels[np.isfinite(levels) & (levels > 0)]
    if len(levels) < MIN_LEVELS:
        return 0.0
    mid = (levels[1:] + levels[:-1]) / 2
    return float(np.median(np.diff(levels) / (mid * mid)))


def point_tolerance(z: np.ndarray, floor: float, step_at_1m: float, steps: float) -> np.ndarray:
    """(N,) float32 inlier tolerance of points at depths ``z`` (N,): ``floor`` metres, or ``steps``
    depth steps of the sensor at that depth (``step_at_1m z^2``) where that is larger."""
    tol = np.full(len(z), np.float32(floor), np.float32)
    if step_at_1m > 0 and steps > 0:
        z = np.asarray(z, np.float32)
        np.maximum(tol, np.float32(steps * step_at_1m) * z * z, out=tol)
    return tol


def plane_distances(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Unsigned distances (M,) float32 of (M, 3) float32 points to a plane."""
    # Written out instead of ``points @ normal``: BLAS threads thrash on a busy machine (10x slower).
    n = np.asarray(normal, np.float32)
    return np.abs(points[:, 0] * n[0] + points[:, 1] * n[1] + points[:, 2] * n[2] + np.float32(offset))


def _inlier_counts(points: np.ndarray, tolerance: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Inliers (P,) of each of P planes among (M, 3) points with tolerances (M,); in place and
    without BLAS (see :func:`plane_distances`)."""
    n = normals.T
    d = points[:, 0:1] * n[0]
    d += points[:, 1:2] * n[1]
    d += points[:, 2:3] * n[2]
    d += offsets
    np.abs(d, out=d)
    return np.count_nonzero(d <= tolerance[:, None], axis=0)


def ransac_plane(points: np.ndarray, tolerance: np.ndarray, iterations: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """Best plane ``(normal (3,), offset)`` through (M, 3) float32 points with inlier tolerances
    (M,) float32, or None if all samples are degenerate."""
    m = len(points)
    triples = points[rng.integers(0, m, size=(iterations, 3))].astype(np.float64)
    ab, ac = triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0]
    normals = np.cross(ab, ac)
    norms = np.linalg.norm(normals, axis=1)
    # Degenerate samples: repeated or (nearly) collinear points, sin(angle at a) < 1e-3.
    ok = norms > 1e-3 * np.linalg.norm(ab, axis=1) * np.linalg.norm(ac, axis=1) + 1e-15
    if not ok.any():
        return None
    normals = (normals[ok] / norms[ok, None]).astype(np.float32)
    offsets = -np.einsum("ij,ij->i", normals, triples[ok, 0].astype(np.float32))
    # Preemptive scoring: every hypothesis on a few points, the best ones on more, the last few on
    # (up to the last round's size of) all. Each round's sample comes from the seeded generator.
    keep = np.arange(len(normals))
    for size, survivors in SCORE_ROUNDS:
        pick = rng.choice(m, size, replace=False) if m > size else slice(None)
        sample, sample_tol = points[pick], tolerance[pick]
        counts = np.zeros(len(keep), np.int64)
        chunk = max(1, 2_000_000 // len(sample))  # bounds the (sample, hypotheses) matrix to ~16 MB
        for i in range(0, len(keep), chunk):
            part = keep[i:i + chunk]
            counts[i:i + chunk] = _inlier_counts(sample, sample_tol, normals[part], offsets[part])
        keep = keep[np.argsort(-counts, kind="stable")[:survivors]]
        if m <= size:
            break
    best = keep[0]
    return normals[best], float(offsets[best])


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through (M, 3) points, oriented away from the camera: (normal (3,) float64, offset)."""
    if len(points) > FIT_SAMPLE:
        points = points[:: len(points) // FIT_SAMPLE]
    points = points.astype(np.float64)
    centroid = points.mean(axis=0)
    centred = points - centroid
    _, vecs = np.linalg.eigh(np.einsum("ij,ik->jk", centred, centred))
    normal = vecs[:, 0]
    if normal @ centroid < 0:
        normal = -normal
    return normal, float(-normal @ centroid)
