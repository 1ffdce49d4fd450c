"""A recording's logging thread: the pipeline's thread hands each frame over and goes on.

Encoding and sending a frame to rerun costs as much as running the pipeline on it, so
``hazviz run`` does it in a thread of its own, fed through a bounded queue. A full queue either
makes the producer wait (back-pressure: a file recording never loses a frame) or, for a live
viewer, drops the oldest frame still waiting, which is counted, so the viewer shows the newest
frames and never falls behind without bound.

rerun's time context is per thread: everything a job logs, it logs from the logging thread, so
every job sets its own time. :class:`DropLog` puts a live source's dropped frames in the recording.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import rerun as rr

from hazviz.viz.recording.paths import DROPPED, RUN_LOG

Job = Callable[[], float | None]  # logs something; returns the ms it took (or None)

DEFAULT_CAPACITY = 4  # frames waiting: each holds a FrameResult of a few MB


@dataclass
class QueueCounts:
    """What a :class:`LoggingThread` did.

    Attributes:
        logged: jobs run.
        dropped: droppable jobs discarded because the queue was full (drop mode only).
        wait_ms: per submitted job, the ms the producer waited for room (back-pressure).
        job_ms: per job run, the ms it reported (a frame's :func:`log_frame` time).
    """

    logged: int = 0
    dropped: int = 0
    wait_ms: list[float] = field(default_factory=list)
    job_ms: list[float] = field(default_factory=list)


class LoggingThread:
    """Runs logging jobs in order in one thread, at most ``capacity`` waiting.

    Args:
        capacity: jobs that may wait; :meth:`submit` blocks while that many do (unless ``drop``).
        drop: when full, discard the oldest droppable waiting job instead of waiting (a live
            viewer); the count is in :attr:`counts`. A job submitted with ``droppable=False``
            (an error line, the layout) is never discarded, and waits when nothing droppable does.

    An exception raised by a job stops the thread; :meth:`submit` and :meth:`close` raise it.
    """

    def __init__(self, capacity: int = DEFAULT_CAPACITY, *, drop: bool = False, name: str = "hazviz-logging"):
        if capacity < 1:
            raise ValueError(f"capacity {capacity}: at least one job must be able to wait")
        self.capacity, self.drop = capacity, drop
        self.counts = QueueCounts()
        self._jobs: deque[tuple[Job, bool]] = deque()
        self._cond = threading.Condition()
        self._running = 0  # the job being run (it still holds its frame: capacity counts it)
        self._closing = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def submit(self, job: Job, *, droppable: bool = True) -> bool:
        """Queue ``job``; False when it was dropped at once (never in wait mode). Returns as soon
        as there is room; the time waited is added to ``counts.wait_ms``."""
        t0 = time.perf_counter()
        with self._cond:
            self._raise_error()
            while len(self._jobs) + self._running >= self.capacity:
                if self.drop and self._drop_oldest():
                    break
                if self.drop and droppable and not any(d for _, d in self._jobs):
                    # nothing droppable waits: this frame is the one that goes
                    self.counts.dropped += 1
                    self.counts.wait_ms.append((time.perf_counter() - t0) * 1e3)
                    return False
                self._cond.wait()
                self._raise_error()
            self._jobs.append((job, droppable))
            self._cond.notify_all()
        self.counts.wait_ms.append((time.perf_counter() - t0) * 1e3)
        return True

    def _drop_oldest(self) -> bool:
        for k, (_, droppable) in enumerate(self._jobs):
            if droppable:
                del self._jobs[k]
                self.counts.dropped += 1
                return True
        return False

    def pending(self) -> int:
        """Jobs waiting or running."""
        with self._cond:
            return len(self._jobs) + self._running

    def close(self) -> QueueCounts:
        """Run every job still waiting, end the thread and return the counts; raises a job's error."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join()
        self._raise_error()
        return self.counts

    def _raise_error(self) -> None:
        if self._error is not None:
            raise self._error

    def _work(self) -> None:
        while True:
            with self._cond:
                while not self._jobs and not self._closing:
                    self._cond.wait()
                if not self._jobs:
                    return
                job, _ = self._jobs.popleft()
                self._running = 1
            try:
                ms = job()
            except BaseException as exc:  # handed to the producer, which raises it
                with self._cond:
                    self._error = exc
                    self._jobs.clear()
                    self._running = 0
                    self._cond.notify_all()
                return
            with self._cond:
                self._running = 0
                self.counts.logged += 1
                if ms is not None:
                    self.counts.job_ms.append(float(ms))
                self._cond.notify_all()


@dataclass
class DropLog:
    """A live source's dropped frames in its recording: the count so far as a series, and a
    warning in the run's log at each frame before which frames were dropped."""

    rec: rr.RecordingStream
    shown: int = 0  # the count logged last

    def log(self, frame: int, dropped: int) -> None:
        self.rec.log(DROPPED, rr.Scalars(dropped))
        new, self.shown = dropped - self.shown, max(self.shown, dropped)
        if new > 0:
            self.rec.log(RUN_LOG, rr.TextLog(f"{new} frame{'s' if new != 1 else ''} dropped before frame {frame} "
                                             f"({dropped} so far)", level=rr.TextLogLevel.WARN))
