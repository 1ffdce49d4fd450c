"""A run logged in frame order leaves out what has not changed since the frame before, and the
viewer shows every frame as before: compared entity by entity, frame by frame, with rerun's reader."""

from __future__ import annotations

import numpy as np
import pytest

from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.detect.loading import load_detector_for
from hazviz.params import Params
from hazviz.pipeline import Pipeline
from hazviz.viz.recording import paths as E
from hazviz.viz.recording.frame_logger import FrameLogger
from hazviz.viz.recording.repeats import Repeats, same_value
from hazviz.viz.recording.run import record
from hazviz.viz.recording.static import log_static
from hazviz.viz.recording.stream import open_recording

FRAMES = (0, 1, 2, 5, 6)  # views: 1, 1, 2, 1, 1 (slot 2 empty, empty again, filled, empty, empty again)


def test_repeats_leave_out_a_value_only_for_frames_in_order():
    off = Repeats()
    off.start_frame(0)
    assert off.changed("/a", 1) and off.changed("/a", 1)  # the app: everything is logged
    on = Repeats(in_order=True)
    on.start_frame(0)
    assert on.changed("/a", np.eye(3)) and on.changed("/b", ("x", 2))
    on.start_frame(1)
    assert not on.changed("/a", np.eye(3)) and not on.changed("/b", ("x", 2))
    assert on.changed("/a", np.eye(3) * 2)  # a new value is logged
    on.forget("/b")
    assert on.changed("/b", ("x", 2))  # logged meanwhile with a value no key stands for
    on.start_frame(1)  # not after the last frame: from now on everything is logged
    assert not on.in_order and on.changed("/a", np.eye(3) * 2)
    assert not same_value(np.zeros(3), np.zeros(4)) and not same_value(np.zeros(3), (0, 0, 0))


@pytest.fixture(scope="module")
def results():
    ds = Dataset(SAMPLE_DIR)
    params = Params()
    pipeline = Pipeline(params, detector=load_detector_for(params.detector, ds.categories))
    return ds, pipeline, [pipeline.run(ds[i]) for i in FRAMES]


def _log(path, ds, results, in_order: bool):
    recording = open_recording("test-repeats", save=path)
    log_static(recording.rec, ds.categories)
    logger = FrameLogger.of(recording.rec)
    logger.repeats.in_order = in_order
    for result in results:
        logger.log(result, class_names=ds.categories)
    recording.close()


def _shown(rows, frame: int) -> dict:
    """What the viewer shows of one entity at ``frame``: per column, the static value, else the
    latest one logged at or before ``frame``."""
    out = {}
    for t, row in rows:
        for column, value in row.items():
            if t is None:
                out[column] = ("static", value)
            elif t <= frame and out.get(column, (None,))[0] != "static":
                out[column] = ("at a frame", value)
    return {column: value for column, (_, value) in out.items()}


def test_a_run_in_order_shows_every_frame_as_one_that_logs_everything(results, tmp_path, read_recording):
    ds, _, res = results
    _log(tmp_path / "all.rrd", ds, res, in_order=False)
    _log(tmp_path / "changes.rrd", ds, res, in_order=True)
    every, _ = read_recording(tmp_path / "all.rrd")
    changes, _ = read_recording(tmp_path / "changes.rrd")
    assert set(every) == set(changes)
    for entity in every:
        if entity.startswith(E.TIMINGS) or entity == "/__properties":
            continue  # times differ from run to run
        for frame in FRAMES:
            assert _shown(every[entity], frame) == _shown(changes[entity], frame), (entity, frame)
    # the sample's camera does not move: its pinholes are logged once, its colour image every frame
    assert len(changes[E.IMAGE]) == 1 and len(every[E.IMAGE]) == len(FRAMES)
    assert len(changes[E.DEPTH_CAMERA]) == 1
    assert len(changes[E.RGB]) == len(every[E.RGB]) == len(FRAMES)
    assert sum(map(len, changes.values())) < sum(map(len, every.values()))


def test_a_run_leaves_out_repeats_only_when_its_frames_come_in_order(results, tmp_path, read_recording):
    ds, pipeline, _ = results
    for frames, logged in ((FRAMES, 1), (FRAMES[::-1], len(FRAMES))):
        path = tmp_path / f"{logged}.rrd"
        recording = open_recording("test-repeats-run", save=path)
        record(recording.rec, ds, frames, pipeline, progress=False)
        recording.close()
        rows, _ = read_recording(path)
        assert len(rows[E.IMAGE]) == logged, frames
