"""The recording explains: its layouts, colours and labels, read back with rerun's RrdReader.

Records two frames of the bundled sample (a 0° and a -60° board, shipped model) the way
``hazviz run`` does, in both layouts.
"""

from __future__ import annotations

import inspect
from collections import defaultdict

import numpy as np
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from hazviz.data.frame import CLASS_NAMES
from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.detect.loading import load_detector_for
from hazviz.params import Params
from hazviz.pipeline import Pipeline
from hazviz.viz.recording import paths as E
from hazviz.viz.recording.talk import TALK_STEPS
from hazviz.viz import style
from hazviz.viz.outcomes import judge
from hazviz.viz.recording.stream import open_recording
from hazviz.viz.recording.run import record

FRAMES = (4, 10)
OUTCOME_ENTITIES = {p for e in (E.DETECTIONS, E.MISSED, E.BASELINE, E.BASELINE_MISSED)
                    for p in (e, E.label_path(e), E.false_positive_path(e))}


def _record(path, layout):
    ds = Dataset(SAMPLE_DIR)
    # below the display default, and the detector alone (the crop classifier rejects its false
    # positives here), so the two frames hold hits, false positives and misses alike
    pipeline = Pipeline(Params().update({"detector.confidence": 0.3, "detector.classifier": ""}), detector=load_detector_for)
    recording = open_recording(f"test-views-{layout}", save=path, layout=layout)
    record(recording.rec, ds, FRAMES, pipeline, progress=False, layout=layout)
    recording.close()
    return [pipeline.run(ds[i]) for i in FRAMES]  # served from the cache: the results just logged


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("views")
    results = _record(tmp / "default.rrd", "default")
    _record(tmp / "talk.rrd", "talk")
    return tmp / "default.rrd", tmp / "talk.rrd", results



def at(rows, path, frame, column):
    values = [row[column] for f, row in rows.get(path, []) if f == frame and column in row]
    return values[-1] if values else None


def blueprints(path):
    """Per blueprint store in the file: entity -> {column: first value}."""
    reader = RrdReader(path)
    out = []
    for store in reader.blueprints():
        entities: dict[str, dict] = defaultdict(dict)
        for chunk in reader.stream(store=store):
            rb = chunk.to_record_batch()
            for n in rb.schema.names:
                if ":" in n and rb.num_rows:
                    entities[chunk.entity_path][n] = rb.column(n)[rb.num_rows - 1].as_py()
        out.append(entities)
    return out


def views_of(bp):
    """view id -> (class, name, origin, contents)."""
    views = {}
    for path, cols in bp.items():
        if path.startswith("/view/") and path.count("/") == 2:
            contents = bp.get(f"{path}/ViewContents", {}).get("ViewContents:query") or []
            views[path[1:]] = (cols["ViewBlueprint:class_identifier"][0], cols["ViewBlueprint:display_name"][0],
                               cols["ViewBlueprint:space_origin"][0], contents)
    return views


