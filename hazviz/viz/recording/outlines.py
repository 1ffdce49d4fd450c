"""Outlines as rerun line strips, and the labels that hang off them.

Outlines are line strips, not Boxes2D: rerun wraps a box's label to the box's width, mid-word, and
centres a strip's on it, over the sign. So the strips carry no label of their own; a label is a
point at a corner of its outline (:func:`log_outlines`).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from hazviz.detect.boxes import box_corners
from hazviz.viz.recording.paths import label_path


def closed(quads: np.ndarray) -> np.ndarray:
    """(N, P, 2|3) polygons -> (N, P + 1, 2|3) closed strips."""
    quads = np.asarray(quads, np.float32)
    return np.concatenate([quads, quads[:, :1]], axis=1) if len(quads) else quads


def box_strips(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) ``x0, y0, x1, y1`` boxes -> (N, 5, 2) closed strips."""
    return closed(box_corners(np.asarray(boxes, np.float32).reshape(-1, 4)))


def rect_strips(origins: np.ndarray, sizes: np.ndarray, A: np.ndarray) -> np.ndarray:
    """(N, 2) origins and (N, 2) sizes of axis-aligned rectangles, mapped by the (3, 3) scale-and-shift
    affine ``A`` -> (N, 5, 2) closed strips."""
    o, sz = np.asarray(origins, np.float64).reshape(-1, 2), np.asarray(sizes, np.float64).reshape(-1, 2)
    corners = np.stack([o, o + [1, 0] * sz, o + sz, o + [0, 1] * sz], axis=1)  # TL, TR, BR, BL
    return closed(corners * A[0, 0] + A[:2, 2])


def log_outlines(rec: rr.RecordingStream, path: str, strips: np.ndarray, colors, labels: list[str], shown: list[bool],
                 radius: float, class_ids: np.ndarray | None = None, below: bool = False) -> None:
    """(N, P, 2) ``strips`` at ``path`` and, at :func:`~hazviz.viz.recording.paths.label_path`, a label
    for each outline where ``shown`` (the style's label rule). A label hangs off a corner of its
    outline, above it (``below`` for misses), so a false positive and the miss it sits on are both
    readable."""
    # class ids for the selection panel; show_labels off, or rerun prints the class name over each outline
    rec.log(path, rr.LineStrips2D(strips, colors=colors, radii=radius, class_ids=class_ids, show_labels=False))
    keep = [i for i, show in enumerate(shown) if show]
    strips = np.asarray(strips, np.float32).reshape(len(shown), -1, 2) if len(shown) else np.zeros((0, 5, 2))
    corners = np.stack([strips[keep, :, 0].min(1), strips[keep, :, 1].max(1) if below else strips[keep, :, 1].min(1)],
                       axis=1) if keep else np.zeros((0, 2))
    point_colors = np.asarray(colors, np.uint8)
    if point_colors.ndim == 2:
        point_colors = point_colors[keep]
    rec.log(label_path(path), rr.Points2D(corners, radii=0.5, colors=point_colors if keep else None,
                                          labels=[labels[i] for i in keep] if keep else None, show_labels=bool(keep)))


def log_no_outlines(rec: rr.RecordingStream, path: str, color, radius: float) -> None:
    """An empty batch of outlines (and labels) at ``path``: re-logged rather than cleared, see
    :class:`~hazviz.viz.recording.frame_logger.FrameLogger`."""
    log_outlines(rec, path, np.zeros((0, 5, 2)), color, [], [], radius)
