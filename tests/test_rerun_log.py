"""The rerun recording: every stage's entities, read back with rerun's own RrdReader."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
from rerun.chunk import RrdReader

import scenes
from hazviz.data.frame import CATEGORIES, Frame
from hazviz.detect import Detections
from hazviz.detect.loading import load_detector_for
from hazviz.errors import ParamError
from hazviz.geometry.plane_budget import PlaneRejection
from hazviz.params import DetectorParams, Params, spec_for
from hazviz.pipeline import Pipeline
from hazviz.viz.recording import paths as E
from hazviz.viz.recording.frame_entities import frame_log_line
from hazviz.viz.recording.frame_logger import log_frame, logged_view_slots
from hazviz.viz.recording.static import log_static
from hazviz.viz.recording.talk import TALK_STEPS, description, with_defaults
from hazviz.viz.recording.stream import open_recording
from hazviz.detect.boxes import match_to_ground_truth
from hazviz.viz import style
from hazviz.viz.outcomes import judge

SIZE = (640, 360)


def project(K: np.ndarray, pts: np.ndarray) -> np.ndarray:
    uvw = pts @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def board_frame(index: int, yaw: float, K: np.ndarray, with_board: bool = True) -> Frame:
    specs = scenes.board_wall_floor(yaw)
    if not with_board:  # the floor alone: its one plane is rejected, so no view and no tile
        specs = specs[2:]
    rgb, depth, _ = scenes.render(specs, K, SIZE, noise=0.0025, seed=index)
    gt_boxes, gt_classes = np.zeros((0, 4)), np.zeros((0,), np.int64)
    if with_board:
        b = specs[0]
        corners = b.center + np.array([[sa * b.half[0], sb * b.half[1], 0] for sa, sb in
                                       ((-1, -1), (1, -1), (1, 1), (-1, 1))]) @ b.axes.T
        uv = project(K, corners)
        gt_boxes = np.array([[*uv.min(0), *uv.max(0)]])
        gt_classes = np.array([2])
    return Frame(index=index, stem=f"{index:06d}", rgb=rgb, depth=depth, K=K, gt_boxes=gt_boxes,
                 gt_classes=gt_classes, image_id=index + 1)


@pytest.fixture(scope="module")
def recording(tmp_path_factory, constant_model):
    """Three frames (board at 0 deg and 45 deg, then the floor only) with a constant ONNX detector."""
    tmp = tmp_path_factory.mktemp("rerun")
    out = np.zeros((1, 2, 6), np.float32)
    out[0, 0] = (110, 110, 210, 210, 0.9, 1)  # a flammable box in every tile's middle
    out[0, 1] = (10, 10, 40, 40, 0.6, 9)      # and a small poison box in its corner
    model = constant_model(tmp / "constant.onnx", out, input_shape=(1, 3, 320, 320),
                           extra_meta={"layout": "xyxy_score_class"})
    pipeline = Pipeline(detector=load_detector_for(DetectorParams(model=str(model))))
    K = scenes.intrinsics(*SIZE)
    frames = [board_frame(0, 0.0, K), board_frame(1, 45.0, K), board_frame(2, 0.0, K, with_board=False)]
    path = tmp / "three.rrd"
    recording = open_recording("test-three", save=path)
    rec = recording.rec
    log_static(rec, CATEGORIES)
    results, ms = [], []
    for f in frames:
        results.append(pipeline.run(f))
        ms.append(log_frame(rec, results[-1]))
    recording.close()
    print(f"logging {np.mean(ms):.1f} ms/frame, {path.stat().st_size / 1e3 / len(frames):.0f} kB/frame at {SIZE}")
    return path, results



def at(rows, path, frame, column):
    """The last value of ``column`` logged to ``path`` at ``frame`` (None when absent)."""
    values = [row[column] for f, row in rows.get(path, []) if f == frame and column in row]
    return values[-1] if values else None


def test_every_entity_family_is_recorded_with_its_archetype(recording, read_recording):
    path, results = recording
    rows, arch = read_recording(path)
    expected = {
        E.IMAGE: "Pinhole", E.RGB: "EncodedImage", E.DEPTH_CAMERA: "Pinhole", E.DEPTH: "DepthImage",
        E.GT: "Boxes2D", E.CLOUD: "Points3D", E.TILE_FOOTPRINTS: "LineStrips2D", E.TILE_MOSAIC: "EncodedImage",
        E.TILE_GRID: "LineStrips2D", E.TILE_DETECTIONS: "LineStrips2D", E.DETECTIONS: "LineStrips2D",
        E.MISSED: "LineStrips2D", E.BASELINE: "LineStrips2D", E.BASELINE_MISSED: "LineStrips2D",
        E.CAPTION: "TextDocument", E.LOG: "TextLog", E.PARAMS: "TextDocument",
        E.PLANE_TABLE: "TextDocument", E.DESCRIPTION: "TextDocument", E.WORLD: "ViewCoordinates",
        "/": "AnnotationContext", f"{E.plane_path(0)}/inliers": "Points3D", f"{E.plane_path(0)}/polygon": "LineStrips3D",
        f"{E.plane_path(0)}/normal": "Arrows3D", E.view_path(0): "Transform3D", f"{E.view_path(0)}/image": "Pinhole",
        f"{E.view_path(0)}/image/rectified": "EncodedImage", f"{E.view_path(0)}/image/tiles": "LineStrips2D",
        f"{E.view_path(0)}/image/border": "LineStrips2D", f"{E.view_path(0)}/image/detections": "LineStrips2D",
        f"{E.crop_path(0)}/image": "EncodedImage", f"{E.crop_path(0)}/border": "LineStrips2D",
        E.timing_path("planes"): "Scalars", E.timing_path("logging"): "Scalars", f"{E.METRICS}/tiles": "Scalars",
        E.metric_path("ours", "precision"): "Scalars", E.metric_path("ours", "recall"): "Scalars",
        E.metric_path("baseline", "recall"): "Scalars", E.talk_step_path(0): "TextDocument",
        E.false_positive_path(E.DETECTIONS): "LineStrips2D", E.overlay_path(E.DETECTIONS): "EncodedImage",
        E.overlay_path(E.BASELINE): "EncodedImage", E.DEPTH_LEGEND: "Image", E.DEPTH_INVALID: "EncodedImage",
        E.SCENE_LABELS: "Points3D", f"{E.view_path(0)}/image/tile_pair": "LineStrips2D",
    }
    for entity, archetype in expected.items():
        assert archetype in arch.get(entity, set()), f"{entity}: expected {archetype}, got {arch.get(entity)}"
    # a few batches, never one entity per box or tile
    assert len(rows) < 110, sorted(rows)
    assert RrdReader(path).blueprints(), "the default blueprint is stored in the recording"


def test_counts_match_the_pipeline_results(recording, read_recording):
    path, results = recording
    rows, _ = read_recording(path)
    for r in results:
        i = r.frame.index
        outcomes = judge(r)
        strips = at(rows, E.TILE_FOOTPRINTS, i, "LineStrips2D:strips")
        assert len(strips) == len(r.tiles)
        if len(r.tiles):
            assert len(at(rows, E.TILE_GRID, i, "LineStrips2D:strips")) == len(r.tiles)
            tile_dets = sum(len(d) for d in r.tile_detections)
            assert len(at(rows, E.TILE_DETECTIONS, i, "LineStrips2D:strips")) == tile_dets > 0
        for entity, dets in ((E.DETECTIONS, r.detections), (E.BASELINE, r.baseline)):
            hits = len(at(rows, entity, i, "LineStrips2D:strips") or [])
            fps = len(at(rows, E.false_positive_path(entity), i, "LineStrips2D:strips") or [])
            assert hits + fps == len(dets)
        assert len(at(rows, E.MISSED, i, "LineStrips2D:strips") or []) == int(outcomes.ours.missed.sum())
        assert at(rows, E.GT, i, "Boxes2D:class_ids") == r.frame.gt_classes.tolist()
        # the cloud is split into unassigned points and each plane's inliers, with nothing twice
        shown = len(at(rows, E.CLOUD, i, "Points3D:positions"))
        for k in range(len(r.planes.planes)):
            shown += len(at(rows, f"{E.plane_path(k)}/inliers", i, "Points3D:positions"))
        assert shown == len(r.cloud)
        # view slots follow the order of meaning
        for slot, j in enumerate(outcomes.view_order):
            assert len(at(rows, f"{E.view_path(slot)}/image/tiles", i, "LineStrips2D:strips")) == \
                sum(t.view == j for t in r.tiles.tiles)
        assert at(rows, E.LOG, i, "TextLog:text") == [frame_log_line(r, outcomes)]
        assert at(rows, E.LOG, i, "TextLog:level") == ["INFO"]
        assert at(rows, f"{E.METRICS}/tiles", i, "Scalars:scalars") == [len(r.tiles)]
        assert at(rows, E.timing_path("planes"), i, "Scalars:scalars") == pytest.approx([r.timings_ms["planes"]])
    assert len(results[0].views) >= 1 and len(results[2].views) == 0


def test_vanished_planes_and_views_are_cleared(recording, read_recording):
    """Frame 2 has fewer planes and no view: their entities are cleared, not left over from frame 1."""
    path, results = recording
    rows, _ = read_recording(path)
    n1, n2 = len(results[1].planes.planes), len(results[2].planes.planes)
    assert n1 > n2 and len(results[1].views) >= 1 and not results[2].views
    for k in range(n2, n1):
        assert at(rows, E.plane_path(k), 2, "Clear:is_recursive") == [True]
        assert at(rows, f"{E.plane_path(k)}/inliers", 2, "Points3D:positions") is None
    for k in range(len(results[1].views)):  # a vanished view is parked: invisible frustum, black, empty
        view = f"{E.view_path(k)}/image"
        assert at(rows, view, 2, "Pinhole:line_width") == [0.0] and at(rows, view, 2, "Pinhole:color") == [0]
        for child in ("tiles", "detections", "border"):
            assert at(rows, f"{view}/{child}", 2, "LineStrips2D:strips") == []
        assert at(rows, f"{E.crop_path(k)}/border", 2, "LineStrips2D:strips") == []
    # entities that exist every frame are re-logged (empty when absent), never cleared: clearing
    # and re-logging a Pinhole at one time breaks rerun's transform tree
    for entity in (E.IMAGE, E.TILE_FOOTPRINTS, E.DETECTIONS, E.BASELINE, E.MISSED):
        assert all("Clear:is_recursive" not in row for _, row in rows[entity]), entity
    assert at(rows, E.TILE_FOOTPRINTS, 2, "LineStrips2D:strips") == []
    assert at(rows, E.TILE_DETECTIONS, 2, "LineStrips2D:strips") == []
    assert at(rows, E.TILE_MOSAIC, 2, "EncodedImage:blob") is not None  # a black mosaic: JPEG streams ignore Clear


def test_detections_are_coloured_hit_or_false_positive_against_ground_truth(recording, tmp_path, read_recording, rgba):
    """Known boxes against the frame's one ground-truth sign (flammable): the expected TP/FP/missed
    are counted by hand, not by the matcher under test."""
    _, results = recording
    r = results[1]
    gt = r.frame.gt_boxes[0].astype(np.float32)
    shifted = gt + np.float32(0.6 * (gt[2] - gt[0]))  # IoU with the GT well below 0.5
    boxes = np.stack([gt, gt - 1, shifted, gt])  # exact (TP), its duplicate, off-target, wrong class
    scores = np.array([0.9, 0.8, 0.7, 0.6], np.float32)
    classes = np.array([2, 2, 2, 9], np.int64)
    dets = Detections(boxes, scores, classes, np.stack([box_corners_of(b) for b in boxes]), np.full(4, -1, np.int64))
    none = Detections(boxes[2:3], scores[2:3], classes[2:3], dets.quads[2:3], dets.tiles[2:3])
    path = tmp_path / "known.rrd"
    known = open_recording("test-known", save=path)
    log_frame(known.rec, dataclasses.replace(r, detections=dets), frame_time=0)
    log_frame(known.rec, dataclasses.replace(r, detections=none), frame_time=1)
    known.close()
    rows, _ = read_recording(path)
    tp, fp = rgba(style.HIT), rgba(style.FALSE_POSITIVE)
    assert at(rows, E.DETECTIONS, 0, "LineStrips2D:colors") == [tp]
    assert at(rows, E.false_positive_path(E.DETECTIONS), 0, "LineStrips2D:colors") == [fp]
    assert len(at(rows, E.false_positive_path(E.DETECTIONS), 0, "LineStrips2D:strips")) == 3
    assert at(rows, E.metric_path("ours", "precision"), 0, "Scalars:scalars") == pytest.approx([0.25])
    assert at(rows, E.metric_path("ours", "recall"), 0, "Scalars:scalars") == pytest.approx([1.0])
    assert at(rows, E.MISSED, 0, "LineStrips2D:strips") == []
    # frame 1: only the off-target box, so the sign is missed and drawn as such
    assert at(rows, E.false_positive_path(E.DETECTIONS), 1, "LineStrips2D:colors") == [fp]
    assert at(rows, E.DETECTIONS, 1, "LineStrips2D:strips") == []
    assert at(rows, E.metric_path("ours", "recall"), 1, "Scalars:scalars") == pytest.approx([0.0])
    strips = at(rows, E.MISSED, 1, "LineStrips2D:strips")
    assert strips is not None and len(strips) == 1
    outline = np.array(strips[0])
    assert np.concatenate([outline.min(0), outline.max(0)]) == pytest.approx(gt, abs=1e-3)
    assert at(rows, E.MISSED, 1, "LineStrips2D:colors") == [rgba(style.MISSED)]


def box_corners_of(box: np.ndarray) -> np.ndarray:
    x0, y0, x1, y1 = box
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float32)


def test_matching_is_one_to_one_same_class_and_best_score_first():
    gt = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], float)
    dets = np.array([[0, 0, 10, 9], [0, 0, 10, 10], [20, 20, 30, 30], [50, 50, 60, 60]], float)
    m = match_to_ground_truth(dets, np.array([0.5, 0.9, 0.8, 0.7]), np.array([1, 1, 3, 1]), gt, np.array([1, 2]))
    # the 0.9 box takes GT 0; the 0.5 duplicate is then a false positive; class 3 != 2 is one too
    assert m.tp.tolist() == [False, True, False, False]
    assert m.gt_matched.tolist() == [True, False]
    assert m.precision == 0.25 and m.recall == 0.5
    empty = match_to_ground_truth(np.zeros((0, 4)), np.zeros(0), np.zeros(0), gt, np.array([1, 2]))
    assert empty.precision is None and empty.recall == 0.0


def test_annotation_context_names_every_category_without_an_outcome_colour(recording, read_recording, rgba):
    path, _ = recording
    rows, _ = read_recording(path)
    ctx = rows["/"][0][1]["AnnotationContext:context"][0]
    by_id = {c["class_id"]: c["class_description"]["info"] for c in ctx}
    assert set(by_id) == {0, *CATEGORIES}
    assert by_id[2]["label"] == "flammable"
    reserved = {rgba(c) for c in style.OUTCOME_COLORS}
    assert not reserved & {info["color"] for info in by_id.values()}


def test_a_tile_change_does_not_relog_the_unchanged_rectified_views(tmp_path):
    """The live app re-logs one frame per slider move: a tile change leaves the views (a pipeline
    cache hit) as they are, so their images are not encoded again; a plane change re-logs them."""
    K = scenes.intrinsics(*SIZE)
    frame = board_frame(0, 30.0, K)
    pipeline = Pipeline()
    path = tmp_path / "moves.rrd"
    recording = open_recording("test-moves", save=path)
    rec = recording.rec
    log_static(rec, CATEGORIES)
    moves = [{}, {"tiles.overlap": 0.25}, {"planes.distance_threshold": 0.03}]
    params = pipeline.params
    for revision, change in enumerate(moves):
        params = params.update(change) if change else params
        rec.set_time("revision", sequence=revision)
        log_frame(rec, pipeline.run(frame, params), log_inputs=revision == 0)
    recording.close()
    rectified = f"{E.view_path(0)}/image/rectified"
    logged = [row for chunk in RrdReader(path).stream() if chunk.entity_path == rectified
              for row in chunk.to_record_batch().column("revision").to_pylist()]
    assert logged == [0, 2]
    tiles = [row for chunk in RrdReader(path).stream() if chunk.entity_path == f"{E.view_path(0)}/image/tiles"
             for row in chunk.to_record_batch().column("revision").to_pylist()]
    assert tiles == [0, 1, 2]  # the tile grid itself follows every move
    regions = [len(strips) for chunk in RrdReader(path).stream() if chunk.entity_path == f"{E.view_path(0)}/image/regions"
               for strips in chunk.to_record_batch().column("LineStrips2D:strips").to_pylist()]
    assert len(regions) == 3 and all(n >= 1 for n in regions)  # dense by default: the detector's regions are drawn


def test_a_fixed_input_model_runs_on_tiles_even_in_dense_mode(constant_model, tmp_path):
    out = np.zeros((1, 1, 6), np.float32)
    out[0, 0] = (110, 110, 210, 210, 0.9, 1)
    model = constant_model(tmp_path / "fixed.onnx", out, input_shape=(1, 3, 320, 320),
                           extra_meta={"layout": "xyxy_score_class"})
    frame = board_frame(0, 0.0, scenes.intrinsics(*SIZE))
    result = Pipeline(detector=load_detector_for(DetectorParams(model=str(model)))).run(frame)
    assert result.params.tiles.dense and result.regions is None
    assert len(result.tile_detections) == len(result.tiles) > 0


def frames_with_rows(rows) -> dict[str, set]:
    """entity -> the frames it has rows at (static rows left out)."""
    return {path: {f for f, _ in entity_rows if f is not None} for path, entity_rows in rows.items()
            if any(f is not None for f, _ in entity_rows)}


def test_two_recordings_in_one_process_keep_what_each_holds(recording, tmp_path, read_recording):
    """What a recording already holds is its own: the very result logged to a second recording is
    logged there in full (views, images, parameters), and a frame that empties the first recording's
    planes and view slots clears nothing in the second."""
    _, results = recording
    board, floor = results[0], results[2]
    assert board.views and not floor.views and len(board.planes.planes) > len(floor.planes.planes)
    first, second = (open_recording(f"test-{name}", save=tmp_path / f"{name}.rrd") for name in ("first", "second"))
    log_frame(first.rec, board, frame_time=0)
    log_frame(second.rec, board, frame_time=0)  # the same views and parameters, on screen in the first only
    log_frame(first.rec, floor, frame_time=1)
    assert logged_view_slots(first.rec) == logged_view_slots(second.rec) == len(board.views)
    first.close()
    second.close()
    rows_first, _ = read_recording(first.path)
    rows_second, _ = read_recording(second.path)
    at_zero = {path for path, frames in frames_with_rows(rows_first).items() if 0 in frames}
    assert at_zero == set(frames_with_rows(rows_second))
    for path in (E.PARAMS, E.view_path(0), f"{E.view_path(0)}/image/rectified", f"{E.crop_path(0)}/image", E.RGB):
        assert path in at_zero, path
    assert all(frames == {0} for frames in frames_with_rows(rows_second).values())
    assert at(rows_first, E.plane_path(len(floor.planes.planes)), 1, "Clear:is_recursive") == [True]
    assert at(rows_first, f"{E.view_path(0)}/image", 1, "Pinhole:line_width") == [0.0]


def test_a_view_slot_emptied_and_filled_again_shows_its_view(recording, tmp_path, read_recording):
    """Views 1..n, then none (every slot parked), then the same views again: they are drawn anew."""
    _, results = recording
    board, floor = results[0], results[2]
    rec_path = tmp_path / "slots.rrd"
    rec = open_recording("test-slots", save=rec_path)
    for t, result in enumerate((board, floor, board, floor)):
        log_frame(rec.rec, result, frame_time=t)
    rec.close()
    rows, _ = read_recording(rec_path)
    for slot in range(len(board.views)):
        image = f"{E.view_path(slot)}/image"
        widths = [at(rows, image, t, "Pinhole:line_width") for t in range(4)]
        assert widths[1] == widths[3] == [0.0] and widths[0] == widths[2] != [0.0], widths
        assert at(rows, f"{image}/rectified", 2, "EncodedImage:blob") == at(rows, f"{image}/rectified", 0,
                                                                             "EncodedImage:blob")
        assert at(rows, E.view_path(slot), 2, "Transform3D:translation") is not None
    assert not any("Clear:is_recursive" in row for _, row in rows[f"{E.view_path(0)}/image"])


def test_a_closed_recording_ends_its_jpeg_threads(recording, tmp_path):
    _, results = recording

    def encoders() -> int:
        return sum(t.name.startswith("hazviz-jpeg") for t in threading.enumerate())

    before = encoders()
    rec = open_recording("test-threads", save=tmp_path / "threads.rrd")
    log_frame(rec.rec, results[0])
    assert encoders() > before  # the recording's own encoder threads
    rec.close()
    deadline = time.monotonic() + 5.0
    while encoders() > before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert encoders() == before


def test_the_description_and_talk_texts_take_their_numbers_from_the_declarations():
    from importlib.resources import files

    size, overlap, distance = (spec_for(k) for k in ("tiles.tile_size", "tiles.overlap", "view.virtual_distance"))
    stated = (f"{size.default:g} {size.unit}", f"{overlap.default * 100:g} %", f"{distance.default:g} {distance.unit}")
    text = description()
    talk = " ".join(t for _, t in TALK_STEPS)
    for value in stated:
        assert value in text and value in talk, value
    assert "{" not in text + talk
    shipped = files("hazviz.viz.recording").joinpath("description.md").read_text(encoding="utf-8")
    assert not any(value in shipped for value in stated)  # the file holds placeholders, not the numbers
    assert with_defaults("{tiles.tile_size} at {tiles.overlap:%}") == f"{stated[0]} at {stated[1]}"
    with pytest.raises(ParamError, match="tiles.tile_sides"):
        with_defaults("{tiles.tile_sides}")


def test_each_plane_says_whether_the_budget_kept_it_and_why(tmp_path, read_recording, rgba):
    """A budget of one plane keeps the wall and not the board: both names, the plane table's
    selection and the frame's log line say so, and the plane not kept is grey."""
    K = scenes.intrinsics(*SIZE)
    pipeline = Pipeline(Params().replace(planes__max_planes=1))
    result = pipeline.run(board_frame(0, 0.0, K))
    planes = result.planes.planes
    kept, = result.planes.accepted
    skipped = [k for k, p in enumerate(planes) if p.rejected is PlaneRejection.BUDGET]
    assert len(skipped) == 1 and not planes[kept].horizontal, result.planes.selection()
    assert planes[kept].centroid[2] > planes[skipped[0]].centroid[2]  # the wall, behind the board
    path = tmp_path / "budget.rrd"
    recording = open_recording("test-budget", save=path)
    log_frame(recording.rec, result, labels=style.LABELS_ALL)
    recording.close()
    rows, _ = read_recording(path)

    kept_label = at(rows, f"{E.plane_path(kept)}/normal", 0, "Arrows3D:labels")
    assert kept_label == [f"plane {kept} kept: yield {planes[kept].expected_yield.score:.0f}"]
    assert at(rows, f"{E.plane_path(skipped[0])}/normal", 0, "Arrows3D:labels") == \
        [f"plane {skipped[0]} not kept: over budget"]
    assert at(rows, f"{E.plane_path(kept)}/polygon", 0, "LineStrips3D:colors") == [rgba(style.plane_color(kept))]
    assert at(rows, f"{E.plane_path(skipped[0])}/polygon", 0, "LineStrips3D:colors") == [rgba(style.REJECTED)]
    table = at(rows, E.PLANE_TABLE, 0, "TextDocument:text")[0]
    assert "| not kept: over budget |" in table and "| kept: yield" in table
    for line in result.planes.selection():
        assert f"- {line}\n" in table
    assert any("not kept (budget)" in line for line in result.planes.selection())
    assert "1 plane · 1 not kept (over budget)" in at(rows, E.LOG, 0, "TextLog:text")[0]


def test_the_talk_and_description_say_grey_is_any_plane_not_kept():
    from importlib.resources import files

    max_planes = spec_for("planes.max_planes").default
    planes_step = TALK_STEPS[1][1]
    for text in (planes_step, description()):
        assert f"up to {max_planes:g}" in text and "Grey: not kept" in text
        assert "ground" in text and "blank" in text and "over budget" in text
        assert "Floor and ceiling are rejected" not in text and "floor and ceiling rejected" not in text
    shipped = files("hazviz.viz.recording").joinpath("description.md").read_text(encoding="utf-8")
    assert "{planes.max_planes}" in shipped
