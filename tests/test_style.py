"""The visual language: outcome colours reserved, one colour per plane, labels short."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hazviz.data.frame import CLASS_NAMES
from hazviz.geometry.plane_budget import PlaneRejection, PlaneYield
from hazviz.geometry.planes import NoPlane, NoPlaneCause, Plane, PlaneSet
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


def _plane(rejected, horizontal=False, expected_yield=None):
    return Plane(normal=np.array([0.0, 0.0, 1.0]), offset=-1.5, centroid=np.array([0.0, 0.0, 1.5]),
                 inliers=np.arange(10), polygon=np.zeros((0, 3)), rejected=rejected, horizontal=horizontal,
                 expected_yield=expected_yield)


def test_a_plane_is_labelled_kept_or_why_not_and_grey_whenever_not_kept():
    measured = PlaneYield(structure=5.0, structured_px2=4200.0, sign_px=51.0, valid_fraction=0.98, distance=2.3,
                          prior=1.0, score=812.4)
    unmeasured = dataclasses.replace(measured, structure=None)
    assert style.plane_label(_plane(None, expected_yield=measured), 3) == "plane 3 kept: yield 812"
    assert style.plane_verdict(_plane(None, expected_yield=unmeasured)) == "kept: within the budget"
    assert style.plane_verdict(_plane(None)) == "kept"
    words = {PlaneRejection.GROUND: "not kept: ground", PlaneRejection.BLANK: "not kept: blank",
             PlaneRejection.BUDGET: "not kept: over budget"}
    assert set(words) == set(PlaneRejection)  # every reason has its words
    for rejection, verdict in words.items():
        plane = _plane(rejection, horizontal=rejection is not PlaneRejection.BUDGET, expected_yield=measured)
        assert style.plane_verdict(plane) == verdict
        assert style.cloud_plane_color(plane, 3) == style.REJECTED  # grey for any reason
    assert style.cloud_plane_color(_plane(None), 3) == style.plane_color(3) != style.REJECTED


def test_the_selection_markdown_lists_every_candidate_or_why_there_is_none():
    kept, blank = _plane(None), _plane(PlaneRejection.BLANK, horizontal=True)
    planes = PlaneSet((blank, kept), np.zeros(0, np.int32))
    assert style.selection_markdown(planes) == "".join(f"- {line}\n" for line in planes.selection())
    assert "not kept (blank)" in style.selection_markdown(planes).splitlines()[0]
    none = PlaneSet((), np.zeros(0, np.int32), NoPlane(NoPlaneCause.NO_DEPTH, "no valid depth in range"))
    assert style.selection_markdown(none) == "- no plane: no valid depth in range\n"


def test_every_label_colour_reads_on_its_dark_chip_whatever_the_board():
    # labels sit on LABEL_BACKGROUND chips: their contrast does not depend on a white or pink board
    for color in (*style.OUTCOME_COLORS, style.DETECTION, style.TEXT):
        assert style.contrast_ratio(color, style.LABEL_BACKGROUND) >= 4.5, color
    assert style.contrast_ratio(style.MISSED, (255, 255, 255)) < 1.5  # why yellow needs the chip


def test_methods_have_one_colour_each_in_every_plot_and_no_plane_comes_near_ours():
    from hazviz.eval.modes import mode

    assert mode("baseline").colour == style.hex_color(style.BASELINE)
    assert mode("rectified").colour == style.hex_color(style.OURS)
    ours = style.hue_of(style.OURS)
    for k in range(16):
        color = style.plane_color(k)
        assert not style.is_outcome_hue(color)
        assert min(abs(style.hue_of(color) - ours), 360 - abs(style.hue_of(color) - ours)) > 10, k


def test_the_panel_says_changes_in_words_and_counts_since_the_last_revision():
    from types import SimpleNamespace

    import numpy as np

    from hazviz.params import spec_for
    from hazviz.viz.app.controls import control_label, human_change
    from hazviz.viz.outcomes import change_line

    assert human_change(spec_for("tiles.overlap"), 0.0) == "overlap 0"
    assert "sor" not in control_label(spec_for("planes.sor_neighbors"))

    def outcomes(hits, fps):
        match = SimpleNamespace(tp=np.array([True] * hits + [False] * fps))
        ours = SimpleNamespace(ran=True, hits=hits, false_positives=fps, match=match)
        return SimpleNamespace(has_gt=True, ours=ours)

    assert change_line(outcomes(11, 2), outcomes(12, 1)) == "since last revision: +1 hit, −1 FP"
    assert change_line(outcomes(12, 1), outcomes(12, 1)) == "since last revision: no change"
