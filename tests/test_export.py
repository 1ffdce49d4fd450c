"""``hazviz export``: composed stills, an MP4 read back by OpenCV, and eval plots for slides."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hazviz.cli import main
from hazviz.data.frame import CLASS_NAMES
from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.errors import USER_ERROR_EXIT
from hazviz.detect.loading import load_detector_for
from hazviz.params import Params
from hazviz.pipeline import Pipeline
from hazviz.viz import style
from hazviz.viz.slides.compose import compose_frame
from hazviz.viz.outcomes import caption, judge


@pytest.fixture(scope="module")
def sample_results():
    ds = Dataset(SAMPLE_DIR)
    pipe = Pipeline(Params(), detector=load_detector_for)
    return [pipe.run(ds[i], outputs=("merge", "baseline")) for i in (4, 10)]


def test_the_caption_counts_baseline_and_ours_against_the_ground_truth(sample_results):
    for result in sample_results:
        outcomes = judge(result)
        frame = result.frame
        text = caption(result, outcomes)
        n = len(frame.gt_boxes)
        assert f"{float(frame.meta['angle_deg']):g}°" in text and f"{float(frame.meta['distance_m']):g} m" in text
        assert f"baseline {outcomes.baseline.hits}/{n}" in text and f"ours {outcomes.ours.hits}/{n}" in text
        # the counts are those of the matcher, and hits + misses = signs
        assert outcomes.ours.hits + int(outcomes.ours.missed.sum()) == n
        assert outcomes.baseline.hits + int(outcomes.baseline.missed.sum()) == n


def test_the_view_holding_the_signs_comes_first(sample_results):
    for result in sample_results:
        outcomes = judge(result)
        assert sorted(outcomes.view_order) == list(range(len(result.views)))
        first = outcomes.view_order[0]
        assert outcomes.view_signs[first] == max(outcomes.view_signs)
        assert outcomes.view_signs[first] > 0


def test_composed_frames_are_16_9_and_draw_outcomes_and_badges(sample_results):
    images = [compose_frame(r, dict(CLASS_NAMES), 720) for r in sample_results]
    assert {im.shape for im in images} == {(720, 1280, 3)}
    # the -60° frame: the baseline misses signs (yellow in the left panel), ours hits them (green, right)
    steep = images[1]
    w = steep.shape[1]
    left, middle, right = steep[:, :int(0.38 * w)], steep[:, int(0.4 * w):int(0.6 * w)], steep[:, int(0.62 * w):]

    def count(region, color):
        return int(np.all(region == np.array(color, np.uint8), axis=-1).sum())

    outcomes = judge(sample_results[1])
    assert outcomes.baseline.missed.sum() > outcomes.ours.missed.sum()
    assert count(left, style.MISSED) > 100
    assert count(right, style.HIT) > 100
    assert count(middle, style.HIT) == 0  # the rectified panel shows tiles, not outcomes
    # each raw panel carries its count badge, its stripe in the method's colour, at least 4 % of the height
    for region, color in ((left, style.BASELINE), (right, style.OURS)):
        rows = np.flatnonzero(np.all(region[:, :80] == np.array(color, np.uint8), axis=-1).any(1))
        assert len(rows) and rows.max() - rows.min() >= 0.04 * 720


def read_video(path):
    """(codec name, frame count, fps, size) of a video, by FFmpeg itself."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    frames = [np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3) for f in reader]
    return meta["codec"], frames, meta["fps"], meta["size"]


def test_export_writes_stills_and_an_h264_mp4_whose_frames_read_back(tmp_path, capsys):
    pytest.importorskip("imageio_ffmpeg", reason="the video extra (imageio-ffmpeg) writes H.264")
    video = tmp_path / "talk.mp4"
    assert main(["export", "--frames", "4:12:4", "--out", str(tmp_path / "stills"), "--video", str(video),
                 "--height", "360", "--fps", "5"]) == 0
    stills = sorted((tmp_path / "stills").glob("*.png"))
    assert [p.name for p in stills] == ["0004_000004.png", "0008_000008.png"]
    still = cv2.cvtColor(cv2.imread(str(stills[0])), cv2.COLOR_BGR2RGB)
    assert still.shape == (360, 640, 3)  # 16:9
    codec, frames, fps, size = read_video(video)
    assert codec.startswith("h264") and fps == pytest.approx(5.0)
    assert len(frames) == 2 and tuple(size) == (640, 360)
    assert not list(tmp_path.glob(".*partial*"))
    # the video frame is the still, up to the codec's loss
    assert np.abs(frames[0].astype(int) - still.astype(int)).mean() < 12


def test_export_writes_the_eval_plot_as_svg_and_png_at_the_dpi(tmp_path):
    report = {"dataset": "data/paper", "frames": 2, "modes": {
        "baseline": {"overall": {}, "by": {"angle_deg": {"0": {"AP50": 0.8}, "60": {"AP50": 0.1}}}},
        "rectified": {"overall": {}, "by": {"angle_deg": {"0": {"AP50": 0.93}, "60": {"AP50": 0.92}}}}}}
    path = tmp_path / "paper.json"
    path.write_text(json.dumps(report))
    assert main(["export", "--report", str(path), "--out", str(tmp_path), "--plot-format", "svg"]) == 0
    svg = (tmp_path / "paper_ap50_vs_angle.svg").read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    for dpi in (100, 200):
        assert main(["export", "--report", str(path), "--out", str(tmp_path / str(dpi)), "--dpi", str(dpi)]) == 0
    small = cv2.imread(str(tmp_path / "100" / "paper_ap50_vs_angle.png"))
    large = cv2.imread(str(tmp_path / "200" / "paper_ap50_vs_angle.png"))
    assert large.shape[0] == pytest.approx(2 * small.shape[0], abs=2)


def test_export_names_a_bad_report(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["export", "--report", str(bad), "--out", str(tmp_path)]) == USER_ERROR_EXIT
    err = capsys.readouterr().err
    assert "bad.json" in err and err.count("\n") == 1