def test_the_layouts_hold_the_depth_view_and_the_before_after_pair_and_start_paused(sample):
    default, talk, results = sample
    for path in (default, talk):
        stores = blueprints(path)
        assert len(stores) == 2  # the layout at the start, and the one fitted to the run at its end
        for bp in stores:
            if "play_state" in inspect.signature(rrb.TimePanel).parameters:  # rerun 0.46's viewer keeps it
                assert bp["/time_panel"]["TimePanelBlueprint:play_state"] == [1]  # PlayState.Paused
            assert bp["/time_panel"]["TimePanelBlueprint:timeline"] == [E.FRAME_TIMELINE]
            views = views_of(bp)
            depth = [v for v in views.values() if v[2] == E.DEPTH_CAMERA and f"+ {E.DEPTH}" in v[3]]
            assert depth and " m" in depth[0][1]  # named with its metric range
            before = [k for k, v in views.items() if v[2] == E.IMAGE and f"+ {E.BASELINE}/**" in v[3]]
            after = [k for k, v in views.items() if v[2] == E.IMAGE and f"+ {E.DETECTIONS}/**" in v[3]]
            assert len(before) == 1 and len(after) == 1
            assert f"+ {E.DETECTIONS}/**" not in views[before[0]][3] and f"+ {E.BASELINE}/**" not in views[after[0]][3]
            # side by side in one container, under the caption
            pair = [c for p, c in bp.items() if p.startswith("/container/")
                    and c.get("ContainerBlueprint:contents") == [before[0], after[0]]]
            assert len(pair) == 1 and pair[0]["ContainerBlueprint:container_kind"] == [2]  # horizontal
            # the default layout shows the caption above the pair; the talk's step text carries it
            assert any(v[2] == E.CAPTION for v in views.values()) == (path == default)
            # precision/recall: y fixed to [0, 1] with room for points on the edges
            pr = [k for k, v in views.items() if f"+ {E.METRICS}/ours/**" in v[3]]
            if path == default:
                axis = bp[f"/{pr[0]}/ScalarAxis"]
                lo, hi = axis["ScalarAxis:range"][0]
                assert lo < 0 < 1 < hi <= 1.1 and axis["ScalarAxis:zoom_lock"]
    # the talk: one tab per step of the method, the first one open
    bp = blueprints(talk)[-1]
    tabs = [c for p, c in bp.items() if p.startswith("/container/") and c.get("ContainerBlueprint:container_kind") == [1]]
    assert len(tabs) == 1 and len(tabs[0]["ContainerBlueprint:contents"]) == len(TALK_STEPS)
    assert tabs[0]["ContainerBlueprint:active_tab"] == tabs[0]["ContainerBlueprint:contents"][:1]


def test_the_run_layout_shows_as_many_views_as_frames_used_and_frames_the_scene(sample):
    default, _, results = sample
    fitted = [bp for bp in blueprints(default)
              if any(p.endswith("/EyeControls3D") and not np.allclose(c["EyeControls3D:position"][0], (1.3, -0.9, -0.9))
                     for p, c in bp.items())]
    assert len(fitted) == 1  # the layout sent at the end of the run
    bp = fitted[0]
    slots = max(len(r.views) for r in results)
    rectified = [v for v in views_of(bp).values() if v[2].startswith(E.VIRTUAL)]
    crops = [v for v in views_of(bp).values() if v[2].startswith(E.CROPS)]
    assert len(rectified) == len(crops) == slots  # no empty view slot
    eye = next(c for p, c in bp.items() if p.endswith("/EyeControls3D"))
    position = np.array(eye["EyeControls3D:position"][0])
    axis = np.array(eye["EyeControls3D:look_target"][0]) - position
    # every plane centroid, the camera and every virtual camera lie well inside a 60° view
    points = [np.zeros(3)] + [r.planes.planes[v.plane].centroid for r in results for v in r.views] \
        + [v.center for r in results for v in r.views]
    for p in points:
        ray = np.asarray(p) - position
        angle = np.degrees(np.arccos(ray @ axis / np.linalg.norm(ray) / np.linalg.norm(axis)))
        assert angle < 30, (p, angle)


def colour_uses(rows):
    """colour (RGBA int) -> entities that log it."""
    uses = defaultdict(set)
    for entity, entries in rows.items():
        for _, row in entries:
            for column, value in row.items():
                if column.endswith(":colors") or column.endswith(":color"):
                    for c in value or []:
                        uses[c].add(entity)
    return uses


