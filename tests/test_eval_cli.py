"""The eval and sweep runners end to end: a synthetic RGB-D dataset with a colour-threshold
detector (known answers through every mode), the JSON schema, and ``hazviz eval`` on the bundled
sample with the shipped model."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from hazviz.data.sources.folder import SAMPLE_DIR, write_intrinsics
from hazviz.errors import ParamError
from hazviz.detect import Detections
from hazviz.eval.cli import evaluate_dataset, results_path
from hazviz.eval.sweep import parse_grid, resolve_key, sweep
from hazviz.eval.coco import METRICS
from hazviz.eval.errors import THRESHOLD_METRICS
from hazviz.eval.modes import MODE_NAMES as MODES, parse_modes
from hazviz.params import Params

W, H, F = 320, 240, 300.0
ANGLES = (-60, 0, 60)


class RedBoxDetector:
    """Finds saturated red blobs: a real (if trivial) detector whose right answers are known."""

    input_size = (320, 320)
    class_names = {1: "explosive"}
    path = "red-box-detector"

    def __init__(self):
        self.calls = 0

    def detect(self, images, confidence, nms_iou):
        self.calls += 1
        out = []
        for img in images:
            mask = ((img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] < 90)).astype(np.uint8)
            n, _, stats, _ = cv2.connectedComponentsWithStats(mask)
            boxes = [[x, y, x + w, y + h] for x, y, w, h, area in stats[1:] if area >= 30]
            k = len(boxes)
            b = np.array(boxes, np.float32).reshape(-1, 4)
            out.append(Detections(boxes=b, scores=np.full(k, 0.9, np.float32), classes=np.ones(k, np.int64),
                                  quads=np.zeros((k, 4, 2), np.float32), tiles=np.full(k, -1, np.int64)))
        return out


def wall_depth(yaw_deg: float, distance: float = 1.4) -> np.ndarray:
    """(H, W) metres of a wall through (0, 0, distance) whose normal is yawed by ``yaw_deg``."""
    a = np.deg2rad(yaw_deg)
    n = np.array([np.sin(a), 0.0, np.cos(a)])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - W / 2) / F, (v - H / 2) / F, np.ones_like(u, float)], -1)
    return (distance * n[2]) / (rays @ n)


@pytest.fixture(scope="module")
def red_dataset(tmp_path_factory) -> Path:
    return make_red_dataset(tmp_path_factory.mktemp("red"))


def make_red_dataset(root: Path) -> Path:
    """Six frames (three angles, two distances), one or two red diamonds each; frame 5 has none drawn.

    The diamonds are drawn in the image, not on the wall, so they stay diamonds only roughly in
    the rectified views; their box is still found with IoU well above 0.5 in every mode."""
    (root / "color").mkdir()
    (root / "depth").mkdir()
    write_intrinsics(root / "camera_intrinsic.json", W, H, np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]]))
    images, anns = [], []
    for i, (angle, dist) in enumerate([(a, d) for a in ANGLES for d in (1.25, 2.0)]):
        rgb = np.full((H, W, 3), 200, np.uint8)
        rgb[::8] = 150  # some texture
        boxes = [(60 + 10 * i, 70, 26, 26)] + ([(200, 130, 22, 22)] if i % 2 else [])
        for j, (x, y, w, h) in enumerate(boxes):
            # a diamond placard: tips at the box's edge midpoints, clockwise from the top
            tips = np.array([[x + w / 2, y], [x + w, y + h / 2], [x + w / 2, y + h], [x, y + h / 2]])
            if i != 5:
                cv2.fillConvexPoly(rgb, np.round(tips).astype(np.int32), (230, 20, 20))
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": 1, "bbox": [x, y, w, h],
                         "area": w * h, "iscrowd": 0, "segmentation": [tips.reshape(-1).tolist()]})
        cv2.imwrite(str(root / "color" / f"{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / "depth" / f"{i:06d}.png"), (wall_depth(angle) * 1000).astype(np.uint16))
        images.append({"id": i + 1, "file_name": f"color/{i:06d}.png", "width": W, "height": H,
                       "angle_deg": angle, "distance_m": dist, "background": "plain", "layout": "grid", "seed": i})
    cats = [{"id": 1, "name": "explosive", "supercategory": "hazmat"}]
    (root / "annotations.json").write_text(json.dumps({"images": images, "annotations": anns, "categories": cats}))
    return root


def check_schema(report: dict, modes: list[str]) -> None:
    """The report's JSON schema: provenance, then the paper's four metrics plus R50/R30, and
    precision, recall and F1 at the display confidence."""
    assert set(report) == {"hazviz_version", "created", "python", "model", "model_sha256", "params", "dataset",
                           "frames", "modes", "ground_truth", "score_floor"}
    assert report["ground_truth"] is True and report["score_floor"] == Params.from_dict(report["params"]).detector.score_floor
    assert isinstance(report["dataset"], str) and isinstance(report["frames"], int) and isinstance(report["model"], str)
    assert report["params"] == Params.from_dict(report["params"]).to_dict()  # nested Params.to_dict()
    assert set(report["params"]) == {"cloud", "planes", "view", "tiles", "detector", "merge"}
    assert list(report["modes"]) == [m.replace("-", "_") for m in modes]
    for mode in report["modes"].values():
        assert set(mode) == {"overall", "by", "ms_per_frame"}
        assert set(mode["overall"]) == set(METRICS) | set(THRESHOLD_METRICS) >= {"AP", "AP50", "AP75", "AR", "P", "R", "F1"}
        assert isinstance(mode["ms_per_frame"], float) and mode["ms_per_frame"] > 0
        for key, values in mode["by"].items():
            assert isinstance(key, str)
            for value, metrics in values.items():
                assert isinstance(value, str) and set(metrics) == set(METRICS) | set(THRESHOLD_METRICS)
    json.dumps(report)  # serialisable as is


def test_every_mode_scores_the_red_boxes(red_dataset):
    report, results = evaluate_dataset(red_dataset, Params(), MODES, frames=range(5), progress=False,
                                       detector=RedBoxDetector())
    check_schema(report, list(MODES))
    assert report["frames"] == 5 and report["model"] == "red-box-detector"
    for key in ("baseline", "baseline_tiled", "rectified"):
        m = report["modes"][key]
        assert m["overall"]["AP50"] == pytest.approx(1.0), key
        assert list(m["by"]["angle_deg"]) == ["-60", "0", "60"]
        assert list(m["by"]["distance_m"]) == ["1.25", "2.0"]
        assert {r["image_id"] for r in results[key]} == {1, 2, 3, 4, 5}


def test_missed_frame_lowers_its_groups_only(red_dataset):
    report, _ = evaluate_dataset(red_dataset, Params(), ["baseline"], progress=False, detector=RedBoxDetector())
    by = report["modes"]["baseline"]["by"]
    assert report["frames"] == 6
    assert by["angle_deg"]["-60"]["AP50"] == pytest.approx(1.0) and by["angle_deg"]["0"]["AP50"] == pytest.approx(1.0)
    # frame 5 (angle 60, 2.0 m) has two signs and no red pixels: 1 of 3 found at 60 degrees
    assert by["angle_deg"]["60"]["R50"] == pytest.approx(1 / 3, abs=1e-6)
    assert by["distance_m"]["1.25"]["AP50"] == pytest.approx(1.0)
    assert by["distance_m"]["2.0"]["AP50"] < 1.0


def test_sweep_runs_every_point(red_dataset):
    keys, points = parse_grid(["view.virtual_distance=1.2,1.6 tile_overlap=0.25,0.5"], Params())
    assert keys == ["view.virtual_distance", "tiles.overlap"] and len(points) == 4
    det = RedBoxDetector()
    runs = sweep(red_dataset, Params(), keys, points, ["rectified"], frames=[0, 2], progress=False, detector=det)
    assert [r["point"] for r in runs] == points
    for run in runs:
        assert run["modes"]["rectified"]["overall"]["AP50"] == pytest.approx(1.0)


def test_grid_and_argument_parsing():
    assert resolve_key("virtual_distance") == "view.virtual_distance"
    assert resolve_key("tiles.overlap") == "tiles.overlap" == resolve_key("tile_overlap")
    assert resolve_key("merge.iou") == "merge.iou" == resolve_key("iou")
    with pytest.raises(ParamError, match="unknown parameter"):
        resolve_key("no_such_thing")
    with pytest.raises(ParamError, match="above the maximum"):
        parse_grid(["tiles.overlap=0.5,0.95"], Params())
    with pytest.raises(ParamError, match="one model"):
        parse_grid(["detector.model=a.onnx,b.onnx"], Params())
    assert parse_modes("all") == list(MODES) and parse_modes("rectified,baseline") == ["baseline", "rectified"]
    with pytest.raises(ParamError):
        parse_modes("warped")
    assert results_path("out/paper.json", "rectified") == Path("out/paper.rectified.results.json")


def test_eval_without_ground_truth_reports_what_it_can_measure(red_dataset, tmp_path, capsys):
    """A recording without annotations: detections per frame by class and score, planes and tiles per
    frame; no AP, and no refusal. A sweep, which compares AP, refuses it."""
    import shutil

    from hazviz.cli import main

    bare = tmp_path / "bare"
    shutil.copytree(red_dataset, bare)
    (bare / "annotations.json").unlink()
    report, results = evaluate_dataset(bare, Params(), MODES, progress=False, detector=RedBoxDetector())
    assert report["ground_truth"] is False and report["frames"] == 6
    baseline = report["modes"]["baseline"]
    # frames 0-4 hold 1, 2, 1, 2, 1 red diamonds (frame 5 none), each found at score 0.9
    assert baseline["detections"] == 7 and baseline["per_frame"] == pytest.approx(7 / 6, abs=1e-3)
    assert baseline["frames_with_detections"] == 5
    assert baseline["by_class"] == {"explosive": {"detections": 7, "per_frame": pytest.approx(7 / 6, abs=1e-3),
                                                  "median_score": 0.9, "max_score": 0.9, "at_floor": 7}}
    assert baseline["score_histogram"]["counts"][-1] == 7 and sum(baseline["score_histogram"]["counts"]) == 7
    rectified = report["modes"]["rectified"]
    # every frame finds its wall; frame 5 is bare wall, whose tiles are skipped as blank
    assert rectified["planes_per_frame"]["min"] >= 1 and rectified["tiles_per_frame"]["max"] >= 1
    assert rectified["frames_without_plane"] == 0
    assert {r["image_id"] for r in results["baseline"]} == {0, 1, 2, 3, 4}  # frame indices
    # the command: tables, JSON, CSV and a plot, exit status 0
    model = constant_onnx(tmp_path / "constant.onnx")
    out = tmp_path / "bare.json"
    assert main(["eval", str(bare), "--model", str(model), "--workers", "1", "--quiet", "--json", str(out),
                 "--csv", str(tmp_path / "bare.csv"), "--plot", str(tmp_path / "bare.png"), "--diagnose"]) == 0
    printed = capsys.readouterr()
    assert "No ground truth: no AP" in printed.out and "By class:" in printed.out
    assert "no ground truth" in printed.err
    assert json.loads(out.read_text())["ground_truth"] is False
    assert (tmp_path / "bare.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "bare.csv").read_text().startswith("mode,class,detections")
    assert main(["sweep", str(bare), "--grid", "tiles.overlap=0.25,0.5", "--quiet"]) == 1
    assert "sweep needs COCO ground truth" in capsys.readouterr().err


SAMPLE_READY = (SAMPLE_DIR / "annotations.json").is_file() and (
    Path(__file__).resolve().parent.parent / "hazviz" / "detect" / "models" / "hazmat_centernet.onnx").is_file()


@pytest.mark.skipif(not SAMPLE_READY, reason="bundled sample or shipped model not built yet")
def test_hazviz_eval_on_the_bundled_sample(tmp_path, capsys):
    """The README's command on a few frames, two workers: JSON, results files, CSV and plot."""
    from hazviz.cli import main

    out = tmp_path / "sample.json"
    rc = main(["eval", str(SAMPLE_DIR), "--frames", "0:4", "--workers", "2", "--quiet", "--json", str(out),
               "--csv", str(tmp_path / "sample.csv"), "--plot", str(tmp_path / "sample.png")])
    assert rc == 0
    report = json.loads(out.read_text())
    check_schema(report, list(MODES))
    assert report["frames"] == 4 and report["model"].endswith("hazmat_centernet.onnx")
    for key in ("baseline", "baseline_tiled", "rectified"):
        res = json.loads(results_path(out, key).read_text())
        assert isinstance(res, list) and all(set(r) == {"image_id", "category_id", "bbox", "score"} for r in res)
    assert (tmp_path / "sample.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "sample.csv").read_text().startswith("mode,group,value,AP")
    printed = capsys.readouterr().out
    assert "ours (rectified)" in printed and "baseline-tiled" in printed


def constant_onnx(path: Path) -> Path:
    """A real ONNX model (onnxruntime runs it) that reports one fixed box in every 320² input."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    out = np.array([[[100, 100, 180, 180, 0.8, 0]]], np.float32)  # x0, y0, x1, y1, score, class index
    nodes = [helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
             helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
             helper.make_node("Add", ["const", "nothing"], ["output0"])]
    graph = helper.make_graph(nodes, "constant", [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 320, 320])],
                              [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))],
                              [numpy_helper.from_array(out, "const"), numpy_helper.from_array(np.zeros((), np.float32), "zero")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    model.metadata_props.add(key="names", value=repr({0: "explosive"}))
    model.metadata_props.add(key="layout", value="xyxy_score_class")
    onnx.save(model, str(path))
    return path


def test_parallel_workers_match_one_process_and_log_to_rerun(red_dataset, tmp_path, capsys):
    """Two spawned workers with the model loaded from disk give the same results as one process;
    --log writes a recording that rerun's own reader opens."""
    from rerun.chunk import RrdReader

    from hazviz.cli import main
    from hazviz.viz.recording import paths as E

    model = constant_onnx(tmp_path / "constant.onnx")
    outs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}.json"
        args = ["eval", str(red_dataset), "--model", str(model), "--workers", str(workers), "--quiet", "--json", str(out)]
        if workers == 1:
            args += ["--log", str(tmp_path / "eval.rrd")]
        assert main(args) == 0
        outs[workers] = out
    for key in ("baseline", "baseline_tiled", "rectified"):
        one = json.loads(results_path(outs[1], key).read_text())
        two = json.loads(results_path(outs[2], key).read_text())
        assert one == two and len(one) >= 6, key
    r1, r2 = (json.loads(outs[w].read_text()) for w in (1, 2))
    assert r1["model"] == str(model)
    assert {k: v["by"] for k, v in r1["modes"].items()} == {k: v["by"] for k, v in r2["modes"].items()}
    reader = RrdReader(str(tmp_path / "eval.rrd"))
    assert [e.application_id for e in reader.recordings()] == ["hazviz"]
    assert reader.blueprints()  # the layout of hazviz run
    paths = set(reader.store().schema().entity_paths())
    # the entities of hazviz run, plus the plot; the report joins the method description
    assert {E.RGB, E.GT, E.DETECTIONS, E.BASELINE, E.TILE_DETECTIONS, E.DESCRIPTION, "/eval/plot"} <= paths
    assert not {p for p in paths if p.startswith("/eval/") and p != "/eval/plot"}
    # The viewer shows the static value with the newest row id, whatever the chunks and their order.
    versions = sorted((row_id, texts[0])
                      for batch in (chunk.to_record_batch() for chunk in reader.stream()
                                    if chunk.entity_path == E.DESCRIPTION)
                      if "TextDocument:text" in batch.schema.names
                      for row_id, texts in zip(batch.column("rerun.controls.RowId").to_pylist(),
                                               batch.column("TextDocument:text").to_pylist()))
    shown = versions[-1][1]
    assert "# Evaluation" in shown and "paper ours (rectified)" in shown
    assert (tmp_path / "eval.png").is_file()


