"""``hazviz app [DATASET]``: the live tuning app, a viser panel beside a rerun viewer.

Move a slider in the panel and the worker re-runs only the stages that parameter affects, then logs
the new result to rerun at (``frame``, ``revision``). Both servers bind 127.0.0.1 unless ``--host``
says otherwise. Where a display exists the native rerun viewer is spawned; elsewhere rerun's web
viewer is served on localhost (:mod:`hazviz.viz.server`).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import viser

from hazviz.data.dataset import Dataset
from hazviz.params import Params, add_cli_arguments, from_cli
from hazviz.viz.panel import Panel
from hazviz.viz.recording import VIEWERS, open_recording
from hazviz.viz.rerun_sink import RerunSink, export_recording
from hazviz.viz.server import DEFAULT_GRPC_PORT, DEFAULT_HOST, DEFAULT_WEB_PORT, ServerError
from hazviz.viz.worker import AppWorker

LOCALHOST = DEFAULT_HOST
DEFAULT_VISER_PORT = 8080


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", nargs="?", default=None, help="dataset folder (default: the bundled sample)")
    add_cli_arguments(parser)
    parser.add_argument("--model", metavar="FILE", help="ONNX detector (same as --set detector.model=FILE)")
    parser.add_argument("--frame", type=int, default=0, help="frame to start on")
    parser.add_argument("--host", default=LOCALHOST,
                        help="interface viser and rerun bind to (default 127.0.0.1; anything else exposes them)")
    parser.add_argument("--port", type=int, default=DEFAULT_VISER_PORT,
                        help="viser port (the next free one is taken if busy)")
    parser.add_argument("--rerun-port", type=int, default=DEFAULT_GRPC_PORT,
                        help="rerun gRPC port (the next free one is taken if busy)")
    parser.add_argument("--web-port", type=int, default=DEFAULT_WEB_PORT,
                        help="rerun web viewer port (when no display; the next free one if busy)")
    parser.add_argument("--viewer", choices=VIEWERS, default="auto",
                        help="rerun viewer: native where a display exists (auto), web, or none")
    parser.add_argument("--record", metavar="FILE.rrd", help="also save everything logged to this .rrd file")
    parser.add_argument("--params-file", default="hazviz_params.toml",
                        help="default path of the panel's save/load params box")


@dataclass
class App:
    """A running app: viser server, panel, worker and rerun viewer. :meth:`close` stops them all."""

    worker: AppWorker
    server: Any = None
    panel: Any = None
    sink: Any = None
    viewer: Any = None
    urls: dict[str, str] = field(default_factory=dict)

    @property
    def viser_port(self) -> int:
        return int(self.server.get_port())

    def close(self) -> None:
        if self.panel is not None:
            self.panel.close()
        self.worker.stop()
        if self.sink is not None:
            self.sink.close()
        if self.server is not None:
            self.server.stop()
        if self.viewer is not None:
            self.viewer.stop()

    def __enter__(self) -> App:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def start_rerun(dataset: Dataset, *, viewer: str, host: str, grpc_port: int, web_port: int,
                record: str | Path | None = None) -> tuple[RerunSink, Any, dict[str, str]]:
    """A :class:`RerunSink` on a viewer and/or ``record``; returns (sink, viewer process or None, urls)."""
    recording = open_recording("app", viewer=viewer, save=record, host=host, grpc_port=grpc_port,
                               web_port=web_port, memory_limit="25%")
    return RerunSink.on(recording, dataset), recording.viewer, dict(recording.urls)


def start_app(dataset: str | Path | Dataset | None = None, params: Params | None = None, *, frame: int = 0,
              host: str = LOCALHOST, port: int = DEFAULT_VISER_PORT, rerun_port: int = DEFAULT_GRPC_PORT,
              web_port: int = DEFAULT_WEB_PORT,
              viewer: str = "auto", record: str | Path | None = None, sinks: Iterable[Any] = (),
              params_file: str | Path = "hazviz_params.toml", gui: bool = True) -> App:
    """Start the worker, the rerun side and (with ``gui``) the viser server and panel.

    Extra ``sinks`` receive every result too (tests read results from them).
    """
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    worker = AppWorker(ds, params, frame=frame)
    app = App(worker=worker)
    try:
        if viewer != "none" or record:
            app.sink, app.viewer, urls = start_rerun(ds, viewer=viewer, host=host, grpc_port=rerun_port,
                                                     web_port=web_port, record=record)
            app.urls.update(urls)
            worker.add_sink(app.sink)
        for sink in sinks:
            worker.add_sink(sink)
        if gui:
            app.server = viser.ViserServer(host=host, port=port, label="hazviz", verbose=False)
            app.panel = Panel(app.server, worker, params_file=params_file, export=export_recording)
            # viser silently takes the next port when this one is busy: report the real one
            app.urls["viser"] = f"http://{LOCALHOST if host in ('0.0.0.0', LOCALHOST) else host}:{app.viser_port}"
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
        print(f"hazviz app: warning: binding to {args.host} exposes the panel and the viewer to other machines",
              file=sys.stderr)
    try:
        app = start_app(args.dataset, params, frame=args.frame, host=args.host, port=args.port,
                        rerun_port=args.rerun_port, web_port=args.web_port, viewer=args.viewer, record=args.record,
                        params_file=args.params_file)
    except ServerError as exc:
        print(f"hazviz app: error: {exc}", file=sys.stderr)
        return 2
    with app:
        print(f"hazviz app: {len(app.worker.dataset)} frames from {app.worker.dataset.root}")
        print(f"  panel (viser): {app.urls['viser']}")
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
