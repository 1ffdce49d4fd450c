"""Where a recording goes: one application id, a fresh recording id per run, its sinks and its viewer.

``hazviz run``, ``hazviz demo``, ``hazviz app``, ``hazviz eval --log`` and ``hazviz bench`` all open
their stream here, so every recording opens in the viewer as the same application with the same
blueprint, and every run is a recording of its own. Sinks: an .rrd file, rerun's web viewer served on
localhost, a running viewer (gRPC URL), the native viewer (where a display exists), or memory.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import rerun as rr

from hazviz.errors import RecordingError
from hazviz.net import NoAnswer, abandon, bounded_call, probe_grpc
from hazviz.safe_io import check_writable, partial_name
from hazviz.viz.recording import viewer as rerun_server
from hazviz.viz.recording.blueprint import blueprint
from hazviz.viz.recording.frame_logger import FrameLogger

log = logging.getLogger(__name__)

APPLICATION_ID = "hazviz"
VIEWERS = ("auto", "native", "web", "none")
# The file sink keeps its footer (the chunk index that makes random access fast) in memory until the
# end, about 0.3 MB per 720p frame: longer runs go without it so that memory stays flat (rerun's
# viewer and ``RrdReader.stream()`` read such files all the same).
FOOTER_MAX_FRAMES = 300
# rerun's own waits default to 1e38 s, and a viewer that accepts but never answers holds its
# calls (connect, flush, disconnect) in native code past any timeout and Ctrl-C: every one is bounded
CONNECT_TIMEOUT_S = 3.0   # connect and the server's first byte, together
FLUSH_TIMEOUT_S = 15.0    # everything logged reaching a viewer; also the bound on attaching and closing
VIEWER_SCHEMES = {"rerun": 443, "rerun+http": 80, "rerun+https": 443}  # scheme -> port when none is given


def check_viewer_url(url: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Raise :class:`RecordingError`, naming ``url``, unless it is a rerun gRPC URL whose server
    answers the gRPC handshake within ``timeout`` seconds (connect and first byte together)."""
    parts = urlsplit(url)
    try:
        port = parts.port or VIEWER_SCHEMES.get(parts.scheme)
    except ValueError:
        port = None
    if parts.scheme not in VIEWER_SCHEMES or not parts.hostname or not port:
        raise RecordingError(f"{url!r}: not a viewer URL (expected e.g. rerun+http://127.0.0.1:9876/proxy)")
    try:
        probe_grpc(parts.hostname, port, timeout, tls=parts.scheme != "rerun+http")
    except NoAnswer as exc:
        raise RecordingError(f"{url}: no viewer reachable at {parts.hostname}:{port} ({exc})") from None


