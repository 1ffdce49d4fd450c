"""The 13 DOT placards, rasterized from the ``ghs-hazard-pictogram`` SVGs with ``resvg-py``.

Two fixes make the package's SVGs render correctly:

* a root ``width="579pt"`` makes resvg raise "SVG has an invalid size", so the ``pt`` unit is
  stripped (five GHS pictograms have it; none of the 13 placards does);
* the class digits of ``class3.svg`` and ``division43.svg`` are ``<text>`` in Arial, which is not
  installed: resvg would fall back to a serif face (or drop the digit with system fonts off), so the
  family is mapped to Liberation Sans from Debian's ``fonts-liberation``.

Every placard SVG is a square canvas whose diamond touches the middle of each edge, so the canvas
side is the tip-to-tip size (0.15 m).
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import cv2
import ghs_hazard_pictogram
import numpy as np
import resvg_py

from hazviz.data.frame import CATEGORIES

PICTOGRAM_DIR = Path(ghs_hazard_pictogram.__file__).resolve().parent / "pictograms"
SANS_FAMILY = "Liberation Sans"
FONT_DIRS = ("/usr/share/fonts/truetype/liberation", "/usr/share/fonts/truetype/liberation2")
MASTER_PX = 1024  # rasterized once per process, then area-resampled to each frame's texel size

_PT_SIZE = re.compile(r'(<svg\b[^>]*?\s(?:width|height)="[0-9.]+)pt"', re.S)
_ARIAL = re.compile(r"""font-family\s*[:=]\s*["']?Arial["']?""")


def fix_svg(svg: str) -> str:
    """Return ``svg`` with root ``pt`` sizes made unitless and Arial mapped to Liberation Sans."""
    previous = None
    while previous != svg:  # width and height overlap in one match, so repeat until stable
        previous, svg = svg, _PT_SIZE.sub(r'\1"', svg)
    return _ARIAL.sub(f"font-family:'{SANS_FAMILY}',Arial", svg)


def svg_path(category_id: int) -> Path:
    """The artwork file of a category id of the format table."""
    if category_id not in CATEGORIES:
        raise ValueError(f"unknown hazmat category id {category_id} (expected 1..13)")
    return PICTOGRAM_DIR / CATEGORIES[category_id][1]


def rasterize_svg(svg: str, size: int) -> np.ndarray:
    """Rasterize SVG text to a (size, size, 4) uint8 RGBA array (straight alpha).

    A canvas that is a pixel or two off square is resized to exactly square.
    """
    font_dirs = [d for d in FONT_DIRS if Path(d).is_dir()]
    png = resvg_py.svg_to_bytes(svg_string=svg, width=size, font_dirs=font_dirs)
    rgba = cv2.imdecode(np.frombuffer(bytes(png), np.uint8), cv2.IMREAD_UNCHANGED)
    if rgba is None or rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError("resvg did not return an RGBA PNG")
    rgba = cv2.cvtColor(rgba, cv2.COLOR_BGRA2RGBA)
    if rgba.shape[:2] != (size, size):
        rgba = cv2.resize(rgba, (size, size), interpolation=cv2.INTER_AREA)
    return rgba


def placard_rgba(category_id: int, size: int = MASTER_PX, with_text: bool = True) -> np.ndarray:
    """(size, size, 4) uint8 RGBA of one placard (read-only, cached per process); ``with_text=False``
    removes its ``<text>`` digits (the tests use it to prove that the digits render)."""
    return _placard_rgba(int(category_id), int(size), bool(with_text))


@functools.lru_cache(maxsize=64)
def _placard_rgba(category_id: int, size: int, with_text: bool) -> np.ndarray:
    svg = fix_svg(svg_path(category_id).read_text(encoding="utf-8"))
    if not with_text:
        svg = re.sub(r"<text\b.*?</text>", "", svg, flags=re.S)
    out = rasterize_svg(svg, size)
    out.setflags(write=False)
    return out


def placard_level(category_id: int, min_size: int, with_text: bool = True) -> np.ndarray:
    """The smallest cached mip level (1024, 512, 256 or 128 px) of a placard that is at least
    ``min_size`` px, or the master; resampling from it is cheaper and still alias-free."""
    size = MASTER_PX
    while size // 2 >= max(min_size, 128):
        size //= 2
    return _placard_level(int(category_id), size, bool(with_text))


@functools.lru_cache(maxsize=256)
def _placard_level(category_id: int, size: int, with_text: bool) -> np.ndarray:
    master = placard_rgba(category_id, MASTER_PX, with_text)
    if size == MASTER_PX:
        return master
    out = cv2.resize(master, (size, size), interpolation=cv2.INTER_AREA)
    out.setflags(write=False)
    return out


def printed_look(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Make screen artwork look laser-printed on matte paper.

    Args:
        rgb: (..., 3) float32 sRGB in [0, 1].
    Returns:
        (..., 3) float32: desaturated, with paper white below 1 and ink black above 0.
    """
    saturation = rng.uniform(0.78, 0.92)
    grey = rgb.mean(axis=-1, keepdims=True)
    rgb = grey + saturation * (rgb - grey)
    paper = np.array([0.93, 0.925, 0.90], np.float32) * rng.uniform(0.97, 1.0)
    ink = rng.uniform(0.07, 0.12)
    return (ink + (paper - ink) * rgb).astype(np.float32)
