"""The visual language: outcome colours reserved, one colour per plane, labels short."""

from __future__ import annotations

import pytest

from hazviz.data.frame import CLASS_NAMES
from hazviz.params import spec_for
from hazviz.viz import style


def test_outcome_colours_are_three_distinct_outcome_hues():
    assert len(set(style.OUTCOME_COLORS)) == 3
    assert all(style.is_outcome_hue(c) for c in style.OUTCOME_COLORS)


def test_planes_series_and_neutrals_never_look_like_an_outcome():
    planes = [style.plane_color(k) for k in range(2 * int(spec_for("planes.max_planes").max))]
    series = [style.series_color(i) for i in range(16)]
    neutral = [style.UNASSIGNED, style.REJECTED, style.CAMERA, style.GROUND_TRUTH, style.DETECTION,
               style.OURS, style.BASELINE]
    for color in planes + series + neutral:
        assert not style.is_outcome_hue(color), color
        assert color not in style.OUTCOME_COLORS
    max_planes = int(spec_for("planes.max_planes").max)
    assert len(set(planes[:max_planes])) == max_planes  # every plane of one frame has its own colour


def test_short_class_labels_fit_on_one_line():
    for name in CLASS_NAMES.values():
        assert len(style.short_class(name)) <= 12, name
    names = dict(CLASS_NAMES)
    cid = next(c for c, n in names.items() if n == "spontaneously-combustible")
    assert style.detection_label(names, cid, 0.754) == "spont. comb. .75"
    assert style.missed_label(names, cid, "no plane") == "spont. comb. missed: no plane"


def test_labels_show_errors_by_default_and_everything_on_demand():
    assert style.show_label(True, style.LABELS_ERRORS) and not style.show_label(False, style.LABELS_ERRORS)
    assert style.show_label(False, style.LABELS_ALL) and not style.show_label(True, style.LABELS_NONE)
    with pytest.raises(ValueError, match="labels"):
        style.show_label(True, "some")
