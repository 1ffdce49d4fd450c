"""The live app's state and its one worker thread.

viser runs GUI callbacks concurrently on a thread pool, and rerun's time context is per thread, so
no callback ever computes or logs. A callback only writes the newest requested state (frame index
and :class:`~hazviz.params.Params`) into one slot and wakes the worker (:meth:`AppWorker.update`,
:meth:`AppWorker.set_frame`). The worker thread owns the :class:`~hazviz.pipeline.Pipeline` and every
sink (rerun logging, the viser scene): it takes whatever is in the slot, runs the pipeline (whose
cache re-runs only the stages the change affects) and hands the result to the sinks. Requests that
arrive while it works overwrite each other (latest wins), so dragging a slider never piles up work,
and the last state processed is always the last state requested.

Nothing here imports viser: the worker is usable and testable with no GUI at all.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

from hazviz.data.frame import Frame
from hazviz.data.sources import FrameSource
from hazviz.errors import USER_ERRORS, ModelError, ParamError
from hazviz.params import DetectorParams, Params
from hazviz.params import STAGES
from hazviz.pipeline import FrameResult, Pipeline

log = logging.getLogger(__name__)


class Sink(Protocol):
    """Receives every good result and every error, always on the worker thread.

    ``revision`` counts the parameter sets requested so far (it grows on every parameter change,
    not on frame steps), so a viewer can put results of one frame side by side, before and after.
    """

    def log_result(self, result: FrameResult, revision: int) -> None: ...

    def log_error(self, message: str, frame: int, revision: int) -> None: ...


class _CallableSink:
    """Adapts a plain ``fn(result, revision)`` callable to :class:`Sink`."""

    def __init__(self, fn: Callable[[FrameResult, int], Any]):
        self.fn = fn

    def log_result(self, result: FrameResult, revision: int) -> None:
        self.fn(result, revision)

    def log_error(self, message: str, frame: int, revision: int) -> None:
        pass


class DetectorLoader:
    """``DetectorParams -> Detector | None`` for :class:`Pipeline`: a missing model never raises.

    The pipeline calls this when ``detector.model`` changes. When the model file is missing or
    unreadable, it returns None (the pipeline then runs the geometry only) and remembers why,
    so the status line can say "no model".
    """

    def __init__(self, categories: Mapping[int, str] | None = None) -> None:
        self.errors: dict[str, str] = {}
        self.categories = categories  # the dataset's, that class names are matched to

    def __call__(self, detector: DetectorParams) -> Any:
        from hazviz.detect.loading import load_detector_for

        try:
            loaded = load_detector_for(detector, self.categories)
        except (ModelError, OSError, ValueError) as exc:
            # the full reason may quote the file (a names file's lines): it goes to the console only
            log.warning("no model, geometry only: %s", exc)
            self.errors[detector.model] = failure_line(detector)
            return None
        self.errors.pop(detector.model, None)
        return loaded


@dataclass(frozen=True)
class Request:
    """One requested app state: what the worker should show."""

    frame: int
    params: Params
    revision: int


@dataclass
class Status:
    """What the worker last did; read by the panel's status line and by tests."""

    requested: Request
    shown: Request | None = None          # the request whose result is on screen
    result: FrameResult | None = None     # the last good result (the one on screen)
    error: str | None = None              # why the newest request could not replace it, if it failed
    note: str | None = None               # a non-fatal remark, e.g. "no model: ..."
    alert: str | None = None              # a lasting problem of the app itself, e.g. "viewer stopped"
    processed: int = 0                    # requests the worker has finished
    skipped: int = 0                      # requests overwritten before the worker got to them
    busy: bool = False
    last_ms: float = 0.0                  # wall time of the last processed request, sinks included
    result_ms: float = 0.0                # the same for the request whose result is on screen
    dropped: int | None = None            # a live source: frames its camera delivered that were never shown

    def markdown(self) -> str:
        """The status line: revision, per-stage times, tile count, cache hits, any error."""
        req = self.requested
        lines = [f"**{self.alert}**"] if self.alert else []
        if self.error:
            lines.append(f"**error:** {self.error}")
        shown = self.shown
        if shown is None:
            lines.append(f"**frame {req.frame}**, rev {req.revision}: working…" if self.busy or not self.error
                         else f"**frame {req.frame}**, rev {req.revision}: nothing to show yet")
        else:
            lines.append(f"**frame {shown.frame}**, rev {shown.revision}"
                         + ("" if shown == req else f" (requested frame {req.frame}, rev {req.revision})"))
        r = self.result
        if r is not None:
            lines.append(r.summary())
            ran = [f"{s.title} {r.timings_ms[s.name]:.0f} ms" for s in STAGES
                   if s.name in r.timings_ms and s.name not in r.cached]
            lines.append((" · ".join(ran) if ran else "all cached") + f" · total {self.result_ms:.0f} ms")
            lines.append(f"cached: {', '.join(s.title for s in STAGES if s.name in r.cached) or 'nothing'}")
        if self.dropped is not None:
            lines.append(f"live: {self.dropped} frame{'s' if self.dropped != 1 else ''} dropped by the camera")
        if self.note:
            lines.append(f"_{self.note}_")
        return "  \n".join(lines)


