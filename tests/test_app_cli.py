"""``hazviz app`` as a user starts it: localhost only, real ports printed, a clean stop."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from urllib.parse import urlsplit
from pathlib import Path

from app_scene import write_dataset

HAZVIZ = Path(sys.executable).with_name("hazviz")


def listening(port: int) -> set[str]:
    """Local addresses (hex, as /proc/net/tcp writes them) listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        for line in open(table).read().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if state == "0A" and int(p, 16) == port:
                found.add(addr)
    return found


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_app_binds_localhost_reports_the_real_port_and_stops_cleanly(tmp_path):
    ds = write_dataset(tmp_path / "ds")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    rerun_port, web_port = free_port(), free_port()
    proc = subprocess.Popen([str(HAZVIZ), "app", str(ds), "--port", str(port), "--viewer", "web",
                             "--rerun-port", str(rerun_port), "--web-port", str(web_port),
                             "--set", "tiles.overlap=0.25"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 90
        while not any("Ctrl-C" in line for line in lines):
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "".join(lines)
            lines.append(line)
            assert time.monotonic() < deadline, "".join(lines)
        out = "".join(lines)
        panel = next(line for line in lines if "panel (viser):" in line).split()[-1]
        real = urlsplit(panel).port
        assert real != port and f"port {port} was busy; viser took {real}" in out
        rerun_url = next(line for line in lines if line.strip().startswith("rerun:")).split()[-1]
        assert rerun_url.startswith(f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{rerun_port}")
        for p in (real, rerun_port, web_port):  # bound to 127.0.0.1 only, not 0.0.0.0
            assert listening(p) == {"0100007F"}, (p, listening(p))
        with urllib.request.urlopen(panel, timeout=10) as page:  # the panel's web client is served
            assert page.status == 200 and b"<html" in page.read(4096).lower()
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(30)
        busy.close()
    assert rc == 0
    deadline = time.monotonic() + 10
    while (listening(rerun_port) or listening(web_port)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not listening(rerun_port) and not listening(web_port)  # the rerun server went with it
