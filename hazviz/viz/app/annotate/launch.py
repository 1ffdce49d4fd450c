"""``hazviz annotate SOURCE [--annotations FILE] [--import EXPORT [--force]]``: label a recording's
frames in its rectified views, or take labels made elsewhere.

A command of its own rather than a flag of ``hazviz app``: it writes the source's ground truth,
needs a recorded source (a live camera's frames are gone once seen) and starts no rerun viewer.

The annotation file is the source's own sidecar (``annotations.json`` inside a folder source,
``NAME.annotations.json`` beside a bag file), where ``hazviz eval``, ``sweep`` and ``app`` find
it with no flag; ``--annotations FILE`` names another one, which must lie inside ``--out-dir``
(the one folder the panel writes) or be that sidecar. The browser never names a path.
"""

from __future__ import annotations

import argparse
import logging
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hazviz.data.sources import open_source
from hazviz.data.sources.base import sidecar_annotations
from hazviz.data.sources.cli import add_source_arguments, source_options, source_spec
from hazviz.errors import OutputError, ParamError
from hazviz.flags import port_number
from hazviz.labelling.interchange import read_export
from hazviz.labelling.store import FrameSlot, LabelStore
from hazviz.params import Params
from hazviz.params_cli import add_cli_arguments, add_model_arguments, from_cli
from hazviz.safe_io import check_writable
from hazviz.viz.app.annotate.panel import AnnotationPanel
from hazviz.viz.app.launch import DEFAULT_VISER_PORT, LOCALHOST, App, _interrupt
from hazviz.viz.app.panel import DEFAULT_OUT_DIR, Panel
from hazviz.viz.app.viser_server import new_token, panel_url, start_viser
from hazviz.viz.app.worker import AppWorker

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser, required=True)
    add_cli_arguments(parser)
    add_model_arguments(parser)
    parser.add_argument("--import", dest="import_file", metavar="EXPORT",
                        help="write the labels of a COCO file exported by CVAT or Label Studio to the annotation file, "
                             "matched to the source's frames, sizes and classes, then exit")
    parser.add_argument("--force", action="store_true", help="with --import: replace an existing annotation file")
    parser.add_argument("--frame", type=int, default=0, help="frame to start on")
    parser.add_argument("--host", default=LOCALHOST,
                        help="interface viser binds to (default 127.0.0.1; anything else exposes the panel)")
    parser.add_argument("--port", type=port_number, default=DEFAULT_VISER_PORT,
                        help="viser port (the next free one is taken if busy)")
    parser.add_argument("--out-dir", default=str(DEFAULT_OUT_DIR), metavar="DIR",
                        help=f"the one folder the panel writes (params; --annotations FILE may lie here; default {DEFAULT_OUT_DIR})")
    parser.add_argument("--params-file", default="hazviz_params.toml",
                        help="default name in the panel's save/load params box, inside --out-dir")


def annotation_target(given: str | Path | None, source_root: Path, out_dir: str | Path) -> Path:
    """The annotation file: the source's sidecar, or ``given`` when it is that sidecar or lies
    inside ``out_dir``; OutputError naming both places otherwise."""
    sidecar = sidecar_annotations(Path(source_root))
    if given is None:
        return sidecar
    path = Path(given).expanduser()
    if path.resolve() == sidecar.resolve():
        return sidecar
    if Path(out_dir).expanduser().resolve() in path.resolve().parents:
        return path
    raise OutputError(f"--annotations {given}: the annotation file is the source's own ({sidecar}) or lies inside "
                      f"--out-dir ({out_dir})")


def new_slots(source: Any) -> list[FrameSlot]:
    """Each frame's place in a new annotation file: image id = frame index + 1."""
    return [FrameSlot(stem, source.image_file_name(i), i + 1) for i, stem in enumerate(source.stems)]


