"""The app's rerun sink: logs each worker result at (``frame``, ``revision``) in one recording.

The frame's content goes through the rerun engineer's :mod:`hazviz.viz.rerun_log`; this module
only adds what the live app needs on top: the ``revision`` timeline (set beside ``frame`` before
anything is logged, so the viewer can scrub revisions of one frame to compare before and after),
a one-line text log per result, and errors in the text log. Static data and the blueprint go out
once per recording, never per result, so a long tuning session does not make the viewer lag.

Only the worker thread calls a sink (rerun's time context is per thread).
"""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import rerun as rr

from hazviz.data.dataset import Dataset
from hazviz.pipeline import FrameResult
from hazviz.viz.blueprint import blueprint
from hazviz.viz.rerun_log import log_frame, log_static

APP_LOG = "/log/app"  # the app's own text log: one line per shown result, and every error
FRAME_TIMELINE = "frame"
REVISION_TIMELINE = "revision"


class RerunSink:
    """Logs results into one :class:`rerun.RecordingStream`.

    Args:
        rec: the stream (already connected to a viewer, a file or memory).
        categories: category id -> name, for the annotation context and labels.
    """

    def __init__(self, rec: rr.RecordingStream, categories: dict[int, str] | None = None):
        self.rec = rec
        self.categories = dict(categories or {})
        self._static_logged = False
        self._inputs_of: str | None = None  # key of the frame whose camera inputs were logged last
        self.results = 0
        self.errors = 0

    # ---- constructors ---------------------------------------------------------------------
    @staticmethod
    def new_stream(application_id: str = "hazviz_app", recording_id: str | None = None) -> rr.RecordingStream:
        return rr.RecordingStream(application_id, recording_id=recording_id or f"app-{uuid.uuid4().hex[:8]}")

    @classmethod
    def to_file(cls, path: str | Path, dataset: Dataset | None = None, **kw: Any) -> RerunSink:
        rec = cls.new_stream(**kw)
        rec.save(str(path), default_blueprint=blueprint())
        return cls(rec, dataset.categories if dataset is not None else None)

    @classmethod
    def in_memory(cls, dataset: Dataset | None = None) -> RerunSink:
        rec = cls.new_stream()
        sink = cls(rec, dataset.categories if dataset is not None else None)
        sink.memory = rec.memory_recording()
        return sink

    @classmethod
    def to_grpc(cls, url: str, dataset: Dataset | None = None) -> RerunSink:
        rec = cls.new_stream()
        rec.connect_grpc(url, default_blueprint=blueprint())
        return cls(rec, dataset.categories if dataset is not None else None)

    @classmethod
    def spawn_viewer(cls, dataset: Dataset | None = None, port: int = 9876) -> RerunSink:
        """Start the native viewer (needs a display) and stream to it."""
        rec = cls.new_stream()
        rec.spawn(port=port, connect=True, default_blueprint=blueprint())
        return cls(rec, dataset.categories if dataset is not None else None)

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
        log_inputs = result.frame.key != self._inputs_of
        log_frame(self.rec, result, class_names=self.categories or None, log_inputs=log_inputs)
        self._inputs_of = result.frame.key
        self.rec.log(APP_LOG, rr.TextLog(
            f"frame {result.frame.index} rev {revision}: {result.summary()}", level=rr.TextLogLevel.INFO))
        self.results += 1

    def log_error(self, message: str, frame: int, revision: int) -> None:
        self._ensure_static()
        self._set_time(frame, revision)
        self.rec.log(APP_LOG, rr.TextLog(message, level=rr.TextLogLevel.ERROR))
        self.errors += 1

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
