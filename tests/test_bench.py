"""hazviz bench: the JSON report on two frames of the bundled sample, with the shipped model."""

import json

import pytest

from hazviz.cli import main

STAGE_KEYS = {"cloud", "planes", "views", "tiles", "warps", "detector", "merge", "logging"}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    assert main(["bench", "--frames", "2", "--repeat", "1", "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_report_has_the_documented_schema(report):
    assert report["frames"] == 2
    assert set(report["stages_ms"]) == STAGE_KEYS
    for stage in report["stages_ms"].values():
        assert set(stage) == {"p50", "p95"} and 0 <= stage["p50"] <= stage["p95"]
    for key in ("rectify_ms_p50", "end_to_end_ms_p50", "tiles_p50", "peak_rss_mb", "speedup_rectify", "speedup_end_to_end"):
        assert isinstance(report[key], (int, float)) and report[key] > 0, key
    assert set(report["paper_faithful"]) >= {"rectify_ms_p50", "end_to_end_ms_p50"}


def test_figures_are_consistent(report):
    stages = report["stages_ms"]
    # rectify is the sum of its stages per frame, so its median lies within the sum of the stage extremes
    assert report["rectify_ms_p50"] <= sum(stages[s]["p95"] for s in ("cloud", "planes", "views", "tiles", "warps")) + 1e-6
    assert report["end_to_end_ms_p50"] >= report["rectify_ms_p50"]
    pf = report["paper_faithful"]
    assert report["speedup_rectify"] == pytest.approx(pf["rectify_ms_p50"] / report["rectify_ms_p50"], rel=0.01)
    det = report["detector"]
    assert det["per_tile_single_ms"]["p50"] > 0 and det["raw_image_ms"]["p50"] > 0
    assert set(report["app_latency_ms"]) and all(v["p50"] > 0 for v in report["app_latency_ms"].values())


def test_missing_model_is_one_clear_error(tmp_path, capsys):
    assert main(["bench", "--frames", "1", "--model", str(tmp_path / "nope.onnx")]) == 2
    assert "nope.onnx" in capsys.readouterr().err