def has_display() -> bool:
    """Whether a native window can open: always on macOS and Windows, on Linux with X11 or Wayland."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


# A stream that only a file (or memory) receives is cut into chunks this big or this old: rerun's
# defaults (2 MiB or 200 ms) cut a frame's ~90 entities into a chunk each several times a second,
# about 14x the chunks a file needs, which `rerun rrd stats` calls unoptimised. A viewer keeps the
# defaults: it must see each frame as it comes.
FILE_CHUNK_BYTES = 16 << 20
FILE_CHUNK_SECONDS = 30.0  # a slow run (a loaded machine, a live replay) spans few ticks


def file_batching() -> rr.ChunkBatcherConfig:
    """The chunk batching of a stream that no viewer watches (see :data:`FILE_CHUNK_BYTES`)."""
    return rr.ChunkBatcherConfig(flush_tick=FILE_CHUNK_SECONDS, flush_num_bytes=FILE_CHUNK_BYTES)


def new_stream(name: str, batching: rr.ChunkBatcherConfig | None = None) -> rr.RecordingStream:
    """A stream of the ``hazviz`` application with a fresh recording id that starts with ``name``;
    ``batching``: rerun's chunk batcher thresholds (default rerun's own)."""
    return rr.RecordingStream(APPLICATION_ID, recording_id=f"{name}-{uuid.uuid4().hex[:8]}", batcher_config=batching)


@dataclass
class Recording:
    """An open stream with its sinks. :meth:`close` flushes it and stops a viewer it started
    (a native viewer started detached stays open: it is the user's window).

    A saved file is written to a hidden temp file beside ``path`` and renamed to ``path`` by
    :meth:`close` when it is complete, so a reader never meets a half-written recording under the
    final name; an incomplete one is kept as ``NAME.partial.rrd`` (``kept`` says where it went)."""

    rec: rr.RecordingStream
    viewer: rerun_server.RerunServer | None = None
    path: Path | None = None
    memory: Any = None  # the MemorySink when nothing else receives the stream (keep it: dropped, it discards)
    urls: dict[str, str] = field(default_factory=dict)
    stop_viewer: bool = True
    writing: Path | None = None  # the temp file behind ``path`` until close
    kept: Path | None = None  # where close put the file: ``path``, or its partial name
    stuck: bool = False  # a flush to a viewer failed: rerun cannot close that stream any more

    @property
    def networked(self) -> bool:
        """Whether a gRPC sink (a viewer of ours, or ``connect``) receives the stream."""
        return self.viewer is not None or "connect" in self.urls

    def _where(self) -> str:
        return self.urls.get("connect") or self.urls.get("rerun") or str(self.path or "the viewer")

    def flush(self, timeout: float = FLUSH_TIMEOUT_S) -> None:
        """Wait at most ``timeout`` s for everything logged to reach the sinks; RecordingError if not."""
        try:
            if self.networked:  # rerun's own timeout does not hold against a server that stopped answering
                bounded_call(lambda: self.rec.flush(timeout_sec=timeout), timeout + 1.0, f"flush to {self._where()}")
            else:
                self.rec.flush(timeout_sec=timeout)
        except (RuntimeError, TimeoutError) as exc:
            if self.networked:
                self.stuck = True
                abandon(f"the stream to {self._where()}")
            raise RecordingError(f"{self._where()}: the recording did not get through within {timeout:.0f} s "
                                 f"({exc})") from None

    def close(self, timeout: float = FLUSH_TIMEOUT_S, complete: bool | None = None, warn: bool = True) -> None:
        """Flush (at most ``timeout`` s), close every sink, put the file in place, stop the viewer;
        all of it even when the flush fails (whose RecordingError is raised at the end). A stream
        whose viewer stopped answering is left to :func:`hazviz.net.exit_if_abandoned`.

        The file gets its name only when the recording is complete: ``complete`` is not False, no
        exception is on its way through the caller (a ``finally`` after an error or Ctrl-C) and the
        flush got everything to disk (a full disk fails it). Otherwise it is kept as
        ``NAME.partial.rrd``, named in the error on its way (its one line) or else in a warning
        (unless not ``warn``: the caller says it)."""
        in_flight = sys.exc_info()[1]
        complete = complete is not False and in_flight is None
        flushed = False
        try:
            if not self.stuck:  # its failed flush was reported already
                self.flush(timeout)
                flushed = True
        except BaseException as exc:
            in_flight = exc  # the error the caller will print: it names the kept file
            raise
        finally:
            try:
                closed = flushed or not self.networked  # a stuck gRPC sink would hold disconnect forever
                if closed:
                    self._disconnect(timeout, flushed)
                FrameLogger.release(self.rec)
                self._put_file_in_place(complete and flushed, in_flight, warn)
            finally:
                if self.viewer is not None and self.stop_viewer:
                    self.viewer.stop()

    def _disconnect(self, timeout: float, flushed: bool) -> None:
        if not self.networked and flushed:
            self.rec.disconnect()
            return
        if not self.networked:  # a file sink whose write failed (a full disk) may never close
            with contextlib.suppress(TimeoutError):  # left to exit_if_abandoned; the flush's error is the one to report
                bounded_call(self.rec.disconnect, CONNECT_TIMEOUT_S, f"close {self.path}")
            return
        try:
            bounded_call(self.rec.disconnect, max(timeout, CONNECT_TIMEOUT_S), f"disconnect from {self._where()}")
        except TimeoutError:
            raise RecordingError(f"{self._where()}: the viewer did not close the stream within {timeout:.0f} s") from None


    def _put_file_in_place(self, complete: bool, in_flight: BaseException | None, warn: bool) -> None:
        if self.writing is None or self.path is None or not self.writing.exists():
            return
        self.kept = self.path if complete else partial_name(self.path)
        os.replace(self.writing, self.kept)
        self.writing = None
        if complete:
            return
        if isinstance(in_flight, Exception):  # the CLI prints its notes in the error's one line
            in_flight.__notes__ = [*getattr(in_flight, "__notes__", []), f"the recording so far is kept as {self.kept}"]
        elif warn:
            log.warning("%s: the recording is incomplete (interrupted or not all of it reached the disk); "
                        "kept as %s", self.path, self.kept)


def open_recording(name: str, *, viewer: str = "none", save: str | Path | None = None, connect: str | None = None,
                   host: str = rerun_server.DEFAULT_HOST, grpc_port: int = rerun_server.DEFAULT_GRPC_PORT,
                   web_port: int = rerun_server.DEFAULT_WEB_PORT, memory_limit: str | None = None,
                   frames: int | None = None, detach: bool = False,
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
        layout, step: which of the pipeline's blueprints (:func:`~hazviz.viz.recording.blueprint.blueprint`) to
            send: ``default`` or ``talk``, opened at talk step ``step``.

    Raises:
        ValueError: an unknown ``viewer``.
        rerun_server.ServerError: the viewer could not start.
    """
    if viewer not in VIEWERS:
        raise ValueError(f"viewer {viewer!r}: expected one of {', '.join(VIEWERS)}")
    if viewer == "auto":
        viewer = "native" if has_display() else "web"
    bp = blueprint(layout=layout, step=step)  # a bad layout fails before a viewer starts
    watched = viewer != "none" or connect is not None
    out = Recording(new_stream(name, None if watched else file_batching()),
                    stop_viewer=not (detach and viewer == "native"))
    _start_viewer(out, viewer, host, grpc_port, web_port, memory_limit, detach)
    try:
        if connect:
            check_viewer_url(connect)  # rerun itself would wait forever
            out.urls["connect"] = connect
        if save is not None:
            out.path = check_writable(save, "recording")
            out.writing = out.path.with_name(f".{out.path.name}.{uuid.uuid4().hex[:8]}.partial")
            out.urls["recording"] = str(out.path)
        try:
            if out.networked:
                bounded_call(lambda: _attach_sinks(out, connect, frames, bp), FLUSH_TIMEOUT_S,
                             f"connect to {out._where()}")
            else:
                _attach_sinks(out, connect, frames, bp)
        except RuntimeError as exc:  # rerun's own refusal: a malformed URL, a file it cannot create
            raise RecordingError(f"{connect or out.path or 'recording'}: {exc}") from None
        except TimeoutError:
            raise RecordingError(f"{out._where()}: the viewer took the connection but did not take the "
                                 f"recording within {FLUSH_TIMEOUT_S:.0f} s") from None
    except BaseException:
        if out.viewer is not None:
            out.viewer.stop()
        if out.writing is not None:
            with contextlib.suppress(OSError):
                out.writing.unlink()
        raise
    return out


def _start_viewer(out: Recording, viewer: str, host: str, grpc_port: int, web_port: int,
                  memory_limit: str | None, detach: bool) -> None:
    """Start the ``native`` or ``web`` viewer (none for ``none``) for ``out``."""
    if viewer == "native":
        out.viewer = rerun_server.start_native_viewer(host, grpc_port, memory_limit=memory_limit, detach=detach)
        out.urls["rerun"] = f"native viewer, listening on {out.viewer.grpc_url}"
    elif viewer == "web":
        out.viewer = rerun_server.start(host, grpc_port, web_port, memory_limit=memory_limit)
        out.urls["rerun"] = str(out.viewer.web_url)


def _attach_sinks(out: Recording, connect: str | None, frames: int | None, bp: Any) -> None:
    """Send ``out``'s stream, with the blueprint ``bp``, to its viewer, ``connect`` and its file;
    to memory when there is none of them."""
    rec = out.rec
    grpc_urls = ([out.viewer.grpc_url] if out.viewer is not None else []) + ([connect] if connect else [])
    if out.path is not None and not grpc_urls:
        footer = frames is None or frames <= FOOTER_MAX_FRAMES
        if not footer:
            print(f"hazviz: {frames} frames: writing {out.path} without its index footer to keep memory flat",
                  file=sys.stderr)
        rec.save(out.writing, default_blueprint=bp, write_footer=footer)
    elif out.path is None and len(grpc_urls) == 1:
        rec.connect_grpc(grpc_urls[0], default_blueprint=bp)
    elif grpc_urls:
        sinks = [rr.GrpcSink(url) for url in grpc_urls] + ([rr.FileSink(str(out.writing))] if out.path else [])
        rec.set_sinks(*sinks, default_blueprint=bp)
    else:
        out.memory = rec.memory_recording()
