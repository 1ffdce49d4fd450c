"""The app's rerun sink: logs each worker result at (``frame``, ``revision``) in one recording.

The frame's content goes through :mod:`hazviz.viz.recording.frame_logger`, the same entities ``hazviz run``
writes, its one-line text log per result included; on top of it this sink sets the ``revision``
timeline beside ``frame`` before anything is logged (so the viewer can scrub revisions of one frame to
compare before and after) and puts errors in the same text log, one line each. Static data goes out once per recording, never
per result, so a long tuning session does not make the viewer lag.

Only the worker thread calls a sink (rerun's time context is per thread).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import rerun as rr

from hazviz.data.sources import FrameSource
from hazviz.pipeline import FrameResult
from hazviz.viz.recording.frame_logger import FrameLogger
from hazviz.viz.recording.log_queue import DropLog
from hazviz.viz.recording.paths import FRAME_TIMELINE, LOG, REVISION_TIMELINE
from hazviz.viz.recording.static import log_static
from hazviz.viz.recording.stream import FLUSH_TIMEOUT_S, Recording, open_recording


class RerunSink:
    """Logs results into one :class:`rerun.RecordingStream`.

    Args:
        rec: the stream (already connected to a viewer, a file or memory).
        categories: category id -> name, for the annotation context and labels.
    """

    def __init__(self, rec: rr.RecordingStream, categories: dict[int, str] | None = None,
                 recording: Recording | None = None):
        self.rec = rec
        self.categories = dict(categories or {})
        self.recording = recording  # closed with the sink (it may hold a viewer)
        self._static_logged = False
        self.logger = FrameLogger.of(rec)
        self.results = 0
        self.errors = 0
        self.live: Any = None  # a live source, whose dropped frames are logged beside each result
        self._drops: DropLog | None = None

    @classmethod
    def on(cls, recording: Recording, dataset: FrameSource | None = None) -> RerunSink:
        sink = cls(recording.rec, dataset.categories if dataset is not None else None, recording)
        if dataset is not None and hasattr(dataset, "dropped"):
            sink.live, sink._drops = dataset, DropLog(recording.rec)
        return sink

    @classmethod
    def to_file(cls, path: str | Path, dataset: FrameSource | None = None) -> RerunSink:
        return cls.on(open_recording("app", save=path), dataset)

    @classmethod
    def in_memory(cls, dataset: FrameSource | None = None) -> RerunSink:
        return cls.on(open_recording("app"), dataset)

    @property
    def memory(self):
        """The in-memory sink (``drain_as_bytes()``) of :meth:`in_memory`, else None."""
        return self.recording.memory if self.recording is not None else None

    # ---- Sink protocol ------------------------------------------------------------------------
    def _set_time(self, frame: int, revision: int) -> None:
        self.rec.set_time(FRAME_TIMELINE, sequence=int(frame))
        self.rec.set_time(REVISION_TIMELINE, sequence=int(revision))

    def _ensure_static(self) -> None:
        if self._static_logged:
            return
        self._static_logged = True
        log_static(self.rec, self.categories)

    def log_result(self, result: FrameResult, revision: int) -> None:
        self._ensure_static()
        self._set_time(result.frame.index, revision)
        # A parameter change leaves the camera image and depth as they are: the viewer's latest-at
        # query still finds them, and re-encoding them cost ~18 ms of every slider move.
        self.logger.log(result, class_names=self.categories or None,
                        log_inputs=result.frame.key != self.logger.inputs_of)
        if self._drops is not None:
            self._drops.log(result.frame.index, self.live.dropped)
        self.results += 1

    def log_error(self, message: str, frame: int, revision: int) -> None:
        self._ensure_static()
        self._set_time(frame, revision)
        self.rec.log(LOG, rr.TextLog(message, level=rr.TextLogLevel.ERROR))
        self.errors += 1

    def close(self, timeout: float = FLUSH_TIMEOUT_S, complete: bool | None = None) -> None:
        """Flush (waiting at most ``timeout`` s; RecordingError past it) and close the recording; a
        file recording that is not ``complete`` is kept as ``NAME.partial.rrd`` (:meth:`Recording.close`)."""
        if self.recording is not None:
            self.recording.close(timeout, complete)
        else:
            try:
                self.rec.flush(timeout_sec=timeout)
            finally:
                self.rec.disconnect()
                FrameLogger.release(self.rec)
