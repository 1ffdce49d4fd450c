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
OUTCOME_ENTITIES = {p for e in (E.DETECTIONS, E.MISSED, E.BASELINE, E.BASELINE_MISSED) for p in (e, E.label_path(e))}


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
            assert any(v[2] == E.CAPTION for v in views.values())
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
    labelled = set()
    for entity, entries in rows.items():
        for frame, row in entries:
            labels = [t for c in row if c.endswith(":labels") for t in (row[c] or []) if t]
            show = next((row[c] for c in row if c.endswith(":show_labels")), [True])
            if labels and show and show[0]:
                labelled.add(entity)
            # rerun prints the annotation context's class name on anything with class ids unless told not to
            if any(c.endswith(":class_ids") and row[c] for c in row):
                assert show == [False], (entity, "class ids without show_labels=False")
    allowed = {E.label_path(p) for p in (E.DETECTIONS, E.MISSED, E.BASELINE)}
    assert labelled <= allowed, labelled - allowed
    for r in results:
        i, outcomes = r.frame.index, judge(r)
        for entity, judged in ((E.DETECTIONS, outcomes.ours), (E.BASELINE, outcomes.baseline)):
            texts = at(rows, E.label_path(entity), i, "Points2D:labels") or []
            fps = [k for k, tp in enumerate(judged.match.tp) if not tp]
            assert len(texts) == len(fps), entity  # one label per false positive, none on hits
            # each says what it is: "flammable .48 background", "poison → inhalation .62"
            assert texts == [judged.label(k, dict(CLASS_NAMES)) for k in fps]
            assert all(" → " in t or t.rsplit(" ", 1)[-1] in ("localisation", "duplicate", "background")
                       for t in texts), texts
            assert all(len(t) <= 44 for t in texts)  # one line: "inhalation → explosive .50, localisation"
        missed = at(rows, E.label_path(E.MISSED), i, "Points2D:labels") or []
        assert len(missed) == int(outcomes.ours.missed.sum())
        assert all(" missed: " in t for t in missed)  # "poison missed: detector"
        assert not at(rows, E.label_path(E.BASELINE_MISSED), i, "Points2D:labels")
    assert any(outcomes.baseline.missed.any() for outcomes in map(judge, results))


def test_the_caption_reads_baseline_against_ours(sample, read_recording):
    default, _, results = sample
    rows, _ = read_recording(default)
    for r in results:
        text = at(rows, E.CAPTION, r.frame.index, "TextDocument:text")[0]
        n = len(r.frame.gt_boxes)
        o = judge(r)
        assert f"baseline {o.baseline.hits}/{n}" in text and f"ours {o.ours.hits}/{n}" in text
        assert f"{float(r.frame.meta['angle_deg']):g}°" in text
