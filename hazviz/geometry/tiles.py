"""Sliding tiles over a virtual view, and their warps out of the original image."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hazviz.geometry.viewpoint import VirtualView
from hazviz.params import TileParams


@dataclass(frozen=True, eq=False)
class Tile:
    """One detector-input tile of a virtual view.

    Attributes:
        id: index in ``TileSet.tiles``.
        view: index of its view in ``FrameResult.views``.
        origin: (2,) top-left corner in virtual pixels.
        size: (width, height) in pixels.
        H: (3, 3) original pixel -> tile pixel, ``T(-origin) @ view.H``.
        footprint: (4, 2) the tile's corners mapped into the original image (TL, TR, BR, BL).
        valid_fraction: share of the tile's area that the original image actually sees.
    """

    id: int
    view: int
    origin: np.ndarray
    size: tuple[int, int]
    H: np.ndarray
    footprint: np.ndarray
    valid_fraction: float


@dataclass(frozen=True, eq=False)
class TileSet:
    tiles: tuple[Tile, ...]
    requested: int  # tiles the cover asked for before the cap
    capped: bool    # True when max_tiles cut the cover

    def __len__(self) -> int:
        return len(self.tiles)


def make_tiles(views: tuple[VirtualView, ...], image_size: tuple[int, int], params: TileParams) -> TileSet:
    raise NotImplementedError  # implemented in the foundation issue


def warp_tiles(rgb: np.ndarray, tiles: TileSet) -> np.ndarray:
    """Warp every tile out of ``rgb`` (H, W, 3) -> (T, h, w, 3) uint8."""
    raise NotImplementedError  # implemented in the foundation issue
