"""The app worker without any GUI: cached re-runs, latest-wins coalescing, bad input, recordings."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from rerun.chunk import RrdReader

from app_scene import write_dataset
from hazviz.data.sources.folder import Dataset
from hazviz.errors import ParamError
from hazviz.params import Params
from hazviz.viz.recording import paths as rerun_paths
from hazviz.viz.app.export import export_recording
from hazviz.viz.recording.sink import RerunSink
from hazviz.viz.app.worker import AppWorker


class Recorder:
    """A sink that keeps what it was given (optionally slow, like a viewer under load)."""

    def __init__(self, delay: float = 0.0):
        self.results, self.errors, self.delay = [], [], delay
        self.threads: set[str] = set()

    def log_result(self, result, revision):
        self.threads.add(threading.current_thread().name)
        time.sleep(self.delay)
        self.results.append((result, revision))

    def log_error(self, message, frame, revision):
        self.threads.add(threading.current_thread().name)
        self.errors.append((message, frame, revision))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return Dataset(write_dataset(tmp_path_factory.mktemp("app_ds"), no_depth=(2,)))


def test_a_change_reruns_only_the_stages_it_affects(dataset):
    rec = Recorder()
    worker = AppWorker(dataset, sinks=(rec,))
    assert worker.process_pending()
    first = worker.status.result
    assert first is not None and first.planes.accepted, worker.status.error
    planes_runs = worker.pipeline.stage_runs["planes"]

    worker.update({"tiles.overlap": 0.25})
    worker.process_pending()
    res = worker.status.result
    assert res.params.tiles.overlap == 0.25
    assert {"cloud", "planes", "view"} <= res.cached and "tiles" not in res.cached
    assert worker.pipeline.stage_runs["planes"] == planes_runs
    assert [r for _, r in rec.results] == [0, 1]  # the revision grows with each parameter change

    worker.update({"view.virtual_distance": 2.0})
    worker.process_pending()
    res = worker.status.result
    assert {"cloud", "planes"} <= res.cached and "view" not in res.cached
    for result, distance in ((first, Params().view.virtual_distance), (res, 2.0)):
        view = result.views[0]
        centroid = np.asarray(result.planes.planes[view.plane].centroid, np.float64)
        assert np.dot(centroid - view.center, view.R[:, 2]) == pytest.approx(distance, abs=1e-6)

    worker.set_frame(1)  # a frame step keeps the revision
    worker.process_pending()
    assert (worker.status.shown.frame, worker.status.shown.revision) == (1, 2)
    assert "planes" not in worker.status.result.cached


def test_with_a_detector_a_confidence_change_reruns_only_detection(dataset, tmp_path, constant_model):
    import numpy as np

    out = np.zeros((1, 3, 6), np.float32)
    out[0, 0] = (40, 40, 160, 160, 0.9, 1)   # flammable, in detector-input pixels
    out[0, 1] = (200, 60, 280, 140, 0.5, 12)  # corrosive
    model = constant_model(tmp_path / "tiny.onnx", out, input_shape=(1, 3, 320, 320),
                           extra_meta={"layout": "xyxy_score_class", "imgsz": "[320, 320]"})
    worker = AppWorker(dataset, Params().update({"detector.model": str(model), "detector.confidence": 0.3}))
    worker.process_pending()
    st = worker.status
    assert st.note is None and str(st.result.model) == str(model)
    n_tiles = len(st.result.tiles)
    assert n_tiles > 0 and sum(map(len, st.result.tile_detections)) == 2 * n_tiles
    geometry_runs = dict(worker.pipeline.stage_runs)

    worker.update({"detector.confidence": 0.7})
    worker.process_pending()
    res = worker.status.result
    # the CNN ran once at the score floor; only the merge re-runs for a new confidence
    assert {"cloud", "planes", "view", "tiles", "warp", "detector"} <= res.cached and "merge" not in res.cached
    assert sum(map(len, res.tile_detections)) == n_tiles  # only the 0.9 box passes 0.7
    assert all(worker.pipeline.stage_runs[s] == geometry_runs[s] for s in ("cloud", "planes", "tiles", "warp"))
    assert "detections" in worker.status.markdown()


def test_the_status_says_when_a_fixed_input_model_sets_the_tile_size(dataset, tmp_path, constant_model):
    import numpy as np

    out = np.zeros((1, 1, 6), np.float32)
    out[0, 0] = (80, 80, 320, 320, 0.9, 1)
    model = constant_model(tmp_path / "fixed640.onnx", out, input_shape=(1, 3, 640, 640),
                           extra_meta={"layout": "xyxy_score_class"})
    worker = AppWorker(dataset, Params().update({"detector.model": str(model)}))
    worker.process_pending()
    st = worker.status
    assert st.result.params.tiles.tile_size == 640 and st.result.tile_fit.fitted
    assert "fixed 640x640 input: tiles are 640 px" in st.markdown()
    worker.update({"detector.model": ""})  # the shipped, dynamic model: nothing to say
    worker.process_pending()
    assert worker.status.result.tile_fit is None and "fixed" not in (worker.status.note or "")


def test_invalid_values_are_refused_and_the_state_kept(dataset):
    worker = AppWorker(dataset)
    with pytest.raises(ParamError, match="cloud.depth_min"):
        worker.update({"cloud.depth_min": 9.0})
    with pytest.raises(ParamError, match="tiles.overlap"):
        worker.update({"tiles.overlap": 2.0})
    assert worker.params == Params() and worker.status.requested.revision == 0


def test_latest_wins_while_the_worker_is_busy(dataset):
    rec = Recorder(delay=0.05)
    with AppWorker(dataset, sinks=(rec,)) as worker:
        assert worker.wait_idle(60)
        values = [round(0.05 * (i % 18), 2) for i in range(1, 61)]

        def drag(part):  # viser calls back from several pool threads at once
            for v in part:
                worker.update({"tiles.overlap": v})

        threads = [threading.Thread(target=drag, args=(values[i::3],)) for i in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        last = worker.params.tiles.overlap
        worker.update({"tiles.overlap": 0.35})
        assert worker.wait_idle(60)
        st = worker.status
    assert last in values
    assert st.shown == st.requested and st.result.params.tiles.overlap == 0.35
    assert len(rec.results) < 30, "requests piled up instead of being coalesced"
    assert st.skipped > 0
    assert rec.threads == {"hazviz-app-worker"}  # sinks never run on a callback thread


def test_bad_input_never_kills_the_worker_and_keeps_the_last_good_result(dataset):
    rec = Recorder()
    with AppWorker(dataset, sinks=(rec,)) as worker:
        assert worker.wait_idle(60)
        good = worker.status.result
        assert good is not None

        worker.set_frame(2)  # its depth file is not a PNG
        assert worker.wait_idle(60)
        st = worker.status
        assert "depth" in st.error and "000002.png" in st.error
        assert st.result is good and st.shown.frame == 0
        assert "error" in st.markdown() and "requested frame 2" in st.markdown()

        worker.set_frame(0)
        worker.update({"planes.min_inliers": 100000})  # no plane can have that many points
        assert worker.wait_idle(60)
        st = worker.status
        assert "no plane" in st.error and st.result is good

        worker.update({"planes.min_inliers": 300, "detector.model": "/nonexistent/model.onnx"})
        assert worker.wait_idle(60)
        st = worker.status
        assert st.error is None and st.result is not good  # geometry still runs
        assert st.result.detections is None and "no model" in st.note and "nonexistent" in st.note
        assert "no model" in st.markdown()
    assert len(rec.errors) == 2  # and each reached the sink (rerun's log) with its frame
    assert "000002.png" in rec.errors[0][0] and rec.errors[0][1] == 2
    assert "no plane" in rec.errors[1][0] and rec.errors[1][1] == 0


def record_overlap_change_then_frame(dataset, path, next_frame: int):
    """An app session into ``path``: frame 0, a tile-overlap change on it, then ``next_frame``."""
    sink = RerunSink.to_file(path, dataset)
    worker = AppWorker(dataset, sinks=(sink,))
    worker.process_pending()
    worker.update({"tiles.overlap": 0.25})
    worker.process_pending()
    worker.set_frame(next_frame)
    worker.process_pending()
    sink.close()
    return path


def test_results_and_errors_reach_rerun_on_frame_and_revision_timelines(dataset, tmp_path):
    path = record_overlap_change_then_frame(dataset, tmp_path / "app.rrd", 2)  # frame 2 fails to load
    rows = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == rerun_paths.LOG and not chunk.is_static:
            rb = chunk.to_record_batch()
            rows += zip(rb.column("frame").to_pylist(), rb.column("revision").to_pylist(),
                        [t[0] if isinstance(t, list) else t for t in rb.column("TextLog:text").to_pylist()])
    rows.sort(key=lambda r: (r[1], r[0]))
    assert [(f, r) for f, r, _ in rows] == [(0, 0), (0, 1), (2, 1)]
    assert "tiles" in rows[1][2] and "000002.png" in rows[2][2]


def test_a_parameter_change_does_not_log_the_camera_image_again(dataset, tmp_path):
    path = record_overlap_change_then_frame(dataset, tmp_path / "app.rrd", 1)
    image_rows, tile_rows = [], []
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static or chunk.entity_path not in (rerun_paths.RGB, rerun_paths.TILE_FOOTPRINTS):
            continue
        rb = chunk.to_record_batch()
        rows = image_rows if chunk.entity_path == rerun_paths.RGB else tile_rows
        rows += zip(rb.column("frame").to_pylist(), rb.column("revision").to_pylist())
    assert sorted(image_rows) == [(0, 0), (1, 1)]
    assert sorted(tile_rows) == [(0, 0), (0, 1), (1, 1)]


def test_export_writes_the_frame_range_with_the_current_parameters(dataset, tmp_path):
    worker = AppWorker(dataset, Params().update({"view.virtual_distance": 1.5}))
    summary = export_recording(worker, tmp_path / "export.rrd", range(0, 3))
    assert summary == "2 frames (1 failed)"
    reader = RrdReader(str(tmp_path / "export.rrd"))
    assert [e.application_id for e in reader.recordings()] == ["hazviz"] and reader.blueprints()
    frames = set()
    for chunk in reader.stream():
        if not chunk.is_static and "frame" in chunk.to_record_batch().column_names:
            frames |= set(chunk.to_record_batch().column("frame").to_pylist())
    assert frames == {0, 1, 2}  # frame 2 holds the error
