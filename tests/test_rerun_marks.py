"""The images a recording draws over the camera's: the no-depth mask, the label overlay's crop,
and the label chips, each against a plain definition of what it must hold."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hazviz.viz import style
from hazviz.viz.canvas_draw import CHIP_ALPHA, draw_badge, draw_text, text_size
from hazviz.viz.recording.frame_entities import no_depth_mask
from hazviz.viz.recording.image_marks import drawn_region, png


@pytest.mark.parametrize("shape", [(360, 640), (7, 5), (1, 1), (2, 3)])
def test_the_no_depth_mask_is_black_over_every_2x2_block_that_holds_a_hole(shape):
    rng = np.random.default_rng(3)
    invalid = rng.random(shape) < 0.05
    mask = no_depth_mask(invalid)
    h, w = shape
    assert mask.shape == ((h + 1) // 2, (w + 1) // 2, 4) and mask.dtype == np.uint8
    for (i, j), alpha in np.ndenumerate(mask[..., 3]):
        hole = invalid[2 * i:2 * i + 2, 2 * j:2 * j + 2].any()
        assert alpha == (255 if hole else 0), (i, j)
    assert not mask[..., :3].any()  # black where opaque


def test_a_mask_without_holes_is_transparent_and_its_png_decodes_to_it():
    mask = no_depth_mask(np.zeros((9, 12), bool))
    assert not mask.any()
    mask[1:3, 2:5, 3] = 255
    blob = png(mask, 30.0).blob.as_arrow_array().to_pylist()[0]
    back = cv2.imdecode(np.frombuffer(bytes(blob), np.uint8), cv2.IMREAD_UNCHANGED)
    assert (cv2.cvtColor(back, cv2.COLOR_BGRA2RGBA) == mask).all()  # lossless


def test_an_overlay_is_cut_to_the_rectangles_drawn_on_it():
    overlay = np.zeros((200, 300, 4), np.uint8)
    badge = draw_badge(overlay, "ours 3 / 4 · 1 FP", np.array([0.0, 0.0, 300.0, 200.0]), style.OURS)
    label = draw_text(overlay, "missed: blank", (250, 180), style.MISSED, 14)  # cut off at the corner
    rects = [badge, label, (400, 10, 420, 30)]  # a label placed past the edge is not drawn
    assert drawn_region(overlay, rects) == drawn_region(overlay)
    x0, y0, x1, y1 = drawn_region(overlay, rects)
    assert (x0, y0) == badge[:2] and (x1, y1) == (300, 200)
    assert drawn_region(np.zeros((5, 5, 4), np.uint8), []) == (0, 0, 1, 1)  # nothing drawn: one pixel


def test_a_label_chip_looks_the_same_on_any_background_and_at_any_place():
    text, px = "poison 0.93", 14
    w, h = text_size(text, px)
    a = np.zeros((60, 200, 4), np.uint8)
    b = np.random.default_rng(0).integers(0, 255, (60, 200, 4), dtype=np.uint8)
    ra, rb = draw_text(a, text, (3, 5), style.TEXT, px), draw_text(b, text, (40, 20), np.array(style.TEXT), px)
    assert ra == (3, 5, 3 + w, 5 + h) and rb == (40, 20, 40 + w, 20 + h)
    chip = a[5:5 + h, 3:3 + w]
    assert (chip == b[20:20 + h, 40:40 + w]).all()
    assert (chip[..., 3] >= CHIP_ALPHA).all() and (chip[..., :3] != style.LABEL_BACKGROUND).any(axis=-1).any()
    assert not a[:5].any() and not a[:, :3].any()  # nothing outside the chip
    # a chip past the edge is cut, not moved; what the image holds is its own copy
    c = np.zeros((30, 30, 3), np.uint8)
    assert draw_text(c, text, (-10, -3), style.TEXT, px) == (0, 0, min(30, w - 10), min(30, h - 3))
    drawn = c.copy()
    c[...] = 7
    d = np.zeros((30, 30, 3), np.uint8)
    draw_text(d, text, (-10, -3), style.TEXT, px)
    assert (d == drawn).all()