def test_hit_false_positive_and_missed_colours_are_used_by_nothing_else(sample, read_recording, rgba):
    default, talk, results = sample
    rows, _ = read_recording(default)
    uses = colour_uses(rows)
    reserved = {rgba(c) for c in style.OUTCOME_COLORS}
    for color in reserved:
        assert uses[color], f"{color:08x} unused: the sample shows hits, FPs and misses"
        assert uses[color] <= OUTCOME_ENTITIES, (f"{color:08x}", uses[color] - OUTCOME_ENTITIES)
    # and nothing near them either: every other colour logged is a plane, series or neutral colour
    for color, entities in uses.items():
        if color in reserved:
            continue
        rgb = tuple(color.to_bytes(4, "big")[:3])
        assert not style.is_outcome_hue(rgb), (rgb, entities)
    ctx = rows["/"][0][1]["AnnotationContext:context"][0]
    assert not reserved & {c["class_description"]["info"]["color"] for c in ctx}


def test_a_views_tiles_border_camera_and_footprints_carry_its_planes_colour(sample, read_recording, rgba):
    default, _, results = sample
    rows, _ = read_recording(default)
    for r in results:
        i, outcomes = r.frame.index, judge(r)
        for slot, j in enumerate(outcomes.view_order):
            color = rgba(style.plane_color(r.views[j].plane))
            image = f"{E.view_path(slot)}/image"
            assert at(rows, f"{image}/tiles", i, "LineStrips2D:colors") == [color]
            assert at(rows, f"{image}/border", i, "LineStrips2D:colors") == [color]
            assert at(rows, f"{E.crop_path(slot)}/border", i, "LineStrips2D:colors") == [color]
            assert at(rows, image, i, "Pinhole:color") == [color]
            plane = r.views[j].plane
            assert at(rows, f"{E.plane_path(plane)}/polygon", i, "LineStrips3D:colors") == [color]
        footprints = at(rows, E.TILE_FOOTPRINTS, i, "LineStrips2D:colors")
        assert footprints == [rgba(style.plane_color(r.views[t.view].plane)) for t in r.tiles.tiles]
        assert len(set(footprints)) == len({t.view for t in r.tiles.tiles})


def test_default_labels_only_on_misses_and_false_positives(sample, read_recording):
    default, _, results = sample
    rows, _ = read_recording(default)
    shown = set()
    for entity, entries in rows.items():
        for frame, row in entries:
            labels = [t for c in row if c.endswith(":labels") for t in (row[c] or []) if t]
            show = next((row[c] for c in row if c.endswith(":show_labels")), [True])
            if labels and show and show[0]:
                shown.add(entity)
            # rerun prints the annotation context's class name on anything with class ids unless told not to
            if any(c.endswith(":class_ids") and row[c] for c in row):
                assert show == [False], (entity, "class ids without show_labels=False")
    # rerun's own labels only name things in 3D and the talk's tile pair: outcome labels are on the overlay
    assert shown <= {E.SCENE_LABELS, *(f"{E.view_path(k)}/image/tile_pair" for k in range(4))}, shown
    names = dict(CLASS_NAMES)
    for r in results:
        i, outcomes = r.frame.index, judge(r)
        for entity, judged, quads, causes in ((E.DETECTIONS, outcomes.ours, True, outcomes.causes),
                                              (E.BASELINE, outcomes.baseline, False, None)):
            texts = at(rows, E.label_path(entity), i, "Points2D:labels") or []
            fps = [k for k, tp in enumerate(judged.match.tp) if not tp]
            on_signs = {int(judged.classified.gt_of[k]) for k in fps if judged.classified.gt_of[k] >= 0}
            alone = [k for k in fps if judged.classified.gt_of[k] < 0]
            assert len(texts) == len(on_signs) + len(alone), entity  # one label per sign, none on hits
            hit_signs = {int(g) for g, tp in zip(judged.match.gt_of, judged.match.tp) if tp}
            both = on_signs & hit_signs
            # a sign with a hit and a false positive: one label names both
            assert sum(" hit · FP " in t for t in texts) == len(both), texts
            assert all(len(t) <= 60 for t in texts)
        missed = at(rows, E.label_path(E.MISSED), i, "Points2D:labels") or []
        assert len(missed) == int(outcomes.ours.missed.sum())
        assert all(" missed: " in t for t in missed)  # "poison missed: detector"
        assert not at(rows, E.label_path(E.BASELINE_MISSED), i, "Points2D:labels")
    assert any(outcomes.baseline.missed.any() for outcomes in map(judge, results))


