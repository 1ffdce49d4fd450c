"""Where a recording goes: one application id, a fresh recording id per run, its sinks and its viewer.

``hazviz run``, ``hazviz demo``, ``hazviz app``, ``hazviz eval --log`` and ``hazviz bench`` all open
their stream here, so every recording opens in the viewer as the same application with the same
blueprint, and every run is a recording of its own. Sinks: an .rrd file, rerun's web viewer served on
localhost, a running viewer (gRPC URL), the native viewer (where a display exists), or memory.
"""

from __future__ import annotations

import os
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun as rr

from hazviz.viz import server as rerun_server
from hazviz.viz.blueprint import blueprint

APPLICATION_ID = "hazviz"
VIEWERS = ("auto", "native", "web", "none")
# The file sink keeps its footer (the chunk index that makes random access fast) in memory until the
# end, about 0.3 MB per 720p frame: longer runs go without it so that memory stays flat (rerun's
# viewer and ``RrdReader.stream()`` read such files all the same).
FOOTER_MAX_FRAMES = 300


def has_display() -> bool:
    """Whether a native window can open: always on macOS and Windows, on Linux with X11 or Wayland."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def new_stream(name: str) -> rr.RecordingStream:
    """A stream of the ``hazviz`` application with a fresh recording id that starts with ``name``."""
    return rr.RecordingStream(APPLICATION_ID, recording_id=f"{name}-{uuid.uuid4().hex[:8]}")


@dataclass
class Recording:
    """An open stream with its sinks. :meth:`close` flushes it and stops a viewer it started
    (a native viewer started detached stays open: it is the user's window)."""

    rec: rr.RecordingStream
    viewer: rerun_server.RerunServer | None = None
    path: Path | None = None
    memory: Any = None  # the MemorySink when nothing else receives the stream (keep it: dropped, it discards)
    urls: dict[str, str] = field(default_factory=dict)
    stop_viewer: bool = True

    def close(self) -> None:
        self.rec.disconnect()  # flushes what is buffered into every sink, then closes them
        if self.viewer is not None and self.stop_viewer:
            self.viewer.stop()


def open_recording(name: str, *, viewer: str = "none", save: str | Path | None = None, connect: str | None = None,
                   host: str = rerun_server.DEFAULT_HOST, grpc_port: int = rerun_server.DEFAULT_GRPC_PORT,
                   web_port: int = rerun_server.DEFAULT_WEB_PORT, memory_limit: str | None = None,
                   frames: int | None = None, detach: bool = False, with_blueprint: bool = True,
                   layout: str = "default", step: int = 1) -> Recording:
    """Open a stream named ``name`` and attach every sink asked for; memory when none is.

    Args:
        viewer: ``native`` starts rerun's native viewer, ``web`` serves the web viewer, both bound to
            ``host`` on the next free ports from ``grpc_port``/``web_port``; ``auto`` is native where
            :func:`has_display`, else web; ``none`` starts no viewer.
        save: also write an .rrd file here (its folder is created).
        connect: also stream to a viewer already running at this gRPC URL.
        memory_limit: the viewer's buffer limit (e.g. ``"2GB"``, ``"25%"``); the oldest data goes first.
        frames: how many frames will be logged, when known: a saved file beyond
            :data:`FOOTER_MAX_FRAMES` frames is written without its index footer.
        detach: leave a native viewer open after this process (and :meth:`Recording.close`) ends.
        with_blueprint: send the pipeline's blueprint (:func:`~hazviz.viz.blueprint.blueprint`); off
            for recordings of other entities, which the viewer then lays out itself.
        layout, step: which blueprint (``default`` or ``talk``, opened at talk step ``step``).

    Raises:
        ValueError: an unknown ``viewer``.
        rerun_server.ServerError: the viewer could not start.
    """
    if viewer not in VIEWERS:
        raise ValueError(f"viewer {viewer!r}: expected one of {', '.join(VIEWERS)}")
    rec = new_stream(name)
    if viewer == "auto":
        viewer = "native" if has_display() else "web"
    out = Recording(rec, stop_viewer=not (detach and viewer == "native"))
    if viewer == "native":
        out.viewer = rerun_server.start_native_viewer(host, grpc_port, memory_limit=memory_limit, detach=detach)
        out.urls["rerun"] = f"native viewer, listening on {out.viewer.grpc_url}"
    elif viewer == "web":
        out.viewer = rerun_server.start(host, grpc_port, web_port, memory_limit=memory_limit)
        out.urls["rerun"] = str(out.viewer.web_url)
    grpc_urls = ([out.viewer.grpc_url] if out.viewer is not None else []) + ([connect] if connect else [])
    if save is not None:
        out.path = Path(save)
        out.path.parent.mkdir(parents=True, exist_ok=True)
        out.urls["recording"] = str(out.path)
    footer = frames is None or frames <= FOOTER_MAX_FRAMES
    bp = blueprint(layout=layout, step=step) if with_blueprint else None
    try:
        if out.path is not None and not grpc_urls:
            if not footer:
                print(f"hazviz: {frames} frames: writing {out.path} without its index footer to keep memory flat",
                      file=sys.stderr)
            rec.save(out.path, default_blueprint=bp, write_footer=footer)
        elif out.path is None and len(grpc_urls) == 1:
            rec.connect_grpc(grpc_urls[0], default_blueprint=bp)
        elif grpc_urls:
            sinks = [rr.GrpcSink(url) for url in grpc_urls] + ([rr.FileSink(str(out.path))] if out.path else [])
            rec.set_sinks(*sinks, default_blueprint=bp)
        else:
            out.memory = rec.memory_recording()
    except BaseException:
        if out.viewer is not None:
            out.viewer.stop()
        raise
    return out