def test_a_bad_model_stops_the_workers_with_one_line(red_dataset, tmp_path, capsys):
    from hazviz.cli import main

    assert main(["eval", str(red_dataset), "--model", str(tmp_path / "missing.onnx"), "--workers", "2", "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hazviz eval: error: model ") and "missing.onnx" in err[-1]


def test_diagnosis_follows_each_sign_through_the_stages(red_dataset):
    from hazviz.eval.diagnose import summarize

    # the structure skip off: every sign keeps its whole tile, so the detector stage is reached
    _, results = evaluate_dataset(red_dataset, Params().replace(tiles__min_structure=0.0), ["rectified"],
                                  progress=False, detector=RedBoxDetector(), diagnose=True)
    records = results["diagnosis"]
    assert len(records) == 9  # every GT sign of the six frames
    for r in records:
        assert r["plane"] is not None and r["yaw_error_deg"] < 3 and r["virtual_width_px"] > 20
        assert r["whole_tiles"] >= 1
    found = [r for r in records if r["image_id"] != 6]
    assert all(r["cause"] == "found" and r["tile_iou"] >= 0.5 for r in found)
    lost = [r for r in records if r["image_id"] == 6]  # painted over: the detector sees nothing
    assert len(lost) == 2 and all(r["cause"] in ("detector", "scale") and r["tile_iou"] == 0 for r in lost)
    rows = {row["angle_deg"]: row for row in summarize(records)}
    assert rows[0]["R50"] == 1.0 and rows[60]["signs"] == 3 and rows[60]["R50"] == pytest.approx(1 / 3, abs=1e-3)
    # with the default budget the painted-over signs' tiles hold no structure: skipped as blank, and said so
    _, results = evaluate_dataset(red_dataset, Params(), ["rectified"], progress=False, detector=RedBoxDetector(),
                                  diagnose=True)
    lost = [r for r in results["diagnosis"] if r["image_id"] == 6]
    assert len(lost) == 2 and all(r["whole_tiles"] == 0 and r["skipped_as"] == "blank" for r in lost)
    assert all(r["cause"] == "found" for r in results["diagnosis"] if r["image_id"] != 6)
    assert {row["angle_deg"]: row for row in summarize(results["diagnosis"])}[60]["whole tile skipped"] == "2 blank"


def test_negative_frame_slices_reach_the_frames_option(tmp_path):
    """``--frames -1:`` is a slice, not an unknown option."""
    from hazviz.cli import build_parser, join_slice_values

    argv = join_slice_values(["eval", "--frames", "-1:", "--mode", "baseline"])
    assert argv == ["eval", "--frames=-1:", "--mode", "baseline"]
    assert build_parser(only="eval").parse_args(argv).frames == "-1:"


def test_eval_check_fails_when_a_target_is_missed_and_the_report_records_provenance(red_dataset, tmp_path, capsys,
                                                                                    check_provenance):
    from hazviz.cli import main
    from hazviz.eval.cli import TARGET_MISSED

    model = constant_onnx(tmp_path / "constant.onnx")  # one fixed box per image: misses the targets
    out = tmp_path / "r.json"
    args = ["eval", str(red_dataset), "--model", str(model), "--workers", "1", "--json", str(out)]
    assert main(args) == 0  # without --check the targets table only reports
    assert f"hazviz: wrote {out}" in capsys.readouterr().err
    assert main(["-q"] + args + ["--check"]) == TARGET_MISSED
    err = capsys.readouterr().err
    assert re.search(r"hazviz: error: \d target\(s\) not met", err) and "wrote" not in err and "eval:" not in err  # no bar
    check_provenance(json.loads(out.read_text()), model)


def test_sweep_defaults_to_the_bundled_sample_and_records_provenance(tmp_path, check_provenance):
    from hazviz.cli import main
    from hazviz.detect.onnx import DEFAULT_MODEL

    out = tmp_path / "sweep.json"
    rc = main(["sweep", "--grid", "tiles.overlap=0.25,0.5", "--frames", "0:1", "--workers", "1", "--quiet",
               "--json", str(out)])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["dataset"].endswith("hazmat_sample") and len(doc["runs"]) == 2
    check_provenance(doc, DEFAULT_MODEL)


def test_sweep_grid_suggests_the_closest_key(capsys):
    from hazviz.cli import main

    assert main(["sweep", "--grid", "tiles.overlapp=0.25", "--frames", "0:1"]) == 1
    assert "did you mean 'tiles.overlap'" in capsys.readouterr().err
