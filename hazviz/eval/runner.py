"""Run the evaluation modes (:mod:`hazviz.eval.modes`) over a dataset's frames, in parallel, with
one detector per worker.

A mode's time per frame is the sum of its stages' :attr:`~hazviz.pipeline.FrameResult.timings_ms`.

Each worker process opens the dataset and loads the detector once; onnxruntime gets one
thread per worker when several workers share the cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from hazviz.data.dataset import DatasetError
from hazviz.data.sources import SourceRef, as_source
from hazviz.eval.coco import detections_to_results
from hazviz.eval.modes import mode
from hazviz.params import Params
from hazviz.pipeline import FrameResult, Pipeline


@dataclass
class FrameOutcome:
    """One frame evaluated in every requested mode for one parameter set."""

    index: int
    image_id: int
    results: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # mode key -> COCO results
    ms: dict[str, float] = field(default_factory=dict)                       # mode key -> wall time
    summary: str = ""                                                        # the pipeline's one-liner
    plane_reason: str | None = None                                          # why no plane, if none
    diagnosis: list[dict[str, Any]] = field(default_factory=list)            # per GT sign, rectified mode


def load_eval_detector(model: str | Path, threads: int, params: Params, categories: Mapping[int, str] | None) -> Any:
    """The detector an evaluation runs, loaded the same way by the local and the Ray engine, so both
    map the model's classes to ``categories`` (the dataset's) alike.

    ``params`` gives ``detector.names`` and ``detector.provider``; ``model`` ("" = the shipped model)
    is passed apart because a Ray worker loads its local copy of the file.
    """
    from hazviz.detect.onnx import load_detector

    return load_detector(model, threads, names=params.detector.names, categories=categories,
                         provider=params.detector.provider)


class FrameEvaluator:
    """Holds a dataset, a detector and one pipeline per parameter set; evaluates frames.

    Args:
        dataset: the frame source: a spec (a dataset folder, a bag, ...) or a :class:`SourceRef`.
        param_sets: the parameter sets to evaluate (one for ``eval``, the grid for ``sweep``).
        modes: names from :data:`~hazviz.eval.modes.MODE_NAMES`.
        model: ONNX model file ("" = the shipped model).
        threads: onnxruntime intra-op threads (0 = the detector's default, 2).
        detector: an already loaded detector (tests, or the in-process run); loaded when None.
        diagnose: follow every GT sign through the rectified stages (:mod:`hazviz.detect.diagnose`).
        on_result: called with each frame's :class:`~hazviz.pipeline.FrameResult` of the first
            parameter set (``eval --log`` records it as ``hazviz run`` does).
    """

    def __init__(self, dataset: str | Path | SourceRef, param_sets: Sequence[Params], modes: Sequence[str],
                 model: str = "", threads: int = 0, detector: Any = None, diagnose: bool = False,
                 on_result: Callable[[FrameResult], None] | None = None):
        self.dataset = as_source(dataset)
        self.param_sets = list(param_sets)
        self.modes = list(modes)
        self.diagnose = diagnose
        self.on_result = on_result
        if detector is None:
            from hazviz.detect.onnx import THREADS

            detector = load_eval_detector(model, threads or THREADS, self.param_sets[0], self.dataset.categories)
        self.detector = detector
        # One pipeline for all sets: its cache reuses cloud and planes across a sweep's view/tile
        # points on the same frame, because its keys are the dependent parameter blocks.
        self.pipeline = Pipeline(detector=self.detector, cache_size=max(4, len(self.param_sets) + 1))
        self._stage_ms: dict[str, float] = {}  # the last uncached time of each pipeline stage

    def evaluate(self, index: int) -> list[FrameOutcome]:
        """Frame ``index`` in every mode, once per parameter set."""
        frame = self.dataset[index]
        if frame.image_id is None:
            raise DatasetError(f"{self.dataset.root}: frame {frame.stem} has no image record in the ground truth")
        modes = [mode(name) for name in self.modes]
        outputs = [m.output for m in modes]
        outcomes = []
        for params in self.param_sets:
            out = FrameOutcome(index=index, image_id=frame.image_id)
            result = self.pipeline.run(frame, params, outputs=outputs)
            if self.on_result is not None and not outcomes:
                self.on_result(result)
            # A sweep's later points get cloud and planes from the cache; charge every point what
            # those stages cost when they ran, so the times compare.
            self._stage_ms.update({s: ms for s, ms in result.timings_ms.items() if s not in result.cached})
            for m in modes:
                out.ms[m.key] = sum(self._stage_ms.get(s, 0.0) if s in result.cached else result.timings_ms[s]
                                    for s in m.stages)
                out.results[m.key] = detections_to_results(frame.image_id, m.detections(result))
            if "rectified" in self.modes:
                out.summary = result.summary()
                out.plane_reason = result.planes.reason
                if self.diagnose:
                    from hazviz.detect.diagnose import diagnose_result

                    out.diagnosis = diagnose_result(result)
            outcomes.append(out)
        return outcomes


# Worker-process state: one FrameEvaluator per process, built by the pool initializer.
_WORKER: FrameEvaluator | None = None
_INIT_ERROR: BaseException | None = None


def _init_worker(dataset: SourceRef, param_dicts: list[dict], modes: list[str], model: str, threads: int,
                 diagnose: bool) -> None:
    global _WORKER, _INIT_ERROR
    try:
        _WORKER = FrameEvaluator(dataset, [Params.from_dict(p) for p in param_dicts], modes, model, threads,
                                 diagnose=diagnose)
    except Exception as exc:  # raised from an initializer, the pool would respawn the worker forever
        _INIT_ERROR = exc


def _evaluate_in_worker(index: int) -> list[FrameOutcome]:
    if _INIT_ERROR is not None:
        raise _INIT_ERROR  # reaches the parent, which prints it in one line (e.g. a ModelError)
    assert _WORKER is not None
    return _WORKER.evaluate(index)


def evaluate_frames(dataset: str | Path | SourceRef, frames: Sequence[int], param_sets: Sequence[Params], modes: Sequence[str],
                    model: str = "", workers: int = 1, progress: bool = True, detector: Any = None,
                    on_outcome: Callable[[list[FrameOutcome]], None] | None = None,
                    diagnose: bool = False,
                    on_result: Callable[[FrameResult], None] | None = None) -> list[list[FrameOutcome]]:
    """Evaluate ``frames``; returns, per frame in order, one :class:`FrameOutcome` per parameter set.

    ``workers > 1`` runs frames in that many spawned processes, each with its own detector and
    one onnxruntime thread (and one OpenMP thread, so RANSAC stays reproducible).
    ``on_outcome`` sees each frame's outcomes as they arrive; ``on_result`` each frame's pipeline
    result, which exists only in the process that ran it, so it runs the frames in this process.
    """
    from tqdm import tqdm

    workers = 1 if on_result is not None else max(1, min(int(workers), len(frames)))
    bar = tqdm(total=len(frames), desc="eval", unit="frame", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    by_index: dict[int, list[FrameOutcome]] = {}

    def collect(outcomes: list[FrameOutcome]) -> None:
        by_index[outcomes[0].index] = outcomes
        if on_outcome is not None:
            on_outcome(outcomes)
        bar.update(1)

    try:
        if workers == 1:
            evaluator = FrameEvaluator(dataset, param_sets, modes, model, detector=detector, diagnose=diagnose,
                                       on_result=on_result)
            for i in frames:
                collect(evaluator.evaluate(i))
        else:
            ctx = mp.get_context("spawn")  # fork after onnxruntime/OpenMP threads started can deadlock
            saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS",)}
            os.environ["OMP_NUM_THREADS"] = "1"  # read by the children at start-up
            try:
                pool = ctx.Pool(workers, initializer=_init_worker,
                                initargs=(SourceRef.of(dataset), [p.to_dict() for p in param_sets], list(modes), model, 1, diagnose))
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
            with pool:
                for outcomes in pool.imap_unordered(_evaluate_in_worker, list(frames)):
                    collect(outcomes)
    finally:
        bar.close()
    return [by_index[i] for i in frames]


def mode_report(gt: dict[str, Any], outcomes: Sequence[FrameOutcome], name: str) -> dict[str, Any]:
    """``{"overall", "by", "ms_per_frame"}`` of mode ``name`` over the evaluated frames."""
    from hazviz.eval.coco import evaluate_grouped

    grouped = evaluate_grouped(gt, results_of(outcomes, name), image_ids=[o.image_id for o in outcomes])
    ms = [o.ms[mode(name).key] for o in outcomes]
    return {"overall": grouped["overall"], "by": grouped["by"],
            "ms_per_frame": round(sum(ms) / len(ms), 2) if ms else 0.0}


def results_of(outcomes: Sequence[FrameOutcome], name: str) -> list[dict[str, Any]]:
    """The COCO results list of mode ``name`` over all frames."""
    key = mode(name).key
    return [r for o in outcomes for r in o.results[key]]
