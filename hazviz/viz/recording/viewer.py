"""rerun's web viewer served on localhost by rerun's own CLI binary.

rerun 0.41's Python ``serve_grpc``/``serve_web_viewer`` bind every interface and take no host;
the CLI takes ``--bind``. The binary is started directly (not through the ``rerun`` Python
shim), so that :meth:`RerunServer.stop` ends the process that actually holds the ports.
"""

from __future__ import annotations

import atexit
import os
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

from hazviz.errors import ServerError

DEFAULT_HOST = "127.0.0.1"
# One pair for every command. Not rerun's own defaults (9876/9090): a viewer the user runs
# separately keeps its ports.
DEFAULT_GRPC_PORT = 9877
DEFAULT_WEB_PORT = 9091
PORT_TRIES = 20  # how many following ports are tried when a port is busy


def rerun_binary() -> Path:
    """The real ``rerun`` executable shipped inside the rerun-sdk wheel (``rerun_cli/rerun``)."""
    try:
        import rerun_cli
    except ImportError:
        rerun_cli = None
    if rerun_cli is not None:
        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file():
            return exe
    found = shutil.which("rerun")
    if found is None:
        raise ServerError("rerun's CLI binary was not found (is rerun-sdk installed?)")
    return Path(found)


def port_is_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _free_port(host: str, port: int, pick_free: bool, what: str, taken: set[int]) -> int:
    for candidate in range(port, port + (PORT_TRIES if pick_free else 1)):
        if candidate not in taken and port_is_free(host, candidate):
            return candidate
    if pick_free:
        raise ServerError(f"{what} ports {port}-{port + PORT_TRIES - 1} on {host} are all busy")
    raise ServerError(f"{what} port {port} on {host} is busy (choose another port)")


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


@dataclass
class RerunServer:
    """A running ``rerun --serve-web`` process. Use :func:`start`; stop with :meth:`stop` (or ``with``)."""

    host: str
    grpc_port: int
    web_port: int | None  # None for the native viewer
    process: subprocess.Popen
    log_path: Path | None = None
    command: list[str] = field(default_factory=list)

    @property
    def grpc_url(self) -> str:
        """The URL for ``RecordingStream.connect_grpc``."""
        return f"rerun+http://{self.host}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str | None:
        """The web viewer, already pointed at the gRPC proxy (None for the native viewer)."""
        if self.web_port is None:
            return None
        return f"http://{self.host}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 5.0) -> None:
        atexit.unregister(self.stop)
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout)

    def __enter__(self) -> RerunServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start(host: str = DEFAULT_HOST, grpc_port: int = DEFAULT_GRPC_PORT, web_port: int = DEFAULT_WEB_PORT, *,
          memory_limit: str | None = None, pick_free: bool = True, recording: str | Path | None = None,
          timeout: float = 20.0, log_path: str | Path | None = None) -> RerunServer:
    """Start rerun's web viewer and gRPC proxy bound to ``host`` and wait until both listen.

    Args:
        host: bind address; keep 127.0.0.1 unless the user opts in to other interfaces.
        grpc_port, web_port: wanted ports; with ``pick_free`` the next free ones are taken instead
            of busy ones (read the actual ports from the result).
        memory_limit: the server's buffer limit (``--server-memory-limit``, e.g. ``"2GB"`` or ``"25%"``);
            when reached the oldest data is dropped. None = rerun's default.
        recording: serve this .rrd file instead of an empty proxy for the SDK.
        timeout: seconds to wait for both ports to listen.
        log_path: where the server's output goes (default: discarded).

    Raises:
        ServerError: the binary is missing, the ports are busy, or the process exits or never listens.
    """
    grpc = _free_port(host, grpc_port, pick_free, "rerun gRPC", set())
    web = _free_port(host, web_port, pick_free, "rerun web viewer", {grpc})
    cmd = [str(rerun_binary()), "--serve-web", "--bind", host, "--port", str(grpc), "--web-viewer-port", str(web)]
    if memory_limit:
        cmd += ["--server-memory-limit", str(memory_limit)]
    if recording is not None:
        path = Path(recording)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such recording")
        cmd.insert(2, str(path.resolve()))
    out = open(log_path, "ab") if log_path is not None else subprocess.DEVNULL
    try:
        process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
    finally:
        if out is not subprocess.DEVNULL:
            out.close()
    server = RerunServer(host, grpc, web, process, Path(log_path) if log_path else None, cmd)
    atexit.register(server.stop)  # never leave a server behind when the caller forgets or crashes
    _wait_listening(server, (grpc, web), timeout)
    return server


def start_native_viewer(host: str = DEFAULT_HOST, port: int = DEFAULT_GRPC_PORT, *, memory_limit: str | None = None,
                        pick_free: bool = True, detach: bool = True, timeout: float = 20.0) -> RerunServer:
    """Start rerun's native viewer (needs a display) with its gRPC server bound to ``host``
    (``rr.spawn`` binds every interface) and wait until it listens.

    Args:
        memory_limit: ``--memory-limit`` of the viewer, e.g. ``"4GB"`` or ``"25%"``; oldest data is dropped.
        detach: leave the viewer open when this process exits (it is the user's window); else
            stop it at exit.
    """
    grpc = _free_port(host, port, pick_free, "rerun viewer", set())
    cmd = [str(rerun_binary()), "--bind", host, "--port", str(grpc), "--hide-welcome-screen"]
    if memory_limit:
        cmd += ["--memory-limit", str(memory_limit)]
    process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=detach)
    viewer = RerunServer(host, grpc, None, process, None, cmd)
    if not detach:
        atexit.register(viewer.stop)
    _wait_listening(viewer, (grpc,), timeout)
    return viewer


def _wait_listening(server: RerunServer, ports: tuple[int, ...], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not all(_listening(server.host, p) for p in ports):
        if server.process.poll() is not None:
            raise ServerError(f"rerun exited with code {server.process.returncode} before listening: "
                              f"{' '.join(server.command)}")
        if time.monotonic() > deadline:
            server.stop()
            raise ServerError(f"rerun did not listen on {server.host} port(s) {', '.join(map(str, ports))} "
                              f"within {timeout:.0f} s: {' '.join(server.command)}")
        time.sleep(0.1)