def import_export(source: Any, export: str | Path, target: Path, *, force: bool = False) -> tuple[int, int]:
    """Write the labels of ``export`` (a CVAT or Label Studio COCO file) to ``target`` for ``source``;
    returns (frames, signs). An existing ``target`` is replaced only with ``force``."""
    if target.exists() and not force:
        raise OutputError(f"{target}: exists; pass --force to replace it with the labels of {export}")
    size = (source.intrinsics.width, source.intrinsics.height)
    labels = read_export(export, source.stems, [source.image_file_name(i) for i in range(len(source))], size)
    store = LabelStore(target, new_slots(source), size)
    for index, frame_labels in labels.items():
        store.set(index, frame_labels, save=False)
    store.save(overwrite=True)
    return len(labels), sum(len(f.labels) for f in labels.values())


@dataclass
class AnnotateApp:
    """A running annotation app: the tuning app's parts (:class:`App`) and the annotation panel."""

    app: App
    annotation: AnnotationPanel

    @property
    def urls(self) -> dict[str, str]:
        return self.app.urls

    @property
    def worker(self) -> AppWorker:
        return self.app.worker

    def close(self) -> None:
        self.app.close()

    def __enter__(self) -> AnnotateApp:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def start_annotate(source: Any, store: LabelStore, params: Params | None = None, *, frame: int = 0,
                   host: str = LOCALHOST, port: int = DEFAULT_VISER_PORT, out_dir: str | Path = DEFAULT_OUT_DIR,
                   params_file: str | Path = "hazviz_params.toml") -> AnnotateApp:
    """Start the worker, the viser server, the annotation panel and (below it) the tuning panel,
    whose parameters change the proposals. ``urls["viser"]`` carries the session token."""
    worker = AppWorker(source, params, frame=frame)
    app = App(worker=worker)
    try:
        app.token = new_token()
        app.server = start_viser(host, port, app.token)
        # a fixed side panel: the canvas is the rest of the page, and no control hides a sign
        app.server.gui.configure_theme(dark_mode=True)
        app.server.gui.main_panel.dock_right()
        annotation = AnnotationPanel(app.server, worker, store, reload=lambda: LabelStore.for_source(source, store.path))
        app.panel = Panel(app.server, worker, params_file=params_file, out_dir=out_dir, scene=False)
        app.urls["viser"] = panel_url(LOCALHOST if host in ("0.0.0.0", LOCALHOST) else host, app.viser_port, app.token)
        worker.start()
    except BaseException:
        app.close()
        raise
    return AnnotateApp(app, annotation)


def main(args: argparse.Namespace) -> int:
    params = from_cli(args)
    options = {k: v for k, v in source_options(args).items() if v is not None and k != "annotations"}
    spec = source_spec(args)
    if spec == "realsense":
        raise ParamError("annotate needs a recorded source (a live camera's frames are gone once seen): record it, "
                         "or hazviz import realsense DIR --frames 0:N, then annotate DIR")
    source = open_source(spec, **options)
    try:
        target = annotation_target(args.annotations, source.root, args.out_dir)
        if args.import_file:
            frames, signs = import_export(source, args.import_file, target, force=args.force)
            print(f"hazviz annotate: {frames} frames and {signs} signs of {args.import_file} -> {target}")
            return 0
        store = LabelStore.for_source(source, target)
        check_writable(target, "annotation file")
        if args.host != LOCALHOST:
            log.warning("binding to %s exposes the panel to other machines", args.host)
        running = start_annotate(source, store, params, frame=args.frame, host=args.host, port=args.port,
                                 out_dir=args.out_dir, params_file=args.params_file)
        with running:
            print(f"hazviz annotate: {len(source)} frames from {source.root}; {store.labelled} labelled")
            print(f"  labels: {target}{'' if target.exists() else ' (written at the first change)'}")
            print(f"  panel (viser): {running.urls['viser']}")
            print("  (the panel answers this URL only: its token is this session's key)")
            print("Ctrl-C to quit; every change is already saved.", flush=True)
            signal.signal(signal.SIGTERM, _interrupt)
            try:
                while True:
                    time.sleep(1.0)
            except KeyboardInterrupt:
                print("\nhazviz annotate: stopping")
    finally:
        source.close()
    return 0
