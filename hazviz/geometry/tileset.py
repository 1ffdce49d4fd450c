"""The tile stage's records, the samples a tile is measured at, and the plain tile cap.

:mod:`hazviz.geometry.tiles` covers each view with tiles and :mod:`hazviz.geometry.budget`
chooses which of them run; both speak in the records here. A cover's tiles are
:class:`TileCandidate` records until the cap (:func:`build_tiles`) or the budget turns the kept
ones into :class:`Tile` records of a :class:`TileSet`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from hazviz.compat import StrEnum
from hazviz.geometry.homography import apply_homography, homogeneous_w, image_rectangle, translation
from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import TileParams

VALID_SAMPLES = 12  # samples per tile side used to measure the share of a tile the camera sees

ViewH = Callable[["int | None"], np.ndarray]          # a tile's view -> its (3, 3) original -> virtual map
ViewCentre = Callable[["int | None"], np.ndarray]     # a tile's view -> (2,) its plane's centre, virtual px


@dataclass(frozen=True, eq=False)
class Tile:
    """One detector-input tile of a virtual view.

    Attributes:
        id: index in ``TileSet.tiles``.
        view: index of its view in ``FrameResult.views``; None for a tile of the raw image
            (:func:`~hazviz.geometry.tiles.grid_tiles`).
        origin: (2,) top-left corner in virtual pixels (integers).
        size: (width, height) in pixels.
        H: (3, 3) original pixel -> tile pixel, ``T(-origin) @ view.H``.
        footprint: (4, 2) the tile's corners mapped into the original image (TL, TR, BR, BL).
        valid_fraction: share of the tile's area that the original image actually sees.
        plane_fraction: share of the tile's area that sees its plane (not what stands in front of
            it, not beyond its region); 1 for tiles of the raw image.
    """

    id: int
    view: int | None
    origin: np.ndarray
    size: tuple[int, int]
    H: np.ndarray
    footprint: np.ndarray
    valid_fraction: float
    plane_fraction: float = 1.0

    def __repr__(self) -> str:
        """``Tile(3, view 0, 320×320 at (640, 0))``."""
        where = "raw image" if self.view is None else f"view {self.view}"
        x, y = (int(v) for v in np.asarray(self.origin).reshape(-1)[:2])
        return f"Tile({self.id}, {where}, {self.size[0]}×{self.size[1]} at ({x}, {y}))"


class SkipReason(StrEnum):
    """Why the budget did not run a tile of the cover (see :mod:`hazviz.geometry.budget`)."""

    MAGNIFIED = "magnified"  # the warp stretched all of it more than tiles.max_magnification
    BLANK = "blank"          # its strongest structure stays below tiles.min_structure
    BUDGET = "budget"        # tiles.max_tiles was spent on tiles of higher expected yield
    PIXELS = "pixels"        # tiles.max_pixels was spent on tiles of higher expected yield

    @property
    def words(self) -> str:
        """How a summary line counts it: ``3 over-magnified``."""
        return {"magnified": "over-magnified", "blank": "blank", "budget": "over budget",
                "pixels": "over the pixel budget"}[self.value]


@dataclass(frozen=True, eq=False)
class SkippedTile:
    """A tile of the cover that the budget did not run.

    Attributes:
        view: index of its view.
        origin: (2,) top-left corner in virtual pixels.
        footprint: (4, 2) its corners in the original image (TL, TR, BR, BL).
        reason: why it did not run.
        value: what decided it: the least magnification in the tile (magnified), its strongest
            structure beyond the plane's texture (blank), or its expected yield (budget).
    """

    view: int
    origin: np.ndarray
    footprint: np.ndarray
    reason: SkipReason
    value: float


@dataclass(frozen=True, eq=False)
class TileSet:
    """The tiles of one frame.

    Attributes:
        tiles: the kept tiles, ordered by view, then row, then column.
        requested: tiles the cover asked for (with enough valid area) before the budget.
        capped: True when ``max_tiles`` cut the cover.
        size: (width, height) of every tile, also when there is none.
        skipped: the cover's tiles that did not run, with why (empty without a budget).
    """

    tiles: tuple[Tile, ...]
    requested: int
    capped: bool
    size: tuple[int, int] = (0, 0)
    skipped: tuple[SkippedTile, ...] = ()

    def skipped_by_reason(self) -> dict[SkipReason, int]:
        """How many tiles each reason skipped (reasons with none left out)."""
        counts = {r: 0 for r in SkipReason}
        for t in self.skipped:
            counts[t.reason] += 1
        return {r: n for r, n in counts.items() if n}

    def __len__(self) -> int:
        return len(self.tiles)

    def __repr__(self) -> str:
        """``TileSet(12 of 14 tiles, 320×320, 2 skipped)`` (no size for regions of many sizes)."""
        size = f", {self.size[0]}×{self.size[1]}" if self.size != (0, 0) else ""
        skipped = f", {len(self.skipped)} skipped" if self.skipped else ""
        return f"TileSet({len(self)} of {self.requested} tiles{size}{skipped})"


@dataclass(frozen=True, slots=True, eq=False)
class TileCandidate:
    """A tile of the cover before the cap decides on it.

    Attributes:
        view: index of its view; None for a tile of the raw image.
        origin: (2,) top-left corner in virtual pixels.
        seen: share of its area that the original image sees.
        on_plane: share of its area that sees its plane.
    """

    view: int | None
    origin: np.ndarray
    seen: float
    on_plane: float


@dataclass(frozen=True, eq=False)
class TileSamples:
    """The VALID_SAMPLES² sample points of each of T tiles, mapped into the original image.

    Attributes:
        u, v: (T, S) original pixel coordinates of each sample.
        seen: (T, S) the sample maps back in front of the camera and inside the image.
        on_plane: (T, S) it also falls on the view's plane support (``seen`` when that is unknown).
    """

    u: np.ndarray
    v: np.ndarray
    seen: np.ndarray
    on_plane: np.ndarray

    @property
    def seen_fraction(self) -> np.ndarray:
        """(T,) share of each tile that the original image sees."""
        return self.seen.mean(axis=1)

    @property
    def plane_fraction(self) -> np.ndarray:
        """(T,) share of each tile that sees the view's plane."""
        return self.on_plane.mean(axis=1)


