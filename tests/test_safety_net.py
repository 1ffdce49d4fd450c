"""Every network wait is bounded and Ctrl-C ends it: a viewer or a Ray head that accepts the
connection and then never answers, real SIGINT to a real ``hazviz`` process, ``run --serve``
interrupted with its process group."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from app_scene import write_dataset
from hazviz.errors import RecordingError
from hazviz.viz.recording.stream import CONNECT_TIMEOUT_S, check_viewer_url

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
# a server's SETTINGS frame: what an HTTP/2 (gRPC) server sends first
HTTP2_SETTINGS_FRAME = b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


class SilentServer:
    """A local TCP server that accepts every connection and then keeps it open without a word;
    with ``greet``, it first sends an HTTP/2 SETTINGS frame, as a gRPC server does, and then stalls."""

    def __init__(self, greet: bool = False):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.greet = greet
        self.accepted = 0
        self._conns: list[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self._conns.append(conn)
            if self.greet:
                conn.sendall(HTTP2_SETTINGS_FRAME)
            self.accepted += 1

    def wait_accepted(self, n: int, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while self.accepted < n:
            assert time.monotonic() < deadline, f"only {self.accepted} connections within {timeout} s"
            time.sleep(0.05)

    def close(self) -> None:
        self.sock.close()
        for conn in self._conns:
            conn.close()


@pytest.fixture
def silent():
    server = SilentServer()
    yield server
    server.close()


@pytest.fixture
def stalling():
    server = SilentServer(greet=True)
    yield server
    server.close()


@pytest.fixture
def ds(tmp_path) -> Path:
    return write_dataset(tmp_path / "ds")


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a shell's background job would hand it down ignored


def start_hazviz(*args: str, new_group: bool = False) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hazviz.cli", *args], env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint,
                            start_new_session=new_group)


def hazviz_lines(stderr: str) -> list[str]:
    """stderr without rerun's own log lines (its Rust logger's, which carry a module path)."""
    return [ln for ln in stderr.splitlines() if ln.strip() and "re_grpc_client" not in ln and "re_sdk" not in ln]


# ---- connect and first byte ------------------------------------------------------------------------
def test_the_viewer_probe_gives_up_within_its_bound_on_a_silent_server(silent):
    url = f"rerun+http://127.0.0.1:{silent.port}/proxy"
    t0 = time.monotonic()
    with pytest.raises(RecordingError, match="sent nothing within 3 s") as caught:
        check_viewer_url(url)
    assert time.monotonic() - t0 < CONNECT_TIMEOUT_S + 2.0
    assert url in str(caught.value)


def test_the_viewer_probe_passes_a_real_rerun_server():
    from hazviz.viz.recording import viewer

    server = viewer.start("127.0.0.1", _free_port(), _free_port())
    try:
        check_viewer_url(server.grpc_url)
    finally:
        server.stop()


def _run_connect_failure(ds, port: int, timeout: float) -> tuple[str, str, str]:
    """``hazviz run --connect`` to the server on ``port``: (url, its one hazviz line, stderr), after
    checking it failed with exit 1, one line and no traceback."""
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    proc = start_hazviz("run", str(ds), "--quiet", "--frames", "0:1", "--connect", url)
    try:
        _, err = proc.communicate(timeout=timeout)
    finally:
        proc.kill()
    assert proc.returncode == 1 and "Traceback" not in err, err
    lines = hazviz_lines(err)
    assert len(lines) == 1, err
    return url, lines[0], err


def test_run_connect_to_a_server_that_never_answers_fails_in_one_line(ds, silent):
    url, line, err = _run_connect_failure(ds, silent.port, 90)
    assert url in line and "sent nothing within 3 s" in line, err


def test_run_connect_to_a_server_that_greets_then_stalls_is_bounded(ds, stalling):
    """Past the handshake every rerun call (connect, flush, close) is bounded too."""
    url, line, err = _run_connect_failure(ds, stalling.port, 120)
    assert line.startswith("hazviz run: error: ") and url in line, err


# ---- Ctrl-C at every wait ----------------------------------------------------------------------------
@pytest.mark.parametrize("server", ["silent", "stalling"])
def test_ctrl_c_ends_run_connect_at_once_while_it_waits_on_the_server(ds, server, request):
    """SIGINT while ``run --connect`` waits: in the probe (silent), in rerun's client (stalling)."""
    srv: SilentServer = request.getfixturevalue(server)
    url = f"rerun+http://127.0.0.1:{srv.port}/proxy"
    proc = start_hazviz("run", str(ds), "--quiet", "--frames", "0:1", "--connect", url)
    try:
        # the probe is the first connection; rerun's own client the second
        srv.wait_accepted(1 if server == "silent" else 2)
        time.sleep(1.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        waited = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 130, (proc.returncode, err)
    assert "Traceback" not in err and "interrupted" in err, err
    assert waited < 10, waited


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ctrl_c_on_the_process_group_of_run_serve_exits_130(ds):
    """Ctrl-C in a terminal reaches the whole group: hazviz and the rerun server it started."""
    proc = start_hazviz("run", str(ds), "--quiet", "--frames", "0:1", "--serve", "--port", str(_free_port()),
                        "--web-port", str(_free_port()), new_group=True)
    try:
        for line in proc.stdout:
            if line.startswith("serving "):
                break
        else:
            pytest.fail(f"run --serve never served: {proc.stderr.read()}")
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        with_group_gone(proc)
    assert proc.returncode == 130, (proc.returncode, err)
    assert "Traceback" not in err and "interrupted" in err, err


def with_group_gone(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(10)


# ---- Ray's --address ---------------------------------------------------------------------------------
@pytest.mark.parametrize("listening", ["nothing", "a silent server"])
def test_eval_on_ray_at_an_address_without_a_cluster_fails_in_one_line(listening, request):
    pytest.importorskip("ray")
    from hazviz.data.sources.folder import SAMPLE_DIR

    server = request.getfixturevalue("silent") if listening != "nothing" else None
    port = server.port if server is not None else _free_port()
    proc = start_hazviz("eval", str(SAMPLE_DIR), "--frames", "0:1", "--quiet", "--engine", "ray",
                        "--address", f"127.0.0.1:{port}")
    try:
        _, err = proc.communicate(timeout=90)
    finally:
        proc.kill()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert proc.returncode == 1 and "Traceback" not in err, (proc.returncode, err)
    assert len(lines) == 1 and f"--address 127.0.0.1:{port}" in lines[0] and "no Ray cluster answers" in lines[0], err


# ---- the params loader: every parse failure is one line -------------------------------------------------
BAD_PARAMS = {
    "5000-digit integer.toml": "[tiles]\noverlap = " + "9" * 5000 + "\n",
    "5000-digit integer.json": '{"tiles": {"overlap": ' + "9" * 5000 + "}}",
    "4000-digit integer.toml": "[tiles]\noverlap = " + "9" * 4000 + "\n",
    "200k nested arrays.toml": "[tiles]\noverlap = " + "[" * 200_000 + "\n",
    "200k nested arrays.json": '{"tiles": {"overlap": ' + "[" * 200_000 + "}}",
    "not utf-8.toml": b"\xff\xfe[tiles]\n",
}


@pytest.mark.parametrize("name", sorted(BAD_PARAMS))
def test_params_cli_reports_every_parse_failure_in_one_short_line(name, tmp_path, capsys):
    from hazviz.cli import main

    path = tmp_path / name
    content = BAD_PARAMS[name]
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    assert main(["params", "--params", str(path)]) == 1
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hazviz params: error: params file {path}: "), err
    assert len(lines[0]) < 300, lines[0]  # the value is quoted short, never whole


def test_set_with_a_5000_digit_value_is_one_short_line(ds, capsys):
    from hazviz.cli import main

    assert main(["run", str(ds), "--quiet", "--frames", "0", "--save", str(ds.parent / "x.rrd"),
                 "--set", "tiles.tile_size=" + "9" * 5000]) == 1
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "tiles.tile_size" in lines[0] and "(5002 characters)" in lines[0] and len(lines[0]) < 300
