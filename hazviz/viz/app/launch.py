"""``hazviz app [DATASET]``: the live tuning app, a viser panel beside a rerun viewer.

Move a slider in the panel and the worker re-runs only the stages that parameter affects, then logs
the new result to rerun at (``frame``, ``revision``). Both servers bind 127.0.0.1 unless ``--host``
says otherwise. Where a display exists the native rerun viewer is spawned; elsewhere rerun's web
viewer is served on localhost (:mod:`hazviz.viz.recording.viewer`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from hazviz.data.sources import FrameSource, SourceRef, as_source
from hazviz.data.sources.cli import add_source_arguments, source_ref
from hazviz.flags import port_number
from hazviz.params import Params
from hazviz.params_cli import add_cli_arguments, add_model_arguments, from_cli
from hazviz.viz.app.panel import DEFAULT_OUT_DIR, Panel
from hazviz.viz.recording.stream import VIEWERS, open_recording
from hazviz.viz.recording.sink import RerunSink
from hazviz.viz.recording.viewer import DEFAULT_GRPC_PORT, DEFAULT_HOST, DEFAULT_WEB_PORT
from hazviz.viz.app.viser_server import new_token, panel_url, start_viser
from hazviz.viz.app.worker import AppWorker

log = logging.getLogger(__name__)

LOCALHOST = DEFAULT_HOST
DEFAULT_VISER_PORT = 8080


def configure(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    add_cli_arguments(parser)
    add_model_arguments(parser)
    parser.add_argument("--frame", type=int, default=0, help="frame to start on")
    parser.add_argument("--host", default=LOCALHOST,
                        help="interface viser and rerun bind to (default 127.0.0.1; anything else exposes them)")
    parser.add_argument("--port", type=port_number, default=DEFAULT_VISER_PORT,
                        help="viser port (the next free one is taken if busy)")
    parser.add_argument("--rerun-port", type=port_number, default=DEFAULT_GRPC_PORT,
                        help="rerun gRPC port (the next free one is taken if busy)")
    parser.add_argument("--web-port", type=port_number, default=DEFAULT_WEB_PORT,
                        help="rerun web viewer port (when no display; the next free one if busy)")
    parser.add_argument("--viewer", choices=VIEWERS, default="auto",
                        help="rerun viewer: native where a display exists (auto), web, or none")
    parser.add_argument("--record", metavar="FILE.rrd", help="also save everything logged to this .rrd file")
    parser.add_argument("--out-dir", default=str(DEFAULT_OUT_DIR), metavar="DIR",
                        help=f"the one folder the panel reads and writes (default {DEFAULT_OUT_DIR})")
    parser.add_argument("--params-file", default="hazviz_params.toml",
                        help="default name in the panel's save/load params box, inside --out-dir")


@dataclass
class App:
    """A running app: viser server, panel, worker and rerun viewer. :meth:`close` stops them all."""

    worker: AppWorker
    server: Any = None
    panel: Any = None
    sink: Any = None
    viewer: Any = None
    urls: dict[str, str] = field(default_factory=dict)
    token: str | None = None  # the panel's session token (in its URL)
    opened: Any = None  # the source start_app opened itself (closed with the app; a caller's stays open)
    _closing: threading.Event = field(default_factory=threading.Event)
    _watcher: threading.Thread | None = None

    @property
    def viser_port(self) -> int:
        return int(self.server.get_port())

    def watch_viewer(self, period: float = 0.5) -> None:
        """Notice, on a thread of its own, when the rerun viewer process exits: the panel then says
        "viewer stopped" and keeps working, and nothing more is sent to the dead viewer."""
        if self.viewer is None or self._watcher is not None:
            return

        def watch() -> None:
            while not self._closing.wait(period):
                if not self.viewer.running:
                    self.viewer_stopped()
                    return

        self._watcher = threading.Thread(target=watch, name="hazviz-viewer-watch", daemon=True)
        self._watcher.start()

    def viewer_stopped(self) -> None:
        code = self.viewer.process.returncode if self.viewer is not None else None
        sink, self.sink = self.sink, None
        self.worker.drop_sink(sink, f"viewer stopped (rerun exited with code {code}); the panel keeps working, "
                                    "restart the app to see results in rerun again")
        if sink is not None:
            self._quietly("close the recording of the stopped viewer", sink.close, 0.0)

    def _quietly(self, what: str, fn: Any, *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:  # shutting down goes on: every other part still gets stopped
            log.warning("hazviz app: could not %s: %s", what, exc)

    def close(self) -> None:
        """Stop everything, each part even when another fails (a dead viewer, say)."""
        self._closing.set()
        if self._watcher is not None:  # it may be closing the stopped viewer's recording
            self._watcher.join(10.0)
        if self.panel is not None:
            self._quietly("stop the panel", self.panel.close)
        self._quietly("stop the worker", self.worker.stop)
        if self.sink is not None:
            self._quietly("close the rerun recording", self.sink.close)
        if self.server is not None:
            self._quietly("stop the viser server", self.server.stop)
        if self.viewer is not None:
            self._quietly("stop the rerun viewer", self.viewer.stop)
        if self.opened is not None:
            self._quietly("close the frame source", self.opened.close)

    def __enter__(self) -> App:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def start_rerun(dataset: FrameSource, *, viewer: str, host: str, grpc_port: int, web_port: int,
                record: str | Path | None = None) -> tuple[RerunSink, Any, dict[str, str]]:
    """A :class:`RerunSink` on a viewer and/or ``record``; returns (sink, viewer process or None, urls)."""
    recording = open_recording("app", viewer=viewer, save=record, host=host, grpc_port=grpc_port,
                               web_port=web_port, memory_limit="25%")
    return RerunSink.on(recording, dataset), recording.viewer, dict(recording.urls)


def start_app(dataset: FrameSource | SourceRef | str | Path | None = None, params: Params | None = None, *, frame: int = 0,
              host: str = LOCALHOST, port: int = DEFAULT_VISER_PORT, rerun_port: int = DEFAULT_GRPC_PORT,
              web_port: int = DEFAULT_WEB_PORT,
              viewer: str = "auto", record: str | Path | None = None, sinks: Iterable[Any] = (),
              params_file: str | Path = "hazviz_params.toml", out_dir: str | Path = DEFAULT_OUT_DIR,
              gui: bool = True) -> App:
    """Start the worker, the rerun side and (with ``gui``) the viser server and panel.

    ``dataset`` is any frame source, or what opens one (a path, a bag, ``"realsense"``). Extra
    ``sinks`` receive every result too (tests read results from them). The panel answers only the
    URL in ``urls["viser"]``, which carries a fresh session token, and writes only in ``out_dir``.
    """
    ds = as_source(dataset)
    worker = AppWorker(ds, params, frame=frame)
    app = App(worker=worker, opened=ds if ds is not dataset else None)
    try:
        if viewer != "none" or record:
            app.sink, app.viewer, urls = start_rerun(ds, viewer=viewer, host=host, grpc_port=rerun_port,
                                                     web_port=web_port, record=record)
            app.urls.update(urls)
            worker.add_sink(app.sink)
            app.watch_viewer()
        for sink in sinks:
            worker.add_sink(sink)
        if gui:
            app.token = new_token()
            app.server = start_viser(host, port, app.token)
            app.panel = Panel(app.server, worker, params_file=params_file, out_dir=out_dir)
            # viser silently takes the next port when this one is busy: report the real one
            app.urls["viser"] = panel_url(LOCALHOST if host in ("0.0.0.0", LOCALHOST) else host, app.viser_port,
                                          app.token)
        worker.start()
    except BaseException:
        app.close()
        raise
    return app


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(args: argparse.Namespace) -> int:
    params = from_cli(args)
    if args.host != LOCALHOST:
        log.warning("binding to %s exposes the panel and the viewer to other machines", args.host)
    app = start_app(source_ref(args), params, frame=args.frame, host=args.host, port=args.port,
                    rerun_port=args.rerun_port, web_port=args.web_port, viewer=args.viewer, record=args.record,
                    params_file=args.params_file, out_dir=args.out_dir)
    with app:
        print(f"hazviz app: {len(app.worker.dataset)} frames from {app.worker.dataset.root}")
        print(f"  panel (viser): {app.urls['viser']}")
        print("  (the panel answers this URL only: its token is this session's key)")
        print(f"  panel files in: {Path(args.out_dir).resolve()}")
        if app.viser_port != args.port:
            print(f"  (port {args.port} was busy; viser took {app.viser_port})")
        for name in ("rerun", "recording"):
            if name in app.urls:
                print(f"  {name}: {app.urls[name]}")
        print("Ctrl-C to quit.", flush=True)
        signal.signal(signal.SIGTERM, _interrupt)  # a plain kill still stops the viewer and the server
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            print("\nhazviz app: stopping")
    return 0
