"""``hazviz run`` / the rerun server: recordings written by the CLI, and serving on 127.0.0.1 only."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from rerun.chunk import RrdReader

import scenes
from hazviz.cli import main as cli_main
from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.detect.onnx import DEFAULT_MODEL
from hazviz.errors import ParamError, ServerError
from hazviz.viz.recording import paths as E
from hazviz.viz.recording import stream as recording
from hazviz.viz.recording import viewer as rerun_server
from hazviz.data.frames import select_frames as parse_frames

SIZE = (480, 270)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("run") / "tiny"
    K = scenes.intrinsics(*SIZE, f=690.0)
    frames = [scenes.render(scenes.board_wall_floor(yaw), K, SIZE, noise=0.0025, seed=i)[:2]
              for i, yaw in enumerate((0.0, 40.0, 60.0))]
    return scenes.write_dataset(root, frames, K)


@pytest.fixture(scope="module")
def model(tmp_path_factory, constant_model) -> Path:
    out = np.zeros((1, 1, 6), np.float32)
    out[0, 0] = (110, 110, 210, 210, 0.9, 1)
    return constant_model(tmp_path_factory.mktemp("model") / "constant.onnx", out, input_shape=(1, 3, 320, 320),
                          extra_meta={"layout": "xyxy_score_class"})


def test_run_saves_the_selected_frames_with_detections_and_blueprint(dataset, model, tmp_path):
    out = tmp_path / "run.rrd"
    assert cli_main(["run", str(dataset), "--frames", "1:3", "--model", str(model), "--save", str(out),
                     "--set", "tiles.max_tiles=8", "--quiet"]) == 0
    reader = RrdReader(out)
    assert reader.blueprints()
    assert [(e.application_id, e.recording_id.startswith("tiny-")) for e in reader.recordings()] == [("hazviz", True)]
    frames, paths = set(), set()
    for chunk in reader.stream():
        paths.add(chunk.entity_path)
        rb = chunk.to_record_batch()
        if chunk.entity_path == E.TILE_FOOTPRINTS and "LineStrips2D:strips" in rb.schema.names:
            frames.update(rb.column("frame").to_pylist())
            assert all(len(s) <= 8 for s in rb.column("LineStrips2D:strips").to_pylist())
        if chunk.entity_path == E.PARAMS:
            assert "tiles.max_tiles` | **8** |" in rb.column("TextDocument:text")[0].as_py()[0]
    assert frames == {1, 2}
    assert {E.DETECTIONS, E.BASELINE, E.TILE_DETECTIONS, E.RGB, E.DEPTH} <= paths


def test_run_without_sink_or_display_saves_under_recordings(dataset, model, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli_main(["run", str(dataset), "--frames", "0", "--model", str(model), "--quiet"]) == 0
    assert (tmp_path / "recordings" / "tiny.rrd").stat().st_size > 0


def test_bad_frames_and_model_are_one_line_errors(dataset, capsys):
    assert cli_main(["run", str(dataset), "--frames", "x:2", "--save", "/dev/null"]) == 1
    assert "--frames" in capsys.readouterr().err
    assert cli_main(["run", str(dataset), "--model", "/nonexistent.onnx", "--save", "/dev/null"]) == 1
    assert "/nonexistent.onnx" in capsys.readouterr().err


def test_parse_frames_uses_slice_semantics():
    assert list(parse_frames("0:3", 10)) == [0, 1, 2]
    assert list(parse_frames("-2:", 10)) == [8, 9]
    assert list(parse_frames("4", 10)) == [4]
    assert list(parse_frames("1:8:3", 10)) == [1, 4, 7]
    assert list(parse_frames(None, 3)) == [0, 1, 2]
    for bad in ("12", "0:4:0", "1:2:3:4", "a:"):
        with pytest.raises(ParamError):
            parse_frames(bad, 10)


def listeners(pid: int) -> set[tuple[str, int]]:
    """(ip, port) of every listening TCP socket of ``pid`` and its descendants."""
    procs = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
    pids = {p.pid for p in procs}
    return {(c.laddr.ip, c.laddr.port) for c in psutil.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN and c.pid in pids}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_listens_only_on_localhost_and_stops_on_ctrl_c(dataset, model):
    grpc, web = free_port(), free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "hazviz.cli", "run", str(dataset), "--frames", "0", "--model", str(model),
                             "--serve", "--port", str(grpc), "--web-port", str(web), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if line.startswith("serving ") or not line:
                break
        assert any(line.startswith("serving http://127.0.0.1:") for line in lines), lines
        bound = listeners(proc.pid)
        assert {("127.0.0.1", grpc), ("127.0.0.1", web)} <= bound
        assert {ip for ip, _ in bound} == {"127.0.0.1"}, bound
        server_pids = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) in (0, 130)
        time.sleep(0.3)
        assert not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE
                       for p in server_pids), "the rerun server outlived hazviz run"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_server_takes_the_next_free_port_or_says_the_port_is_busy():
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    try:
        with pytest.raises(ServerError, match=f"port {port} on 127.0.0.1 is busy"):
            rerun_server.start(grpc_port=port, web_port=free_port(), pick_free=False)
        with rerun_server.start(grpc_port=port, web_port=free_port()) as srv:
            assert srv.grpc_port != port and srv.running
            assert srv.grpc_url == f"rerun+http://127.0.0.1:{srv.grpc_port}/proxy"
            assert {ip for ip, _ in listeners(srv.process.pid)} == {"127.0.0.1"}
        assert not srv.running
    finally:
        busy.close()


@pytest.mark.skipif(not (SAMPLE_DIR.is_dir() and DEFAULT_MODEL.is_file()), reason="needs the bundled sample and shipped model")
def test_demo_records_the_sample_with_the_shipped_model(tmp_path, capsys):
    out = tmp_path / "demo.rrd"
    assert cli_main(["demo", "--out", str(out), "--frames", "0:2", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert f"rerun {out}" in printed and f"rerun rrd migrate {out}" in printed
    reader = RrdReader(out)
    assert reader.blueprints()
    paths = {chunk.entity_path for chunk in reader.stream()}
    assert {E.DETECTIONS, E.BASELINE, E.GT, E.TILE_FOOTPRINTS} <= paths


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_long_runs_are_saved_without_the_footer_index(dataset, model, tmp_path, monkeypatch):
    """The footer index grows in memory with every frame, so runs above FOOTER_MAX_FRAMES skip it."""
    monkeypatch.setattr(recording, "FOOTER_MAX_FRAMES", 1)
    short, long = tmp_path / "short.rrd", tmp_path / "long.rrd"
    assert cli_main(["run", str(dataset), "--frames", "0:1", "--save", str(short), "--quiet"]) == 0
    assert cli_main(["run", str(dataset), "--frames", "0:2", "--save", str(long), "--quiet"]) == 0
    RrdReader(short).store()  # needs the footer
    with pytest.raises(RuntimeError, match="without footer|no footer"):  # rerun 0.41 | 0.46
        RrdReader(long).store()
    frames = {f for chunk in RrdReader(long).stream() if chunk.entity_path == E.LOG
              for f in chunk.to_record_batch().column("frame").to_pylist()}
    assert frames == {0, 1}


def test_every_run_is_a_new_recording_of_one_application(dataset, model, tmp_path):
    ids = []
    for name in ("a.rrd", "b.rrd"):
        assert cli_main(["run", str(dataset), "--frames", "0", "--model", str(model), "--save", str(tmp_path / name),
                         "--quiet"]) == 0
        (entry,) = RrdReader(tmp_path / name).recordings()
        ids.append((entry.application_id, entry.recording_id))
    assert ids[0][0] == ids[1][0] == recording.APPLICATION_ID == "hazviz" and ids[0][1] != ids[1][1]


@pytest.mark.parametrize("platform, env, expected", [
    ("darwin", {}, True), ("win32", {}, True), ("linux", {}, False),
    ("linux", {"DISPLAY": ":0"}, True), ("linux", {"WAYLAND_DISPLAY": "wayland-0"}, True)])
def test_has_display(monkeypatch, platform, env, expected):
    monkeypatch.setattr(recording.sys, "platform", platform)
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    for var, value in env.items():
        monkeypatch.setenv(var, value)
    assert recording.has_display() is expected