@dataclass
class _Job:
    fn: Callable[[], Any]
    future: Future = field(default_factory=Future)


class AppWorker:
    """The app's state (frame, parameters, revision) and the thread that computes and logs it.

    Args:
        dataset: the frames to step through.
        params: the starting parameters.
        pipeline: the pipeline to run; by default one with a :class:`DetectorLoader`.
        sinks: receivers of results and errors (objects with ``log_result``/``log_error``, or
            plain ``fn(result, revision)`` callables).
        frame: the starting frame index.

    Thread safety: every public method may be called from any thread. Sinks, listeners and jobs
    run on the worker thread only (or on the caller's thread in :meth:`process_pending`, which is
    meant for tests that run no thread).
    """

    def __init__(self, dataset: FrameSource, params: Params | None = None, *, pipeline: Pipeline | None = None,
                 sinks: tuple[Any, ...] = (), frame: int = 0):
        self.dataset = dataset
        self.loader = DetectorLoader(dataset.categories)
        self.pipeline = pipeline or Pipeline(params, detector=self.loader)
        self.sinks: list[Sink] = []
        for sink in sinks:
            self.add_sink(sink)
        self.listeners: list[Callable[[Status], Any]] = []
        self._cond = threading.Condition()
        self._pending: Request | None = None
        self._jobs: list[_Job] = []
        self._frame_cache: tuple[int, Frame] | None = None
        self._thread: threading.Thread | None = None
        self._stop = False
        first = Request(frame=self._clamp(frame), params=params or Params(), revision=0)
        self.status = Status(requested=first)
        self._pending = first

    # ---- requests: called from GUI callbacks, any thread -------------------------------------
    @property
    def params(self) -> Params:
        """The newest requested parameters (not necessarily processed yet)."""
        return self.status.requested.params

    @property
    def frame(self) -> int:
        return self.status.requested.frame

    @property
    def n_frames(self) -> int:
        return len(self.dataset)

    def update(self, changes: dict[str, Any]) -> Params:
        """Apply ``{"stage.name": value}`` to the newest requested parameters and wake the worker.

        Raises ParamError (naming the parameter) for an invalid value; the requested state is
        then unchanged.
        """
        with self._cond:
            params = self.status.requested.params.update(changes)
            self._request(params=params)
            return params

    def set_params(self, params: Params) -> None:
        """Request a whole parameter set (load a file, reset to defaults)."""
        if not isinstance(params, Params):
            raise ParamError(f"expected Params, got {type(params).__name__}")
        params.check()
        with self._cond:
            self._request(params=params)

    def set_frame(self, index: int) -> int:
        """Request frame ``index`` (clamped to the dataset); returns the index requested."""
        with self._cond:
            index = self._clamp(index)
            self._request(frame=index)
            return index

    def step(self, delta: int) -> int:
        """Request the frame ``delta`` away from the newest requested one, wrapping around."""
        with self._cond:
            return self.set_frame((self.frame + delta) % max(self.n_frames, 1))

    def refresh(self) -> None:
        """Re-run the current request (e.g. after the dataset changed on disk)."""
        with self._cond:
            self._frame_cache = None
            self._pending = self.status.requested
            self._cond.notify_all()

    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn`` on the worker thread, between requests (e.g. an export that logs)."""
        job = _Job(fn)
        with self._cond:
            self._jobs.append(job)
            self._cond.notify_all()
        return job.future

    def _clamp(self, index: int) -> int:
        return int(min(max(int(index), 0), max(len(self.dataset) - 1, 0)))

    def _request(self, frame: int | None = None, params: Params | None = None) -> None:
        # caller holds self._cond
        old = self.status.requested
        new_params = old.params if params is None else params
        revision = old.revision + (new_params != old.params)
        new = Request(frame=old.frame if frame is None else frame, params=new_params, revision=revision)
        if new == old and self._pending is None:
            return  # e.g. a GUI echo of a value we already hold
        if self._pending is not None and self._pending != new:
            self.status.skipped += 1
        self.status.requested = new
        self._pending = new
        self._cond.notify_all()

    # ---- sinks and listeners ------------------------------------------------------------------
    def add_sink(self, sink: Any) -> None:
        self.sinks.append(sink if hasattr(sink, "log_result") else _CallableSink(sink))

    def drop_sink(self, sink: Any, alert: str) -> None:
        """Stop sending to ``sink`` (its receiver is gone) and show ``alert`` in the status from now on."""
        with self._cond:
            self.sinks = [s for s in self.sinks if s is not sink]
            self.status.alert = alert
        self.refresh()  # the listeners (the panel's status line) hear of it at once

    def add_listener(self, fn: Callable[[Status], Any]) -> None:
        """``fn(status)`` runs on the worker thread after every processed request."""
        self.listeners.append(fn)

    # ---- the worker -----------------------------------------------------------------------------
    def start(self) -> AppWorker:
        if self._thread is None:
            self._stop = False
            self._thread = threading.Thread(target=self._loop, name="hazviz-app-worker", daemon=True)
            self._thread.start()
        return self

    @property
    def stopping(self) -> bool:
        """True once :meth:`stop` was asked for: a long job (an export) ends early, incomplete."""
        return self._stop

    def stop(self, timeout: float = 10.0) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self) -> AppWorker:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until every request and job so far is processed; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._pending is not None or self._jobs or self.status.busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._stop and self._pending is None and not self._jobs:
                    self._cond.wait()
                if self._stop:
                    return
            self.process_pending()

    def process_pending(self) -> bool:
        """Process the queued jobs and the newest request, on the calling thread.

        The worker thread calls this; tests without a thread may call it directly. Returns
        whether there was anything to do.
        """
        with self._cond:
            jobs, self._jobs = self._jobs, []
            request, self._pending = self._pending, None
            self.status.busy = True
        try:
            for job in jobs:
                self._run_job(job)
            if request is not None:
                self._process(request)
        finally:
            with self._cond:
                self.status.busy = False
                self.status.dropped = getattr(self.dataset, "dropped", None)
                self._cond.notify_all()
        if request is not None:
            for fn in self.listeners:
                try:
                    fn(self.status)
                except Exception:  # a broken listener must not stop the worker
                    log.exception("status listener failed")
        return bool(jobs) or request is not None

    def _run_job(self, job: _Job) -> None:
        try:
            job.future.set_result(job.fn())
        except BaseException as exc:  # the caller decides via the future
            job.future.set_exception(exc)

    def load_frame(self, index: int) -> Frame:
        """Frame ``index``, decoded once and kept while only parameters change."""
        if self._frame_cache is None or self._frame_cache[0] != index:
            self._frame_cache = None
            self._frame_cache = (index, self.dataset[index])
        return self._frame_cache[1]

    def _process(self, request: Request) -> None:
        t0 = time.perf_counter()
        error: str | None = None
        result: FrameResult | None = None
        try:
            frame = self.load_frame(request.frame)
            result = self.pipeline.run(frame, request.params)
        except (*USER_ERRORS, IndexError) as exc:
            error = f"frame {request.frame}: {exc}"
        except Exception as exc:  # a stage bug must not kill the app either; keep the traceback
            log.error("pipeline failed on frame %d:\n%s", request.frame, traceback.format_exc())
            error = f"frame {request.frame}: {type(exc).__name__}: {exc}"
        if result is not None and result.planes.reason:
            error = f"frame {request.frame}: no plane: {result.planes.reason}"
            result = None
        model_error = self.loader.errors.get(request.params.detector.model)
        notes = [f"no model, geometry only: {model_error}" if model_error else None,
                 # the panel shows the requested tile size; say when the model's input overrode it
                 result.tile_fit.message() if result is not None and result.tile_fit is not None else None]
        note = "; ".join(n for n in notes if n) or None
        if result is not None:
            for sink in self.sinks:
                try:
                    sink.log_result(result, request.revision)
                except Exception as exc:
                    log.error("sink %s failed:\n%s", type(sink).__name__, traceback.format_exc())
                    error = f"logging failed: {type(exc).__name__}: {exc}"
        if error is not None:
            for sink in self.sinks:
                try:
                    sink.log_error(error, request.frame, request.revision)
                except Exception:
                    log.exception("sink %s failed to log an error", type(sink).__name__)
        with self._cond:
            st = self.status
            st.error, st.note = error, note
            if result is not None:
                st.result, st.shown = result, request
            st.processed += 1
            st.last_ms = (time.perf_counter() - t0) * 1e3
            if result is not None:
                st.result_ms = st.last_ms


def failure_line(detector: DetectorParams, limit: int = 100) -> str:
    """Why ``detector`` did not load, as the status line may show it: which file is missing, or only
    that it did not load. Never the loader's message, which may quote a file's content."""
    from hazviz.detect.classify import AUTO, SHIPPED

    files = (("detector.model", detector.model), ("detector.names", detector.names),
             ("detector.classifier", detector.classifier))
    for key, value in files:
        if value and value not in (AUTO, SHIPPED) and not Path(value).is_file():
            return f"{key} {_cut(value, limit)}: no such file"
    return f"{_cut(detector.model, limit) or 'the shipped model'} did not load (the reason is in the console)"


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"
