"""The cached pipeline run end to end without a detector."""

import numpy as np
import pytest

import scenes
from hazviz.params import STAGES, DetectorParams, Params, spec_for, stage_dependencies
from hazviz.pipeline import OUTPUT_STAGES, RECTIFIED_STAGES, RECTIFY_STAGES, Pipeline

SIZE = (640, 360)
K = scenes.intrinsics(*SIZE, f=460.0)


@pytest.fixture(scope="module")
def board_frame():
    specs = scenes.board_wall_floor(60, distance=1.5, side=0.5, camera_height=0.5)
    rgb, depth, _ = scenes.render(specs, K, SIZE, noise=0.0025, dropout=0.05)
    return specs, scenes.frame(rgb, depth, K)


def test_run_gives_every_geometry_stage_and_rectifies_the_board(board_frame):
    specs, frame = board_frame
    result = Pipeline(Params()).run(frame)
    assert set(RECTIFY_STAGES) <= set(result.timings_ms) and result.rectify_ms > 0
    assert result.detections is None and result.tile_detections is None
    assert len(result.views) == len(result.planes.accepted)
    # board and wall; the checker floor's 0.3 m squares look like placards to the plane budget, so
    # it may be rectified too, seen from above
    assert sum(not result.planes.planes[i].horizontal for i in result.planes.accepted) == 2
    board = [v for v in result.views if np.linalg.norm(result.planes.planes[v.plane].centroid - specs[0].center) < 0.2]
    assert len(board) == 1
    board_view = result.views.index(board[0])
    board_tiles = [t for t in result.tiles.tiles if t.view == board_view]
    assert board_tiles and result.tile_images.shape == (len(result.tiles), 320, 320, 3)
    assert result.tile_images[board_tiles[0].id].mean() > 20  # real pixels, not the black border
    assert f"{len(result.views)} planes" in result.summary()


def test_changing_only_the_overlap_does_not_rerun_ransac(board_frame):
    _, frame = board_frame
    pipe = Pipeline(Params())
    first = pipe.run(frame)
    second = pipe.run(frame, Params().replace(tiles__overlap=0.25))
    assert pipe.stage_runs["cloud"] == pipe.stage_runs["planes"] == pipe.stage_runs["view"] == 1
    assert pipe.stage_runs["tiles"] == pipe.stage_runs["warp"] == 2
    assert {"cloud", "planes", "view"} <= second.cached and "tiles" not in second.cached
    assert second.planes is first.planes and second.tiles is not first.tiles
    pipe.run(frame, Params().replace(planes__distance_threshold=0.03))
    assert pipe.stage_runs["planes"] == 2 and pipe.stage_runs["cloud"] == 1


def test_degenerate_frames_run_through(board_frame):
    _, frame = board_frame
    empty = scenes.frame(frame.rgb, np.zeros_like(frame.depth), K)
    result = Pipeline().run(empty)
    assert len(result.views) == 0 and len(result.tiles) == 0 and result.tile_images.shape[0] == 0
    assert "no valid depth" in result.summary()


def test_a_confidence_change_reuses_the_cnn_and_equals_a_fresh_run():
    from hazviz.data.sources.folder import Dataset
    from hazviz.detect.loading import load_detector_for

    frame = Dataset()[0]  # the bundled sample, with the shipped model
    strict = Params().update({"detector.confidence": 0.4})
    pipe = Pipeline(Params().update({"detector.confidence": 0.1}), detector=load_detector_for)
    loose = pipe.run(frame)
    again = pipe.run(frame, strict)
    assert {"detector", "baseline"} <= again.cached and "merge" not in again.cached
    assert pipe.stage_runs["detector"] == 1 and pipe.stage_runs["baseline"] == 1
    fresh = Pipeline(strict, detector=load_detector_for).run(frame)
    for got, want in ((again.detections, fresh.detections), (again.baseline, fresh.baseline)):
        np.testing.assert_allclose(got.boxes, want.boxes)
        np.testing.assert_array_equal(got.classes, want.classes)
    assert len(loose.detections) >= len(again.detections)
    assert all(len(d) == 0 or d.scores.min() >= 0.4 for d in again.tile_detections)


def test_the_stage_table_gives_each_stage_its_whole_cache_rule():
    assert RECTIFY_STAGES == ("cloud", "planes", "view", "tiles", "warp")
    assert RECTIFIED_STAGES == RECTIFY_STAGES + ("detector", "merge")
    assert OUTPUT_STAGES == ("merge", "baseline", "baseline_tiled")
    geometry = {"cloud", "planes", "view", "tiles"}
    run = {"detector.model", "detector.names", "detector.names_override", "detector.provider", "detector.nms_iou",
           "detection_floor"}
    assert set(stage_dependencies("warp")) == geometry | {"detector.model"}
    assert set(stage_dependencies("merge")) == geometry | run | {"detector.classifier", "detector.confidence", "merge"}
    assert set(stage_dependencies("baseline")) == run | {"detector.baseline_size"}
    assert set(stage_dependencies("baseline_tiled")) == {"tiles", "merge", "detector.confidence"} | run
    for s in STAGES:  # a stage depends on everything its upstream does, each dependency once
        deps = stage_dependencies(s.name)
        assert len(set(deps)) == len(deps)
        assert s.upstream is None or set(stage_dependencies(s.upstream)) <= set(deps)
        for dep in deps:
            assert dep == "detection_floor" or dep in Params().to_dict() or spec_for(dep)


def test_outputs_select_the_detection_stages_and_baseline_tiled_is_the_raw_image_tiling():
    from hazviz.data.sources.folder import Dataset
    from hazviz.detect.loading import load_detector_for
    from hazviz.detect.merge import back_project_and_merge
    from hazviz.geometry.tiles import grid_tiles, warp_tiles

    frame = Dataset()[0]
    detector = load_detector_for(DetectorParams())
    # a low threshold, so the raw-image tiling of this steep frame keeps some boxes to compare
    params = Params().update({"detector.baseline": False, "detector.confidence": 0.3})
    pipe = Pipeline(params, detector=detector)
    only = pipe.run(frame, outputs=("baseline_tiled",))
    assert only.detections is None and only.baseline is None and only.tile_detections is None
    assert "baseline_tiled" in only.timings_ms and "detector" not in only.timings_ms and "merge" not in only.timings_ms
    tiles = grid_tiles(frame.size, params.tiles)
    raw = detector.detect(list(warp_tiles(frame.rgb, tiles)), params.detector.confidence, params.detector.nms_iou)
    want = back_project_and_merge(raw, tiles, (), frame.size, params.merge)
    assert len(want) > 0
    np.testing.assert_allclose(only.baseline_tiled.boxes, want.boxes)
    np.testing.assert_array_equal(only.baseline_tiled.classes, want.classes)
    assert "baseline (tiled)" in only.summary()
    default = pipe.run(frame)  # detector.baseline off: the rectified detections only
    assert default.detections is not None and default.baseline is None and default.baseline_tiled is None
    every = pipe.run(frame, outputs=("merge", "baseline", "baseline_tiled"))
    assert {"detector", "merge", "baseline_tiled"} <= every.cached and "baseline" not in every.cached
    assert every.baseline is not None and pipe.stage_runs["baseline_tiled"] == 1
    with pytest.raises(ValueError, match="unknown pipeline outputs"):
        pipe.run(frame, outputs=("detections",))
