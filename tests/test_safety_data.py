"""Nothing is overwritten or lost, and bad input or a bad path gets one line and exit code 1."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from app_scene import write_dataset
from hazviz.cli import main
from hazviz.data.sources.folder import Dataset
from hazviz.errors import DatasetError, OutputError
from hazviz.safe_io import INCOMPLETE_MARKER, confined, staged_folder, write_text

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
# root bypasses file modes through these two capabilities; without them it obeys them like any user
DROP_DAC = ("setpriv", "--inh-caps=-dac_override,-dac_read_search", "--bounding-set=-dac_override,-dac_read_search")


def hazviz(*args: str, cwd: Path | None = None, drop_dac: bool = False, timeout: float = 120) -> subprocess.CompletedProcess:
    """The CLI in a fresh process; ``drop_dac``: without the capabilities that let root ignore file modes."""
    cmd = [sys.executable, "-m", "hazviz.cli", *args]
    if drop_dac:
        cmd = [*DROP_DAC, *cmd]
    return subprocess.run(cmd, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 1, (proc.returncode, proc.stderr)
    assert len(lines) == 1, proc.stderr
    return lines[0]


needs_setpriv = pytest.mark.skipif(shutil.which("setpriv") is None, reason="setpriv (util-linux) not installed")


@pytest.fixture
def ds(tmp_path) -> Path:
    return write_dataset(tmp_path / "ds")


# ---- 3. silent overwrites and data loss --------------------------------------------------------
def test_synth_refuses_an_existing_dataset_and_force_replaces_it_whole(tmp_path, capsys):
    out = write_dataset(tmp_path / "ds", yaws=(30.0, 40.0))
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert main(["synth", str(out), "--count", "1", "--workers", "1"]) == 1
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert main(["synth", str(out), "--count", "1", "--workers", "1", "--force"]) == 0
    replaced = Dataset(out)
    assert len(replaced) == 1 and replaced.intrinsics.width == 1280  # the new dataset, not a mix
    assert not (out / "color" / "000001.png").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # no staging or old copy left beside it


def test_sigint_in_the_middle_of_synth_leaves_nothing(tmp_path):
    out = tmp_path / "new"
    proc = subprocess.Popen([sys.executable, "-m", "hazviz.cli", "synth", str(out), "--count", "8", "--workers", "1"],
                            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 90
    while not list(tmp_path.glob(".new.*/color/*.jpg")) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert list(tmp_path.glob(".new.*/color/*.jpg")), "synth never wrote a frame"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert list(tmp_path.iterdir()) == []  # neither OUT nor its staging folder


def test_a_killed_writer_leaves_a_folder_info_reports_incomplete(tmp_path, capsys):
    with pytest.raises(KeyboardInterrupt):
        with staged_folder(tmp_path / "ds") as stage:
            write_dataset(stage)
            staged = stage
            shutil.copytree(stage, tmp_path / "killed")  # what SIGKILL at this moment leaves behind
            raise KeyboardInterrupt
    assert not staged.exists() and not (tmp_path / "ds").exists()
    assert main(["info", str(tmp_path / "killed")]) == 1
    assert "incomplete" in capsys.readouterr().err
    assert (tmp_path / "killed" / INCOMPLETE_MARKER).exists()


def test_eval_never_writes_over_its_own_ground_truth(ds, capsys):
    _annotate(ds, [[100, 80, 60, 60]])
    before = (ds / "annotations.json").read_bytes()
    t0 = time.monotonic()
    assert main(["eval", str(ds), "--json", str(ds / "annotations.json"), "--quiet"]) == 1
    assert "input dataset" in capsys.readouterr().err
    assert time.monotonic() - t0 < 20  # refused before any frame was evaluated
    assert main(["run", str(ds), "--save", str(ds / "color" / "x.rrd")]) == 1
    assert not (ds / "color" / "x.rrd").exists()
    assert (ds / "annotations.json").read_bytes() == before


def test_eval_and_bench_check_their_outputs_before_computing(ds, tmp_path):
    _annotate(ds, [[100, 80, 60, 60]])
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    t0 = time.monotonic()
    line = one_error_line(hazviz("eval", str(ds), "--json", str(blocker / "report.json"), "--quiet"))
    assert str(blocker) in line
    line = one_error_line(hazviz("bench", str(ds), "--json", str(blocker / "bench.json"), "--no-app-latency"))
    assert str(blocker) in line
    assert time.monotonic() - t0 < 60  # two process starts, no pipeline run


@needs_setpriv
def test_unwritable_save_keeps_the_old_file_and_says_why(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    target = folder / "p.toml"
    target.write_text("# the user's file\n")
    folder.chmod(0o555)
    try:
        proc = subprocess.run([*DROP_DAC, sys.executable,
                               "-c", f"from hazviz.params import Params; Params().save({str(target)!r})"],
                              env=ENV, capture_output=True, text=True, timeout=60)
        assert proc.returncode != 0 and "OutputError" in proc.stderr and "Permission denied" in proc.stderr
    finally:
        folder.chmod(0o755)
    assert target.read_text() == "# the user's file\n"
    assert list(folder.iterdir()) == [target]  # no temp file left


def test_atomic_write_replaces_whole_or_not_at_all(tmp_path):
    p = write_text(tmp_path / "a" / "b.txt", "one")
    assert p.read_text() == "one"
    write_text(p, "two")
    assert p.read_text() == "two" and sorted(x.name for x in p.parent.iterdir()) == ["b.txt"]
    with pytest.raises(OutputError, match="is a folder"):
        write_text(tmp_path / "a", "x")
    with pytest.raises(OutputError, match="b.txt"):
        write_text(p / "under_a_file.txt", "x")


def test_confined_keeps_paths_inside_the_folder(tmp_path):
    out = tmp_path / "out"
    assert confined(out, "p.toml") == (out / "p.toml").resolve()
    assert confined(out, "sub/p.toml") == (out / "sub" / "p.toml").resolve()
    for bad in ("../outside.toml", "/etc/passwd", "a/../../x", ""):
        with pytest.raises(OutputError):
            confined(out, bad)
    (out / "link").symlink_to(tmp_path)
    with pytest.raises(OutputError, match="symlink"):
        confined(out, "link/escaped.toml")


# ---- 4. OS errors: one line, exit 1 (argparse's usage errors stay 2) ---------------------------
@needs_setpriv
def test_unreadable_inputs_are_one_line(ds):
    _annotate(ds, [[100, 80, 60, 60]])
    for victim in (ds / "camera_intrinsic.json", ds / "annotations.json", ds / "color"):
        victim.chmod(0)
        try:
            line = one_error_line(hazviz("info", str(ds), drop_dac=True))
        finally:
            victim.chmod(0o755 if victim.is_dir() else 0o644)
        assert str(victim) in line and "Permission denied" in line


def test_save_onto_a_folder_or_under_a_file_is_one_line(ds, tmp_path):
    (tmp_path / "dir.rrd").mkdir()
    line = one_error_line(hazviz("run", str(ds), "--frames", "0:1", "--quiet", "--save", str(tmp_path / "dir.rrd")))
    assert "dir.rrd" in line
    (tmp_path / "f").write_text("")
    line = one_error_line(hazviz("run", str(ds), "--frames", "0:1", "--quiet", "--save", str(tmp_path / "f" / "x.rrd")))
    assert str(tmp_path / "f") in line


def test_params_holding_a_json_list_is_one_line(tmp_path):
    (tmp_path / "p.json").write_text("[1, 2]")
    line = one_error_line(hazviz("bench", "--params", str(tmp_path / "p.json"), "--no-app-latency"))
    assert "p.json" in line and "list" in line


@pytest.mark.parametrize("args", [["bench", "--count", "-3"], ["bench", "--repeat", "0"],
                                  ["app", "--port", "99999"], ["run", "--port", "70000"],
                                  ["run", "--serve", "--memory-limit", "lots"]])
def test_malformed_flag_values_are_usage_errors_naming_the_flag(args):
    proc = hazviz(*args, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert args[-2] in proc.stderr.splitlines()[-1]


# ---- 5. NaN / inf intrinsics --------------------------------------------------------------------
@pytest.mark.parametrize("field,value", [("fx", float("nan")), ("cx", float("inf")), ("depth_scale", float("nan"))])
def test_non_finite_intrinsics_are_refused(ds, field, value, capsys):
    data = json.loads((ds / "camera_intrinsic.json").read_text())
    slot = {"fx": 0, "cx": 6}.get(field)
    if slot is None:
        data["depth_scale"] = value
    else:
        data["intrinsic_matrix"][slot] = value
    (ds / "camera_intrinsic.json").write_text(json.dumps(data))  # json writes NaN / Infinity
    assert main(["info", str(ds)]) == 1
    err = capsys.readouterr().err
    assert "camera_intrinsic.json" in err and "implausible intrinsics" in err


# ---- 7. silent skips ----------------------------------------------------------------------------
def test_truncated_jpeg_is_reported_not_decoded_half_grey(ds):
    rgb = cv2.imread(str(ds / "color" / "000001.png"))
    (ds / "color" / "000001.png").unlink()
    ok, buf = cv2.imencode(".jpg", rgb)
    (ds / "color" / "000001.jpg").write_bytes(buf.tobytes()[: len(buf) // 2])
    dataset = Dataset(ds)
    with pytest.raises(DatasetError, match=r"000001\.jpg: truncated JPEG"):
        dataset[1]
    (ds / "color" / "000001.jpg").write_bytes(buf.tobytes() + b"\0\0")  # padding after the marker is fine
    assert dataset[1].rgb.shape == (240, 320, 3)


def test_unread_files_are_named_not_skipped(ds):
    shutil.copy(ds / "depth" / "000000.png", ds / "depth" / "000099.png")
    with pytest.raises(DatasetError, match="000099.png: depth frame has no colour frame"):
        Dataset(ds)
    (ds / "depth" / "000099.png").unlink()
    cv2.imwrite(str(ds / "color" / "000100.bmp"), np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"000100.bmp: colour frames must be \.png or \.jpg"):
        Dataset(ds)


def _annotate(ds: Path, boxes: list[list[float]], ids: list[int] | None = None) -> None:
    """Every frame gets an image record; the boxes go on frame 0."""
    ids = ids or list(range(1, len(boxes) + 1))
    images = [{"id": i + 1, "file_name": f"color/{p.name}", "width": 320, "height": 240}
              for i, p in enumerate(sorted((ds / "color").glob("*.png")))]
    coco = {"images": images,
            "annotations": [{"id": i, "image_id": 1, "category_id": 1, "bbox": b} for i, b in zip(ids, boxes)],
            "categories": [{"id": 1, "name": "explosive"}]}
    (ds / "annotations.json").write_text(json.dumps(coco))


def test_boxes_past_the_border_are_clipped_with_a_warning_others_refused(ds, caplog):
    _annotate(ds, [[300, 200, 50, 60], [10, 10, 20, 20]])
    with caplog.at_level("WARNING"):
        dataset = Dataset(ds)
    assert "1 box reaches outside the 320x240 image (annotation id 1)" in caplog.text
    assert np.allclose(dataset[0].gt_boxes, [[300, 200, 320, 240], [10, 10, 30, 30]])
    for boxes, ids, match in (([[10, 10, 0, 20]], None, "zero-area"), ([[400, 10, 20, 20]], None, "outside"),
                              ([[1, 1, 5, 5], [2, 2, 5, 5]], [7, 7], "id 7 appears twice")):
        _annotate(ds, boxes, ids)
        with pytest.raises(DatasetError, match=match):
            Dataset(ds)


def test_frames_minus_one_colon_is_accepted(ds, tmp_path):
    proc = hazviz("run", str(ds), "--frames", "-1:", "--quiet", "--save", str(tmp_path / "last.rrd"))
    assert proc.returncode == 0, proc.stderr
    assert "1 frames" in proc.stdout or "1 of 1" in proc.stdout


def test_eval_names_the_frames_without_plane_or_depth(ds):
    _annotate(ds, [[100, 80, 60, 60]])
    cv2.imwrite(str(ds / "depth" / "000001.png"), np.zeros((240, 320), np.uint16))  # no valid depth
    cv2.imwrite(str(ds / "depth" / "000002.png"), np.full((240, 320), 30, np.uint16))  # 3 cm: out of range
    proc = hazviz("eval", str(ds), "--mode", "rectified", "--quiet", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    assert "of 3 frames, " in proc.stderr and "2 had no valid depth (frames 1, 2)" in proc.stderr


# ---- 8. rgb / depth shapes ----------------------------------------------------------------------
def test_pipeline_refuses_rgb_and_depth_of_different_shapes(ds):
    from scenes import frame

    from hazviz.pipeline import Pipeline

    good = Dataset(ds)[0]
    for rgb, depth in ((np.zeros((480, 640, 3), np.uint8), good.depth), (good.rgb[:100], good.depth)):
        with pytest.raises(DatasetError, match="depth is 320x240 but rgb is"):
            Pipeline().run(frame(rgb, depth, good.K))
    nan_k = good.K.copy()
    nan_k[0, 0] = np.nan
    with pytest.raises(DatasetError, match="finite"):
        Pipeline().run(frame(good.rgb, good.depth, nan_k))
    assert Pipeline().run(good).planes.planes  # the same frame, consistent, runs


# ---- 2. no hangs: an unreachable viewer fails fast, naming the URL ------------------------------
def _closed_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again on return: nothing listens there


def test_connect_to_a_closed_port_fails_within_seconds_naming_the_url(ds):
    url = f"rerun+http://127.0.0.1:{_closed_port()}/proxy"
    t0 = time.monotonic()
    line = one_error_line(hazviz("run", str(ds), "--quiet", "--connect", url, timeout=60))
    assert time.monotonic() - t0 < 10
    assert url in line and "no viewer reachable" in line


def test_connect_to_a_malformed_url_is_one_line(ds):
    line = one_error_line(hazviz("run", str(ds), "--quiet", "--connect", "not a url"))
    assert "'not a url'" in line and "rerun+http://" in line


# ---- 6. run goes on past a bad frame ------------------------------------------------------------
def test_run_records_the_good_frames_and_names_the_bad_one(tmp_path):
    from rerun.chunk import RrdReader

    ds = write_dataset(tmp_path / "ds", no_depth=(1,))
    out = tmp_path / "run.rrd"
    proc = hazviz("run", str(ds), "--quiet", "--save", str(out))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "2 of 3 frames recorded; frame 1 failed: " in proc.stderr and "000001.png" in proc.stderr
    frames = set()
    for chunk in RrdReader(out).stream():
        rb = chunk.to_record_batch()
        if "frame" in rb.schema.names:
            frames |= {f for f in rb.column("frame").to_pylist() if f is not None}
    assert {0, 2} <= frames  # the good frames are in the recording, frame 1's error too
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file left

    proc = hazviz("run", str(ds), "--quiet", "--save", str(tmp_path / "fast.rrd"), "--fail-fast")
    line = one_error_line(proc)
    assert "000001.png" in line and "frames recorded" not in proc.stderr


def test_run_with_an_empty_frame_range_writes_nothing(ds, tmp_path):
    out = tmp_path / "kept.rrd"
    out.write_bytes(b"an earlier recording")
    line = one_error_line(hazviz("run", str(ds), "--frames", "10:2", "--save", str(out)))
    assert "selects no frame" in line and out.read_bytes() == b"an earlier recording"


def test_run_names_the_frames_without_plane_or_depth(ds, tmp_path):
    cv2.imwrite(str(ds / "depth" / "000001.png"), np.zeros((240, 320), np.uint16))
    proc = hazviz("run", str(ds), "--quiet", "--save", str(tmp_path / "r.rrd"))
    assert proc.returncode == 0, proc.stderr
    assert "of 3 frames, 1 had no valid depth (frame 1)" in proc.stderr
