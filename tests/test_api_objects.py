"""The public objects print, index and name things as their neighbours' do (Open3D, Ultralytics,
rerun): short reprs, Ultralytics-style detections with names, clear index errors, ``None`` for
rerun's current recording, the package's metadata."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hazviz
from hazviz.data.frame import Intrinsics
from hazviz.detect.loading import load_detector_for
from hazviz.params import DetectorParams, Params

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sample():
    return hazviz.open_source()


@pytest.fixture(scope="module")
def detector():
    return load_detector_for(DetectorParams())


@pytest.fixture(scope="module")
def result(sample, detector):
    return hazviz.Pipeline(detector=detector).run(sample[7])


def test_every_public_object_prints_in_one_short_line(sample, detector, result):
    from hazviz.data.sources.live import LiveSource

    live = LiveSource(Intrinsics(640, 480, np.eye(3), 1000.0),
                      lambda: (np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.float32)))
    objects = [sample, sample[7], detector, hazviz.Pipeline(), hazviz.Pipeline(detector=detector),
               hazviz.Pipeline(Params.load("paper"), detector=hazviz.load_detector_for), result,
               result.detections, result.baseline, hazviz.Detections.empty(), Params(), Params.load("paper"), live,
               result.cloud, result.planes, result.planes.planes[0], result.tiles, result.tiles.tiles[0],
               result.views[0], result.regions]
    for obj in objects:
        text = repr(obj)
        assert len(text) < 200 and "\n" not in text and "array(" not in text and " at 0x" not in text, text
    assert repr(sample) == "Dataset('hazmat_sample', 18 frames, 1280×720)"
    assert repr(sample[7]) == f"Frame(7, '000007', 1280×720, {len(sample[7].gt_classes)} signs, from 'hazmat_sample')"
    assert repr(detector) == "OnnxDetector('hazmat_centernet.onnx', xyxy_score_class, dynamic input, 13 classes, cpu)"
    assert repr(hazviz.Pipeline(detector=detector)) == f"Pipeline(detector={detector!r}, params: defaults)"
    assert repr(hazviz.Pipeline(detector=hazviz.load_detector_for)) == \
        "Pipeline(detector=load_detector_for, params: defaults)"
    kept, tiles, dets = len(result.planes.accepted), len(result.tiles), len(result.detections)
    ms = sum(result.timings_ms.values())
    assert repr(result) == (f"FrameResult({kept} plane{'s' * (kept != 1)}, {tiles} tiles, {dets} detections, "
                            f"{len(result.baseline)} baseline; {ms:.1f} ms)")
    assert dets > 3 and re.fullmatch(r"Detections\(\d+: [a-z-]+ 0\.\d\d, [a-z-]+ 0\.\d\d, [a-z-]+ 0\.\d\d, "
                                     r"\.\.\. \d+ more\)", repr(result.detections)), repr(result.detections)
    assert repr(Params()) == "Params(defaults)"
    assert repr(Params().replace(tiles__overlap=0.25)) == "Params(tiles.overlap=0.25)"
    assert repr(live) == "LiveSource('realsense', 0 frames so far, 640×480)"
    assert repr(result.cloud) == f"Cloud({len(result.cloud)} points, stride {result.cloud.stride})"
    assert repr(result.planes).startswith(f"PlaneSet({kept} of {len(result.planes.planes)} planes kept, up from ")
    assert repr(result.tiles).startswith(f"TileSet({tiles} of {result.tiles.requested} tiles, 320×320")


def test_detections_carry_the_detectors_names_ultralytics_style(result, detector):
    dets = result.detections
    assert len(dets) and dets.names == detector.class_names
    assert dets.xyxy is dets.boxes and dets.conf is dets.scores and dets.cls is dets.classes
    assert [dets.names[int(c)] for c in dets.cls] == [r["name"] for r in dets.to_records()]
    for d in (result.baseline, *result.tile_detections):
        assert d.names == detector.class_names
    top = dets.above(0.8)
    assert top.names == dets.names and len(top) < len(dets) or dets.scores.min() >= 0.8
    # the detector's own output is named too
    assert detector.detect([np.zeros((64, 64, 3), np.uint8)], 0.3, 0.5)[0].names == detector.class_names

    record = dets.to_records()[0]
    x0, y0, x1, y1 = dets.boxes[0]
    assert record == {"name": detector.class_names[int(dets.classes[0])], "class": int(dets.classes[0]),
                      "confidence": round(float(dets.scores[0]), 5),
                      "box": {"x1": round(float(x0), 2), "y1": round(float(y0), 2), "x2": round(float(x1), 2),
                              "y2": round(float(y1), 2)}, "tile": int(dets.tiles[0])}
    coco = dets.to_coco(42)
    assert len(coco) == len(dets) and coco[0]["image_id"] == 42 and coco[0]["category_id"] == int(dets.classes[0])
    np.testing.assert_allclose(coco[0]["bbox"], [x0, y0, x1 - x0, y1 - y0], atol=0.01)
    from hazviz.eval.coco import detections_to_results

    assert detections_to_results(42, dets) == coco
    assert hazviz.Detections.empty().to_records() == [] and hazviz.Detections.empty().names == {}


def test_frames_are_picked_by_position_or_stem_with_clear_errors(sample):
    assert sample["000003"].index == 3 and sample[-1].stem == "000017" and sample[np.int64(2)].index == 2
    with pytest.raises(KeyError, match=r"hazmat_sample: no frame 'nope' \(its 18 frames are 000000 \.\. 000017"):
        sample["nope"]
    with pytest.raises(TypeError, match=r"by position \(an int\) or by stem \(a str\), not by float 2\.5"):
        sample[2.5]
    with pytest.raises(IndexError, match=r"frame 18 out of range: .*hazmat_sample has 18 frames"):
        sample[18]


def test_frame_size_is_width_height_while_arrays_are_height_width(sample):
    frame = sample[0]
    assert frame.size == (frame.width, frame.height) == (1280, 720)
    assert frame.rgb.shape[:2] == frame.depth.shape == (frame.height, frame.width)
    assert "(H, W)" in type(frame).size.__doc__ and "(width, height)" in type(frame).size.__doc__


def test_log_frame_with_none_logs_to_rerun_current_recording(tmp_path, result, read_recording):
    import rerun as rr

    from hazviz.viz.recording.paths import timing_path

    rec = hazviz.new_stream("current")
    rec.save(str(tmp_path / "current.rrd"))
    rr.set_thread_local_data_recording(rec)
    try:
        hazviz.log_static(None, {1: "explosive"})
        first = hazviz.log_frame(None, result)
        again = hazviz.log_frame(None, result, frame_time=99)
    finally:
        rr.set_thread_local_data_recording(None)
        rec.flush()
        rec.disconnect()
    assert isinstance(first, float) and first > 0 and again > 0
    rows, _ = read_recording(tmp_path / "current.rrd")
    logged = {frame for frame, _ in rows[timing_path("logging")]}
    assert logged == {None, result.frame.index, 99}  # None: the series style log_static wrote
    assert "Returns:" in hazviz.log_frame.__doc__ and "milliseconds" in hazviz.log_frame.__doc__


def test_log_frame_with_none_and_no_recording_says_what_to_do():
    code = ("import hazviz\n"
            "from hazviz.errors import RecordingError\n"
            "try:\n    hazviz.log_frame(None, None)\n"
            "except RecordingError as exc:\n    print(exc)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "no current rerun recording to log to: call rr.init('hazviz', spawn=True)" in proc.stdout


def test_package_metadata_typing_marker_and_public_dir():
    import hazviz.cli  # noqa: F401  submodules imported must not show in dir(hazviz)
    import hazviz.pipeline  # noqa: F401

    assert dir(hazviz) == sorted(hazviz.__all__)
    assert "cli" not in dir(hazviz) and "importlib" not in dir(hazviz)
    from importlib import metadata

    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert hazviz.__version__ == metadata.version("hazviz") == re.search(r'(?m)^version = "(.+)"', pyproject).group(1)
    assert '__version__ = "' not in (ROOT / "hazviz" / "__init__.py").read_text(encoding="utf-8")
    assert (ROOT / "hazviz" / "py.typed").is_file()
    assert re.search(r'(?m)^hazviz = \[.*"py\.typed"', pyproject)  # shipped as package data
