"""The paper protocol's frame 0 (seed 0) as the generator renders it, and the coarse fingerprint of
its RGB image that the tests compare against ``tests/data/paper_frame0_cells.npz``.

The RGB image goes through OpenCV's resize, warp and blur, whose SIMD paths (SSE, AVX2, AVX-512)
round differently: the same code gives a few pixels one grey level apart on another CPU, so an
exact hash of it would tell CPUs apart rather than protocol changes. The mean and the standard
deviation of each 40 x 40 cell move by far less than a grey level under such rounding (AVX2 vs
SSE here: 0.001), and by more under a change of exposure of 2 % (1.6) or a shift of the board by
half a millimetre (1.9). Depth and ground truth are numpy arithmetic rounded to integers, the same
whichever SIMD path numpy, OpenBLAS or OpenCV takes, and keep exact hashes.

Write the reference again, only after a deliberate change to the paper protocol (from the
repository root):

    PYTHONPATH=.:tests python tests/paper_frame.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).parent / "data" / "paper_frame0_cells.npz"
CELL = 40  # px; divides 1280 x 720


def render_paper_frame0():
    """(rgb (H, W, 3) uint8, depth (H, W) uint16, annotations, jpeg quality) of the paper protocol's frame 0."""
    from hazviz.synth.protocols import frame_specs
    from hazviz.synth.writer import render_frame

    rgb, depth, anns, quality, _, _ = render_frame(frame_specs("paper", 360, 0)[0])
    return rgb, depth, anns, quality


def cell_statistics(rgb: np.ndarray, cell: int = CELL) -> np.ndarray:
    """(H, W, 3) uint8 image -> (2, H // cell, W // cell, 3) float32: each cell's mean and standard
    deviation per channel, in grey levels. H and W must be multiples of ``cell``."""
    h, w, c = rgb.shape
    if h % cell or w % cell:
        raise ValueError(f"image {w}x{h} is not a whole number of {cell} px cells")
    blocks = rgb.astype(np.float64).reshape(h // cell, cell, w // cell, cell, c)
    return np.stack([blocks.mean(axis=(1, 3)), blocks.std(axis=(1, 3))]).astype(np.float32)


if __name__ == "__main__":
    stats = cell_statistics(render_paper_frame0()[0])
    np.savez_compressed(REFERENCE, cells=stats)
    print(f"wrote {REFERENCE} ({REFERENCE.stat().st_size} bytes, {stats.shape})")
