"""The panel's "export recording": the worker's current parameters over a frame range into a new .rrd.

An :class:`ExportJob` runs on the worker thread one frame per turn, so a slider moved during a long
export gets its result after at most one export frame; it has its own pipeline (sharing the loaded
detector), so the live frames keep their cache; it reports its progress and can be cancelled.
"""

from __future__ import annotations

import logging
import threading
from concurrent.futures import Future
from pathlib import Path
from typing import Callable, Iterable

from hazviz.pipeline import Pipeline
from hazviz.safe_io import partial_name
from hazviz.viz.app.worker import AppWorker
from hazviz.viz.recording.sink import RerunSink

log = logging.getLogger(__name__)

# (frames done, frames in the range) after each frame; called on the worker thread
Progress = Callable[[int, int], None]


class ExportJob:
    """Frames ``frames`` of ``worker``'s source, with the parameters in force when it was made,
    into a new .rrd at ``path``.

    :meth:`start` queues it on the worker; each turn runs one frame and queues the next, between
    the worker's live requests. :attr:`future` ends with a summary such as ``"12 frames (1 failed)"``
    or, after :meth:`cancel`, ``"cancelled after 3 of 12 frames; kept in NAME.partial.rrd"``.
    Frames that fail are logged as errors in the recording and skipped.
    """

    def __init__(self, worker: AppWorker, path: str | Path, frames: Iterable[int],
                 on_progress: Progress | None = None):
        self.worker = worker
        self.path = Path(path).expanduser()
        self.frames = list(frames)
        self.on_progress = on_progress
        self.params, self.revision = worker.params, worker.status.requested.revision
        self.future: Future = Future()
        self.done = self.failed = 0
        self._next = 0
        self._cancelled = threading.Event()
        self._sink: RerunSink | None = None
        self._pipeline: Pipeline | None = None

    def start(self) -> ExportJob:
        self.worker.submit(self._turn)
        return self

    def cancel(self) -> None:
        """Stop after the frame in progress; the frames so far are kept under :func:`~hazviz.safe_io.partial_name`."""
        self._cancelled.set()

    @property
    def running(self) -> bool:
        return not self.future.done()

    @property
    def cancelled(self) -> bool:
        """Whether it stopped before its last frame, on :meth:`cancel`."""
        return self.future.done() and self._next < len(self.frames)

    def _turn(self) -> None:
        try:
            if self.step():
                self.worker.submit(self._turn)
        except BaseException as exc:  # handed to whoever waits on the future
            if not self.future.done():
                self.future.set_exception(exc)

    def step(self) -> bool:
        """Run the next frame (opening the recording first); True while frames remain. At the end,
        or once cancelled, close the recording and settle :attr:`future`."""
        try:
            if self._sink is None:
                self._pipeline = Pipeline(self.params, detector=self.worker.pipeline.detector(self.params),
                                          cache_size=1)
                self._sink = RerunSink.to_file(self.path, self.worker.dataset)
            if self.worker.stopping:  # the app is quitting (Ctrl-C, SIGTERM): keep what is done
                self._cancelled.set()
            if self._next < len(self.frames) and not self._cancelled.is_set():
                self._run_frame(self.frames[self._next])
                self._next += 1
                if self.on_progress is not None:
                    self.on_progress(self._next, len(self.frames))
                if self._next < len(self.frames) and not self._cancelled.is_set():
                    return True
            self._finish()
        except BaseException:
            self._close_quietly()
            raise
        return False

    def _run_frame(self, index: int) -> None:
        try:
            result = self._pipeline.run(self.worker.dataset[index], self.params)
        except Exception as exc:  # one bad frame must not lose the export
            self._sink.log_error(f"frame {index}: {exc}", index, self.revision)
            self.failed += 1
            return
        self._sink.log_result(result, self.revision)
        self.done += 1

    def _finish(self) -> None:
        sink, self._sink = self._sink, None
        complete = self._next >= len(self.frames)
        sink.close(complete=complete)  # an incomplete one is kept as NAME.partial.rrd
        summary = f"{self.done} frames" + (f" ({self.failed} failed)" if self.failed else "")
        if not complete:
            kept = partial_name(self.path)
            summary = f"cancelled after {self._next} of {len(self.frames)} frames; {summary} kept in {kept.name}"
        self.future.set_result(summary)

    def _close_quietly(self) -> None:
        sink, self._sink = self._sink, None
        if sink is not None:
            try:
                sink.close(complete=False)
            except Exception as exc:  # the error that brought us here is the one to report
                log.warning("export to %s: could not close the recording: %s", self.path, exc)


def export_recording(worker: AppWorker, path: str | Path, frames: Iterable[int]) -> str:
    """Run the worker's current parameters over ``frames`` into a new .rrd at ``path``, all at once
    on the calling thread (the worker's, or a caller's that runs no worker). Returns the summary."""
    job = ExportJob(worker, path, frames)
    while job.step():
        pass
    return job.future.result()
