"""hazviz bench: the JSON report on two frames of the bundled sample, with the shipped model."""

import json

import numpy as np
import pytest

from app_scene import write_dataset
from hazviz.bench import measure_latency
from hazviz.cli import main
from hazviz.data.sources.folder import Dataset
from hazviz.params import Params
from hazviz.pipeline import Pipeline

STAGE_KEYS = {"cloud", "planes", "view", "tiles", "warp", "detector", "merge", "logging"}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    assert main(["bench", "--count", "2", "--repeat", "1", "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_report_has_the_documented_schema(report, check_provenance):
    from hazviz.detect.onnx import DEFAULT_MODEL

    check_provenance(report, DEFAULT_MODEL)
    assert report["frames"] == 2
    assert set(report["stages_ms"]) == STAGE_KEYS
    for stage in report["stages_ms"].values():
        assert set(stage) == {"p50", "p95"} and 0 <= stage["p50"] <= stage["p95"]
    for key in ("rectify_ms_p50", "end_to_end_ms_p50", "end_to_end_ms_p95", "logging_ms_p50", "throughput_fps",
                "tiles_p50", "peak_rss_mb", "speedup_rectify", "speedup_end_to_end"):
        assert isinstance(report[key], (int, float)) and report[key] > 0, key
    assert set(report["paper_faithful"]) >= {"rectify_ms_p50", "end_to_end_ms_p50"}


def test_figures_are_consistent(report):
    stages = report["stages_ms"]
    # two samples per stage: each median is the mean, so the stage medians add up to the totals'
    rectify = ("cloud", "planes", "view", "tiles", "warp")
    assert report["rectify_ms_p50"] == pytest.approx(sum(stages[s]["p50"] for s in rectify), abs=0.01)
    assert report["end_to_end_ms_p50"] == pytest.approx(
        sum(stages[s]["p50"] for s in (*rectify, "detector", "merge")), abs=0.01)
    assert report["end_to_end_ms_p50"] <= report["end_to_end_ms_p95"]
    assert report["rectify_ms_p50"] < report["end_to_end_ms_p50"]
    assert report["logging_ms_p50"] == stages["logging"]["p50"]
    pf = report["paper_faithful"]
    assert report["speedup_rectify"] == pytest.approx(pf["rectify_ms_p50"] / report["rectify_ms_p50"], rel=0.01)
    assert report["speedup_end_to_end"] == pytest.approx(pf["end_to_end_ms_p50"] / report["end_to_end_ms_p50"], rel=0.01)
    tp = report["throughput"]
    assert report["throughput_fps"] == max(tp["serial"], tp["overlapped"]) and tp["frames"] == 2
    assert min(tp["serial"], tp["overlapped"]) > 0  # timed apart from the stages: no ratio to them holds under load
    det = report["detector"]
    assert det["per_tile_single_ms"]["p50"] > 0 and det["raw_image_ms"]["p50"] > 0
    # dense by default: the regions hold fewer pixels than the overlapping tiles
    assert det["dense_frame_ms"]["p50"] > 0 and 0 < det["dense_pixels"] < det["tile_pixels"]
    assert set(report["app_latency_ms"]) and all(v["p50"] > 0 for v in report["app_latency_ms"].values())


def test_counts_are_counts_and_frames_a_slice(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["bench", "--count", "-3"])
    assert exit_.value.code == 2 and "--count" in capsys.readouterr().err
    assert main(["bench", "--count", "1", "--frames", "40:", "--no-detector"]) == 1  # 18 frames: none selected
    assert "--frames '40:' selects no frame" in capsys.readouterr().err


def test_missing_model_is_one_clear_error(tmp_path, capsys):
    assert main(["bench", "--count", "1", "--model", str(tmp_path / "nope.onnx")]) == 1  # a user error, not argparse's usage error 2
    assert "nope.onnx" in capsys.readouterr().err


def test_tile_counts_are_the_pipelines(report):
    dataset = Dataset()
    frames = np.linspace(0, len(dataset) - 1, 2).round().astype(int)  # the frames bench spreads over
    tiles = [len(Pipeline(Params()).run(dataset[int(i)]).tiles) for i in frames]
    assert report["tiles_p50"] == float(np.median(tiles)) > 0
    paper = Params.load("paper")
    paper_tiles = [len(Pipeline(paper).run(dataset[int(i)]).tiles) for i in frames]
    assert report["paper_faithful"]["tiles_p50"] == float(np.median(paper_tiles))


def test_measure_latency_reports_what_reran(tmp_path):
    dataset = Dataset(write_dataset(tmp_path / "ds"))
    out = measure_latency(dataset, changes={"tiles.overlap": [0.25, 0.5]}, repeats=3)
    stats = out["tiles.overlap"]
    assert stats["n"] == 3 and 0 < stats["p50"] <= stats["p95"]
    assert "tiles" in stats["stages"] and "planes" not in stats["stages"]
