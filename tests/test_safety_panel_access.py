"""Only the user's own browser tab drives the panel: a real websocket client with a foreign Origin,
or without the session token, is refused before anything it sends is applied."""

from __future__ import annotations

import time

import msgspec
import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from hazviz.viz.app.viser_server import RefusedClient, check_request, guard, new_token, panel_url


@pytest.fixture
def guarded():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    token = new_token()
    guard(server, token)
    box = server.gui.add_text("params file", "hazviz_params.toml")
    yield server, token, box
    server.stop()


def _update(uuid: str, value: str) -> bytes:
    return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})


def _try_to_set(server, path: str, origin: str, value: str, box) -> tuple[int | None, int]:
    """Connect as a websocket client, send a value for the text box; return (close code, messages got)."""
    port = server.get_port()
    received, code = 0, None
    with connect(f"ws://127.0.0.1:{port}{path}", origin=origin,
                 subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5, close_timeout=2) as ws:
        try:
            ws.send(_update(box._impl.uuid, value))
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline:
                ws.recv(timeout=deadline - time.monotonic())
                received += 1
        except TimeoutError:
            pass
        except ConnectionClosed as exc:
            code = exc.rcvd.code if exc.rcvd else None
    return code, received


def test_foreign_origin_is_refused_and_its_update_never_applied(guarded):
    server, token, box = guarded
    code, received = _try_to_set(server, f"/{token}", "http://evil.example", "/etc/victim.toml", box)
    assert code == 1008 and received == 0
    assert box.value == "hazviz_params.toml"


def test_missing_token_is_refused_even_with_the_right_origin(guarded):
    server, token, box = guarded
    port = server.get_port()
    code, received = _try_to_set(server, "/", f"http://127.0.0.1:{port}", "/etc/victim.toml", box)
    assert code == 1008 and received == 0
    assert box.value == "hazviz_params.toml"


def test_own_origin_with_token_drives_the_panel(guarded):
    server, token, box = guarded
    port = server.get_port()
    code, received = _try_to_set(server, f"/{token}", f"http://127.0.0.1:{port}", "mine.toml", box)
    assert code is None and received > 0  # the panel's state streamed to it
    deadline = time.monotonic() + 3
    while box.value != "mine.toml" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert box.value == "mine.toml"


def test_check_request_rules():
    ok = {"Origin": "http://127.0.0.1:8080", "Host": "127.0.0.1:8080"}
    check_request(ok, "/tok", "tok")
    for headers, path in (({"Host": "127.0.0.1:8080"}, "/tok"),  # no Origin: not a browser tab of ours
                          ({"Origin": "http://127.0.0.1:8081", "Host": "127.0.0.1:8080"}, "/tok"),
                          ({"Origin": "null", "Host": "127.0.0.1:8080"}, "/tok"),
                          (ok, "/tok2"), (ok, "/")):
        with pytest.raises(RefusedClient):
            check_request(headers, path, "tok")
    assert panel_url("127.0.0.1", 8080, "tok") == "http://127.0.0.1:8080/?websocket=ws://127.0.0.1:8080/tok"


def test_viser_start_fails_fast_on_a_bad_port():
    from hazviz.errors import ServerError
    from hazviz.viz.app.viser_server import start_viser

    t0 = time.monotonic()
    with pytest.raises(ServerError, match="99999"):
        start_viser("127.0.0.1", 99999, new_token(), timeout=5)
    assert time.monotonic() - t0 < 5


# ---- the panel writes only inside its output folder, and overwrites only when confirmed -----------
@pytest.fixture
def panel(tmp_path):
    from app_scene import write_dataset

    from hazviz.data.sources.folder import Dataset
    from hazviz.viz.app.panel import Panel
    from hazviz.viz.app.worker import AppWorker

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    worker = AppWorker(Dataset(write_dataset(tmp_path / "ds")))
    yield Panel(server, worker, scene=False, out_dir=tmp_path / "out")
    server.stop()


def test_panel_save_outside_its_folder_is_refused(panel, tmp_path):
    (tmp_path / "out").mkdir(exist_ok=True)
    (tmp_path / "out" / "link").symlink_to(tmp_path)
    for name in ("../outside.toml", str(tmp_path / "outside.toml"), "link/outside.toml"):
        assert panel.save(name) is None
        assert "refused" in panel.message.content
    assert not (tmp_path / "outside.toml").exists()
    assert panel.export("../outside.rrd", 0, 1) is None and not (tmp_path / "outside.rrd").exists()
    assert panel.save("sub/tuned.toml") == (tmp_path / "out" / "sub" / "tuned.toml").resolve()


def test_panel_overwrites_only_after_the_confirm(panel, tmp_path):
    target = panel.save("tuned.toml")
    target.write_text("# the user's edits\n")
    panel.worker.update({"tiles.overlap": 0.25})
    assert panel.save("tuned.toml") is None  # asks first
    assert target.read_text() == "# the user's edits\n" and "confirm" in panel.message.content
    panel.cancel_overwrite()
    assert panel.confirm_overwrite() is None and target.read_text() == "# the user's edits\n"
    assert panel.save("tuned.toml") is None
    assert panel.confirm_overwrite() == target
    from hazviz.params import Params

    assert Params.load(target).tiles.overlap == 0.25


# ---- the app notices a dead rerun viewer and still shuts down cleanly -----------------------------
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_app_says_viewer_stopped_and_closes_cleanly(tmp_path):
    from app_scene import write_dataset

    from hazviz.viz.app.launch import start_app

    app = start_app(write_dataset(tmp_path / "ds"), viewer="web", port=0, rerun_port=_free_port(),
                    web_port=_free_port(), out_dir=tmp_path / "out")
    try:
        assert app.worker.wait_idle(60)
        app.viewer.process.kill()  # the user closed the viewer, or it crashed
        deadline = time.monotonic() + 15
        while "viewer stopped" not in app.panel.status.content and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "viewer stopped" in app.panel.status.content
        assert app.sink is None and app.worker.sinks == []
        done = app.worker.status.processed
        app.worker.update({"tiles.overlap": 0.25})  # the panel keeps working
        assert app.worker.wait_idle(60) and app.worker.status.processed > done
        assert app.worker.status.error is None
    finally:
        t0 = time.monotonic()
        app.close()
    assert time.monotonic() - t0 < 20
    with pytest.raises(OSError):  # the viser server is gone too
        connect(f"ws://127.0.0.1:{app.viser_port}/{app.token}", open_timeout=2).close()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # viser's own thread dying
def test_viser_start_is_bounded_when_its_thread_dies():
    """65535 busy: viser tries 65536, its server thread dies, and its constructor would wait forever."""
    import socket

    from hazviz.errors import ServerError
    from hazviz.viz.app.viser_server import start_viser

    blocker = socket.socket()
    try:
        blocker.bind(("127.0.0.1", 65535))
    except OSError:
        pytest.skip("port 65535 is taken by someone else")
    blocker.listen()
    try:
        t0 = time.monotonic()
        with pytest.raises(ServerError, match="did not start"):
            start_viser("127.0.0.1", 65535, new_token(), timeout=3)
        assert time.monotonic() - t0 < 6
    finally:
        blocker.close()