def test_false_positives_are_drawn_over_hits_and_misses_over_both(sample, read_recording):
    default, _, results = sample
    rows, _ = read_recording(default)

    def order(path, archetype="LineStrips2D"):
        values = {tuple(row[f"{archetype}:draw_order"]) for _, row in rows[path] if f"{archetype}:draw_order" in row}
        assert len(values) == 1, (path, values)
        return values.pop()[0]

    for hits, missed in ((E.DETECTIONS, E.MISSED), (E.BASELINE, E.BASELINE_MISSED)):
        assert order(hits) < order(E.false_positive_path(hits)) < order(missed) \
            < order(E.overlay_path(hits), "EncodedImage")
    # the sample's frames have false positives lying on a sign we also hit: theirs are drawn outside the hit
    r = results[0]
    o = judge(r)
    fps = at(rows, E.false_positive_path(E.DETECTIONS), r.frame.index, "LineStrips2D:strips") or []
    assert len(fps) == o.ours.false_positives


def _anchors(rows, frame, paths):
    points = [p for path in paths for p in (at(rows, E.label_path(path), frame, "Points2D:positions") or [])]
    return np.array(points, np.float64).reshape(-1, 2)


def test_no_two_labels_of_a_frame_lie_closer_than_their_text_height(sample, read_recording):
    from hazviz.viz.canvas import pair_region
    from hazviz.viz.canvas_draw import label_px, text_size
    from hazviz.viz.recording.image_marks import LABEL_FRACTION

    default, _, results = sample
    rows, _ = read_recording(default)
    labelled = 0
    for r in results:
        region = pair_region(r)
        height = text_size("Hg", label_px(region[3] - region[1], LABEL_FRACTION, 10))[1]
        for paths in ((E.DETECTIONS, E.MISSED), (E.BASELINE, E.BASELINE_MISSED)):
            p = _anchors(rows, r.frame.index, paths)
            labelled += len(p)
            for a in range(len(p)):
                for b in range(a + 1, len(p)):
                    assert np.abs(p[a] - p[b]).max() >= height, (r.frame.index, p[a], p[b])
    assert labelled >= 3  # the check ran on real labels


def test_each_image_carries_its_methods_count_badge(sample, read_recording):
    import cv2

    from hazviz.viz.canvas import pair_region

    default, _, results = sample
    rows, _ = read_recording(default)
    for r in results:
        region = pair_region(r)
        for path, color in ((E.DETECTIONS, style.OURS), (E.BASELINE, style.BASELINE)):
            blob = at(rows, E.overlay_path(path), r.frame.index, "EncodedImage:blob")
            png = np.frombuffer(bytes(blob[0]), np.uint8)
            rgba = cv2.cvtColor(cv2.imdecode(png, cv2.IMREAD_UNCHANGED), cv2.COLOR_BGRA2RGBA)
            stripe = np.all(rgba[..., :3] == np.array(color, np.uint8), axis=-1) & (rgba[..., 3] > 200)
            rows_on = np.flatnonzero(stripe.any(1))
            # the badge's chip, at least 4 % of the shown image's height (a room's back row reads it)
            assert len(rows_on) and rows_on.max() - rows_on.min() + 1 >= 0.04 * (region[3] - region[1])