@dataclass(frozen=True, eq=False)
class ViewCover:
    """One view's tile grid and what the camera sees of it.

    Attributes:
        xs, ys: (n_x,), (n_y,) tile origins along each axis, virtual px.
        origins: (T, 2) every grid tile's origin, row by row.
        samples: the grid tiles' samples.
        keep: (T,) bool, the tiles seen enough to be candidates.
        unchecked: tiles of an absurdly large grid that were never looked at.
    """

    xs: np.ndarray
    ys: np.ndarray
    origins: np.ndarray
    samples: TileSamples
    keep: np.ndarray
    unchecked: int = 0


def sample_tiles(view: VirtualView, origins: np.ndarray, size: int, image_size: tuple[int, int]) -> TileSamples:
    """The samples of tiles of side ``size`` at ``origins`` (T, 2) of ``view``, on a VALID_SAMPLES²
    grid per tile: a sample is seen when it maps back in front of the camera (w > 0, see
    :func:`~hazviz.geometry.viewpoint.virtual_view`) and inside the (W, H) ``image_size``."""
    g = (np.arange(VALID_SAMPLES) + 0.5) * size / VALID_SAMPLES - 0.5
    offsets = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    pts = (origins[:, None, :] + offsets[None]).reshape(-1, 2)
    G = np.linalg.inv(view.H)
    back_w = homogeneous_w(G, pts)
    u, v = apply_homography(G, pts).T
    w, h = image_size
    with np.errstate(invalid="ignore"):
        seen = (back_w > 0) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    on_plane = seen.copy()
    if view.support is not None:
        s = view.support_stride
        rows = np.clip(np.round(v[seen]).astype(np.int64) // s, 0, view.support.shape[0] - 1)
        cols = np.clip(np.round(u[seen]).astype(np.int64) // s, 0, view.support.shape[1] - 1)
        on_plane[seen] = view.support[rows, cols]
    T = len(origins)
    return TileSamples(u.reshape(T, -1), v.reshape(T, -1), seen.reshape(T, -1), on_plane.reshape(T, -1))


def build_tiles(candidates: list[TileCandidate], params: TileParams, view_H: ViewH, view_centre: ViewCentre,
                unchecked: int = 0) -> TileSet:
    """Apply the plain cap (:func:`plain_priority`) and make the Tile records; kept tiles stay
    in cover order. The plain cap serves the views that ask for the fewest tiles first, whole, so
    that a board keeps all its tiles next to a wall that asks for a hundred; it is what the paper's
    sliding window and the raw-image grid use. The budget replaces it when the image is known.
    """
    size = params.tile_size
    requested = len(candidates)
    capped = requested + unchecked > params.max_tiles
    if requested > params.max_tiles:
        keep = np.sort(plain_priority(candidates, size, view_centre)[:params.max_tiles])
        candidates = [candidates[i] for i in keep]
    corners = footprints(candidates, size, view_H)
    tiles = []
    for tid, c in enumerate(candidates):
        H = translation(-c.origin[0], -c.origin[1]) @ view_H(c.view)
        tiles.append(Tile(id=tid, view=c.view, origin=c.origin.astype(np.float64), size=(size, size), H=H,
                          footprint=corners[tid], valid_fraction=c.seen, plane_fraction=c.on_plane))
    return TileSet(tiles=tuple(tiles), requested=requested + unchecked, capped=capped, size=(size, size))


def _view_order(candidates: Sequence[TileCandidate]) -> np.ndarray:
    """(N,) int64: each candidate's view index, as a sort key (-1 for the raw image, a frame's only "view")."""
    return np.array([-1 if c.view is None else c.view for c in candidates], np.int64)


def plain_priority(candidates: list[TileCandidate], size: int, view_centre: ViewCentre) -> np.ndarray:
    """Candidate indices in the plain cap's order: the views that ask for the fewest tiles first,
    whole; within a view the tiles that see the most of the plane, then the most-seen, then those
    nearest the plane's centre."""
    n = len(candidates)
    if n == 0:
        return np.zeros(0, np.int64)
    view_ids = _view_order(candidates)
    seen = np.array([c.seen for c in candidates])
    on_plane = np.array([c.on_plane for c in candidates])
    origins = np.array([c.origin for c in candidates])
    centres = np.array([view_centre(c.view) for c in candidates]).reshape(-1, 2)
    centre_dist = np.linalg.norm(origins + size / 2 - centres, axis=1)
    within = np.lexsort((centre_dist, -seen, -on_plane, view_ids))  # by view, most on the plane, seen, central
    rank = np.empty(n, np.int64)
    first_of_view = np.searchsorted(view_ids[within], view_ids[within])
    rank[within] = np.arange(n) - first_of_view
    asked = np.unique(view_ids, return_counts=True)
    view_asked = dict(zip(asked[0].tolist(), asked[1].tolist()))
    per_view = np.array([view_asked[v] for v in view_ids.tolist()])
    return np.lexsort((rank, view_ids, per_view))


def footprints(candidates: Sequence[TileCandidate], size: int, view_H: ViewH) -> np.ndarray:
    """(T, 4, 2) the candidates' corners in the original image; each view's inverse maps all its
    tiles' corners in one go."""
    corners = image_rectangle((size, size))
    out = np.zeros((len(candidates), 4, 2))
    by_view: dict[int | None, list[int]] = {}
    for i, c in enumerate(candidates):
        by_view.setdefault(c.view, []).append(i)
    for view, mine in by_view.items():
        virtual = np.array([candidates[i].origin for i in mine])[:, None, :] + corners[None]
        out[mine] = apply_homography(np.linalg.inv(view_H(view)), virtual.reshape(-1, 2)).reshape(-1, 4, 2)
    return out
