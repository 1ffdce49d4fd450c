"""Iterative RANSAC plane extraction with the paper's loop semantics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hazviz.geometry.cloud import Cloud
from hazviz.params import PlaneParams


@dataclass(frozen=True, eq=False)
class Plane:
    """One planar region.

    Attributes:
        normal: (3,) unit normal, oriented so that ``normal . centroid > 0`` (away from the camera).
        offset: d in ``normal . x + d = 0`` (negative for a plane in front of the camera).
        centroid: (3,) inlier centroid, metres.
        inliers: (M,) int64 indices into the cloud.
        polygon: (P, 3) boundary polygon on the plane, metres (convex hull or tighter).
        rejected: None for an accepted plane, else why it was dropped (e.g. "ground").
    """

    normal: np.ndarray
    offset: float
    centroid: np.ndarray
    inliers: np.ndarray
    polygon: np.ndarray
    rejected: str | None = None


@dataclass(frozen=True, eq=False)
class PlaneSet:
    """All planes found in a cloud, accepted and rejected.

    Attributes:
        planes: every plane, in the order RANSAC peeled them.
        labels: (N,) int32 per cloud point: index into ``planes``, or -1 for unassigned.
        reason: why no plane was accepted (None when at least one was).
    """

    planes: tuple[Plane, ...]
    labels: np.ndarray
    reason: str | None = None

    @property
    def accepted(self) -> list[int]:
        return [i for i, p in enumerate(self.planes) if p.rejected is None]


def find_planes(cloud: Cloud, params: PlaneParams) -> PlaneSet:
    raise NotImplementedError  # implemented in the foundation issue