def test_the_caption_reads_baseline_against_ours(sample, read_recording):
    default, _, results = sample
    rows, _ = read_recording(default)
    for r in results:
        text = at(rows, E.CAPTION, r.frame.index, "TextDocument:text")[0]
        n = len(r.frame.gt_boxes)
        o = judge(r)
        assert f"baseline {o.baseline.hits}/{n}" in text and f"ours {o.ours.hits}/{n}" in text
        assert f"{float(r.frame.meta['angle_deg']):g}°" in text


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """The sample's 18 frames recorded without a detector: the planes, views and depth only."""
    path = tmp_path_factory.mktemp("sequence") / "sequence.rrd"
    ds = Dataset(SAMPLE_DIR)
    pipeline = Pipeline(Params(), detector=None)
    recording = open_recording("test-views-sequence", save=path, layout="default")
    record(recording.rec, ds, range(len(ds)), pipeline, progress=False, layout="default")
    recording.close()
    return path, [pipeline.run(ds[i]) for i in range(len(ds))]


def test_the_board_keeps_its_colour_over_the_samples_18_frames(sequence, read_recording):
    path, results = sequence
    rows, _ = read_recording(path)
    assert len(results) == 18
    boards = set()
    for r in results:
        if not r.views:
            continue
        i, outcomes = r.frame.index, judge(r)
        board = r.views[outcomes.view_order[0]].plane
        # the board's outline, its view's border and its virtual camera share one colour, every frame
        polygon = at(rows, f"{E.plane_path(board)}/polygon", i, "LineStrips3D:colors")
        border = at(rows, f"{E.view_path(0)}/image/border", i, "LineStrips2D:colors")
        assert polygon == border, i
        boards.add(polygon[0])
    assert len(boards) == 1, [f"{c:08x}" for c in boards]


def test_plane_identity_follows_a_plane_by_normal_and_offset():
    from hazviz.viz.plane_identity import match_planes

    n = np.array([0.0, 0.0, 1.0])
    tilted = np.array([np.sin(0.2), 0.0, np.cos(0.2)])  # 11°
    known = {0: (n, -2.0), 3: (np.array([0.0, -1.0, 0.0]), 1.2)}
    # the wall moved a little and now comes second; a new plane gets an identity no known plane holds
    assert match_planes(known, [(np.array([0.0, -0.99, 0.14]) / np.linalg.norm([0, 0.99, 0.14]), 1.25),
                                (tilted, -1.9)]) == (3, 0)
    assert match_planes(known, [(np.array([1.0, 0.0, 0.0]), -1.0)]) == (1,)
    assert match_planes(known, [(n, -3.0)]) == (1,)  # too far behind: another plane


def test_depth_has_a_colour_bar_and_black_where_it_has_no_depth(sequence, read_recording):
    path, results = sequence
    rows, arch = read_recording(path)
    assert "Image" in arch[E.DEPTH_LEGEND] and "EncodedImage" in arch[E.DEPTH_INVALID]
    legend = rows[E.DEPTH_LEGEND]
    assert len(legend) == 1  # logged again only when the depth range changes
    depth = [row for _, row in rows[E.DEPTH] if "DepthImage:depth_range" in row]
    lo, hi = depth[0]["DepthImage:depth_range"][0]
    assert (lo, hi) == pytest.approx((Params().cloud.depth_min * 1000, Params().cloud.depth_max * 1000))
    # the bar runs from near (blue, left) to far (red, right): turbo, as rerun maps the depth
    bar = np.array(legend[0][1]["Image:buffer"][0], np.uint8)
    assert bar.size > 0
    bp = blueprints(path)[-1]
    views = views_of(bp)
    assert any(v[2] == E.DEPTH_LEGEND for v in views.values())
    assert any(v[2] == E.DEPTH_CAMERA and f"+ {E.DEPTH_INVALID}" in v[3] for v in views.values())


def test_the_depth_legend_runs_near_blue_to_far_red_with_a_black_no_depth_swatch():
    from hazviz.viz.recording.image_marks import depth_legend

    img = depth_legend((0.2, 4.0))
    ramp = img[10]
    left, right = ramp[12].astype(int), ramp[int(0.7 * img.shape[1])].astype(int)
    assert left[2] > left[0] and right[0] > right[2]  # blue near, red far
    assert (img[10:40, -40:-12] == 0).all(axis=-1).mean() > 0.5  # the black "no depth" swatch
