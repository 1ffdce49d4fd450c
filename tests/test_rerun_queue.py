"""How ``hazviz run`` logs: the logging thread's bounded queue, the overlapped pipeline against the
serial one (same detections, same recording), and the live replay's dropped frames."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from hazviz.data.sources import open_source
from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.data.sources.replay import ReplayCamera, replay_source
from hazviz.detect.loading import load_detector_for
from hazviz.errors import DatasetError, ParamError
from hazviz.params import Params
from hazviz.frame_runs import run_frames
from hazviz.pipeline import Pipeline
from hazviz.viz.recording import paths as E
from hazviz.viz.recording.log_queue import LoggingThread
from hazviz.viz.recording.run import record
from hazviz.viz.recording.stream import open_recording

FRAMES = (2, 9, 15)


# ---------------------------------------------------------------------------------- the queue
def _gated(done: list, gate: threading.Event, name: str):
    def job():
        gate.wait(10)
        done.append(name)
        return 1.0
    return job


def test_a_full_queue_makes_the_producer_wait_and_loses_nothing():
    gate, done = threading.Event(), []
    logger = LoggingThread(2)
    assert logger.submit(_gated(done, gate, "a")) and logger.submit(_gated(done, gate, "b"))
    waited = threading.Event()

    def third():
        logger.submit(_gated(done, gate, "c"))
        waited.set()

    producer = threading.Thread(target=third)
    producer.start()
    assert not waited.wait(0.3), "the producer went on although two frames were waiting"
    assert logger.pending() == 2
    gate.set()
    assert waited.wait(10)
    counts = logger.close()
    producer.join()
    assert done == ["a", "b", "c"] and counts.logged == 3 and counts.dropped == 0
    assert max(counts.wait_ms) >= 250  # the third submit waited for room
    assert counts.job_ms == [1.0, 1.0, 1.0]


def test_a_live_queue_drops_the_oldest_waiting_frame_and_counts_it():
    gate, done = threading.Event(), []
    logger = LoggingThread(2, drop=True)
    logger.submit(_gated(done, gate, "running"))
    while logger.pending() and logger._jobs:  # the first job has started and holds its slot
        time.sleep(0.01)
    t0 = time.perf_counter()
    assert logger.submit(_gated(done, gate, "old"))
    assert logger.submit(_gated(done, gate, "new"))  # full: "old" goes, at once
    assert logger.submit(lambda: done.append("error line"), droppable=False)  # "new" makes room for it
    assert not logger.submit(_gated(done, gate, "newest"))  # only the error line waits: the new frame goes
    assert time.perf_counter() - t0 < 0.5  # never waited
    gate.set()
    counts = logger.close()
    assert done == ["running", "error line"]
    assert counts.dropped == 3 and counts.logged == 2


def test_a_failing_job_is_raised_to_the_producer():
    logger = LoggingThread(1)

    def bad():
        raise RuntimeError("sink gone")

    logger.submit(bad)
    with pytest.raises(RuntimeError, match="sink gone"):
        for _ in range(3):  # the next submit or close meets it
            logger.submit(lambda: None)
        logger.close()


# ---------------------------------------------------------- overlapped == serial, recording too
def _record(path, overlap: bool):
    ds = Dataset(SAMPLE_DIR)
    pipeline = Pipeline(Params(), detector=load_detector_for)
    recording = open_recording("test-overlap", save=path)
    stats = record(recording.rec, ds, FRAMES, pipeline, progress=False, overlap=overlap, queue=2)
    recording.close()
    return stats, [pipeline.run(ds[i]) for i in FRAMES]  # cache hits: the results just logged


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("overlap")
    return _record(tmp / "serial.rrd", False), _record(tmp / "overlapped.rrd", True), tmp


def test_overlapped_run_gives_the_serial_detections_and_baseline(both):
    (serial_stats, serial), (overlap_stats, overlapped), _ = both
    assert serial_stats.frames == overlap_stats.frames == len(FRAMES)
    for a, b in zip(serial, overlapped):
        assert len(a.detections) > 0 and a.frame.index == b.frame.index
        for field in ("detections", "baseline"):
            da, db = getattr(a, field), getattr(b, field)
            assert np.allclose(da.boxes, db.boxes) and np.array_equal(da.classes, db.classes)
            assert np.allclose(da.scores, db.scores)


def test_overlapped_run_writes_the_serial_recording(both, read_recording):
    _, _, tmp = both
    serial, _ = read_recording(tmp / "serial.rrd")
    overlapped, _ = read_recording(tmp / "overlapped.rrd")
    assert set(serial) == set(overlapped)
    assert {E.DETECTIONS, E.BASELINE, E.RGB, E.TILE_MOSAIC} <= set(serial)
    for entity in serial:
        if entity.startswith(E.TIMINGS) or entity == "/__properties":
            continue  # times (and the start time) differ from run to run; everything shown does not
        a, b = sorted(serial[entity], key=repr), sorted(overlapped[entity], key=repr)
        assert a == b, entity


def test_run_frames_reports_a_bad_frame_and_goes_on():
    ds = Dataset(SAMPLE_DIR)
    pipeline = Pipeline(Params().update({"detector.baseline": False}))

    def read(i):
        if i == 1:
            raise DatasetError("frame 1: corrupt")
        return ds[i]

    for overlap in (False, True):
        runs = list(run_frames(pipeline, read, [0, 1, 2], overlap=overlap, errors=(DatasetError,)))
        assert [r.index for r in runs] == [0, 1, 2]
        assert runs[1].result is None and "corrupt" in str(runs[1].error)
        assert runs[0].result.frame.index == 0 and runs[2].result.frame.index == 2
        with pytest.raises(DatasetError):
            list(run_frames(pipeline, read, [0, 1, 2], overlap=overlap))


# ------------------------------------------------------------------------------ live replay
class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


def test_replay_drops_what_a_slow_reader_misses_and_counts_every_frame():
    clock = FakeClock()
    ds = Dataset(SAMPLE_DIR)
    camera = ReplayCamera(ds, fps=30, clock=clock, sleep=clock.sleep)
    camera.grab()
    for _ in range(20):  # a reader at 10 frames/s: two of every three frames go
        clock.now += 0.1
        camera.grab()
    assert camera.kept == 21 and camera.dropped == 40
    arrived = camera.arrived() + 1
    assert camera.kept + camera.dropped == arrived == 61


def test_replay_makes_a_fast_reader_wait_for_the_next_frame():
    clock = FakeClock()
    camera = ReplayCamera(Dataset(SAMPLE_DIR), fps=30, clock=clock, sleep=clock.sleep)
    t0 = clock.now
    rgb, depth = camera.grab()
    for _ in range(29):
        camera.grab()
    assert camera.dropped == 0 and camera.kept == 30
    assert clock.now - t0 == pytest.approx(29 / 30)
    assert rgb.shape[:2] == depth.shape  # the recording's own frames


def test_replay_source_through_open_source_and_its_errors():
    source = open_source(f"replay:{SAMPLE_DIR}", replay_fps=60)
    assert source.dropped == 0 and "60 frames/s" in source.describe()[0]
    assert source[0].rgb.shape == (720, 1280, 3)
    source.close()
    with pytest.raises(ParamError, match="--replay-fps"):
        open_source(str(SAMPLE_DIR), replay_fps=30)
    with pytest.raises(ParamError, match="--replay-fps 0"):
        open_source(f"replay:{SAMPLE_DIR}", replay_fps=0)


def test_a_run_on_a_slow_replay_logs_its_drops(tmp_path, read_recording):
    clock = FakeClock()
    source = replay_source(Dataset(SAMPLE_DIR), fps=30, clock=clock, sleep=clock.sleep)
    pipeline = Pipeline(Params().update({"detector.baseline": False}))
    real_run = pipeline.run

    def slow_run(frame, *args, **kwargs):  # each frame run lets 1.5 camera frames arrive
        clock.now += 0.05
        return real_run(frame, *args, **kwargs)

    pipeline.run = slow_run
    recording = open_recording("test-replay", save=tmp_path / "replay.rrd")
    stats = record(recording.rec, source, range(4), pipeline, progress=False, overlap=False, layout=None)
    recording.close()
    assert stats.frames == 4 and stats.camera_dropped > 0
    rows, _ = read_recording(tmp_path / "replay.rrd")
    series = [row["Scalars:scalars"] for _, row in rows[E.DROPPED]]
    assert len(series) == 4 and series[-1] == [float(stats.camera_dropped)]
    warnings = [text for _, row in rows[E.RUN_LOG] for text in row.get("TextLog:text") or [] if "dropped" in text]
    assert warnings and warnings[-1].endswith(f"({stats.camera_dropped} so far)")
    assert "dropped by the camera" in stats.live_line()


def test_the_app_status_and_recording_count_a_live_sources_drops(tmp_path, read_recording):
    from hazviz.viz.app.worker import AppWorker
    from hazviz.viz.recording.sink import RerunSink

    clock = FakeClock()
    source = replay_source(Dataset(SAMPLE_DIR), fps=30, clock=clock, sleep=clock.sleep)
    sink = RerunSink.on(open_recording("test-app-replay", save=tmp_path / "app.rrd"), source)
    worker = AppWorker(source, Params().update({"detector.baseline": False}), sinks=(sink,),
                       pipeline=Pipeline(Params().update({"detector.baseline": False})))
    worker.process_pending()
    for _ in range(2):
        clock.now += 0.2  # the user looked for 0.2 s: six frames arrived, five never shown
        worker.set_frame(worker.frame + 1)
        worker.process_pending()
    assert worker.status.dropped == source.dropped == 10
    assert "live: 10 frames dropped by the camera" in worker.status.markdown()
    sink.close()
    rows, _ = read_recording(tmp_path / "app.rrd")
    assert [row["Scalars:scalars"] for _, row in rows[E.DROPPED]][-1] == [10.0]
