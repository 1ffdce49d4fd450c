"""Many frames through one :class:`~hazviz.pipeline.Pipeline`: :func:`run_frames` reads and runs
them in order, overlapping each frame's geometry and baselines with the previous frame's detector
(what ``hazviz run`` uses); :func:`run_overlapped` is the same over frames already read."""

from __future__ import annotations

import contextlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Collection, Iterable, Iterator

from hazviz.data.frame import Frame
from hazviz.params import Params
from hazviz.pipeline import FrameResult, Pipeline, check_outputs


@dataclass(frozen=True)
class FrameRun:
    """One frame of :func:`run_frames`: its index and its result, or the error that stopped it."""

    index: int
    result: FrameResult | None
    error: BaseException | None = None


def run_frames(pipeline: Pipeline, read: Callable[[int], Frame], indices: Iterable[int], params: Params | None = None,
               outputs: Collection[str] | None = None, *, overlap: bool = True,
               errors: tuple[type[BaseException], ...] = ()) -> Iterator[FrameRun]:
    """:meth:`Pipeline.run` on ``read(i)`` for each index, in order. With ``overlap``, frame t+1 is
    read and all but its detector and merge (geometry, baselines) run in a second thread beside
    frame t's detector, merge and whatever the caller does with it (logging); onnxruntime, OpenCV
    and numpy release the GIL. The results are the serial path's (the second call hits the cache)
    and carry the real stage times. An error of an ``errors`` type is yielded as its frame's
    :class:`FrameRun` and the run goes on; any other error is raised."""
    ahead = tuple(o for o in check_outputs(params or pipeline.params, outputs) if o != "merge")
    indices = iter(indices)

    def advance() -> tuple[int | None, Frame | None, FrameResult | BaseException | None]:
        i = next(indices, None)
        try:
            frame = None if i is None else read(i)
            return i, frame, None if frame is None else pipeline.run(frame, params, outputs=ahead)
        except errors as exc:
            return i, None, exc

    def finish(i: int, frame: Frame, early: FrameResult) -> FrameRun:
        try:
            result = pipeline.run(frame, params, outputs)
        except errors as exc:
            return FrameRun(i, None, exc)
        result.timings_ms.update(early.timings_ms)
        result.cached = (result.cached - set(early.timings_ms)) | early.cached
        return FrameRun(i, result)

    with ThreadPoolExecutor(1, thread_name_prefix="hazviz-geometry") if overlap else contextlib.nullcontext() as pool:
        pending = pool.submit(advance) if pool is not None else None
        while True:
            i, frame, early = pending.result() if pool is not None else advance()
            if i is None:
                return
            pending = pool.submit(advance) if pool is not None else None
            yield FrameRun(i, None, early) if isinstance(early, BaseException) else finish(i, frame, early)


def run_overlapped(pipeline: Pipeline, frames: Iterable[Frame], params: Params | None = None,
                   outputs: Collection[str] | None = None) -> Iterator[FrameResult]:
    """:func:`run_frames` over ready ``frames``, overlapped; any error is raised."""
    frames = list(frames)
    return (run.result for run in run_frames(pipeline, frames.__getitem__, range(len(frames)), params, outputs))
