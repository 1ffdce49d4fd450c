"""Run the evaluation modes over a dataset's frames, in parallel, with one detector per worker.

Each mode is a detection output of :meth:`hazviz.pipeline.Pipeline.run` (:data:`MODE_OUTPUTS`):

- ``baseline``: the pipeline's ``baseline`` stage, the detector on the raw image, as in the paper;
- ``baseline-tiled``: its ``baseline_tiled`` stage, the rectified mode's tiling, detector and merge
  over the raw image at native resolution: the tiling and scale of the rectified mode without
  its warp;
- ``rectified``: the full pipeline, cloud to merge.

A mode's time per frame is the sum of its stages' :attr:`~hazviz.pipeline.FrameResult.timings_ms`.

Each worker process opens the dataset and loads the detector once; onnxruntime gets one
thread per worker when several workers share the cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from hazviz.errors import DatasetError, ParamError
from hazviz.data.sources import SourceRef, as_source
from hazviz.detect import Detections
from hazviz.eval.coco import detections_to_results
from hazviz.geometry.planes import NoPlane
from hazviz.params import Params
from hazviz.pipeline import RECTIFIED_STAGES, FrameResult, Pipeline

MODES = ("baseline", "baseline-tiled", "rectified")
# mode -> (the pipeline output it reads, the stages its time per frame is the sum of)
MODE_OUTPUTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "baseline": ("baseline", ("baseline",)),
    "baseline-tiled": ("baseline_tiled", ("baseline_tiled",)),
    "rectified": ("merge", RECTIFIED_STAGES),
}


def mode_key(mode: str) -> str:
    """CLI mode name -> JSON key: ``baseline-tiled`` -> ``baseline_tiled``."""
    return mode.replace("-", "_")


def parse_modes(text: str) -> list[str]:
    """``all`` or a comma list of :data:`MODES` -> mode names in :data:`MODES` order."""
    wanted = {m.strip() for m in text.split(",") if m.strip()}
    if "all" in wanted:
        return list(MODES)
    unknown = wanted - set(MODES)
    if unknown or not wanted:
        raise ParamError(f"--mode {text!r}: choose all or a comma list of {', '.join(MODES)}")
    return [m for m in MODES if m in wanted]


@dataclass
class FrameOutcome:
    """One frame evaluated in every requested mode for one parameter set."""

    index: int
    image_id: int
    results: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # mode key -> COCO results
    ms: dict[str, float] = field(default_factory=dict)                       # mode key -> wall time
    summary: str = ""                                                        # the pipeline's one-liner
    plane_reason: NoPlane | None = None                                      # why no plane, if none
    diagnosis: list[dict[str, Any]] = field(default_factory=list)            # per GT sign, rectified mode


class FrameEvaluator:
    """Holds a dataset, a detector and one pipeline per parameter set; evaluates frames.

    Args:
        dataset: the frame source: a spec (a dataset folder, a bag, ...) or a :class:`SourceRef`.
        param_sets: the parameter sets to evaluate (one for ``eval``, the grid for ``sweep``).
        modes: names from :data:`MODES`.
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
            from hazviz.detect.loading import load_detector_for
            from hazviz.detect.onnx import THREADS

            detector = load_detector_for(replace(self.param_sets[0].detector, model=str(model)), self.dataset.categories,
                                         threads or THREADS)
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
        outputs = [MODE_OUTPUTS[mode][0] for mode in self.modes]
        outcomes = []
        for params in self.param_sets:
            out = FrameOutcome(index=index, image_id=frame.image_id)
            result = self.pipeline.run(frame, params, outputs=outputs)
            if self.on_result is not None and not outcomes:
                self.on_result(result)
            # A sweep's later points get cloud and planes from the cache; charge every point what
            # those stages cost when they ran, so the times compare.
            self._stage_ms.update({s: ms for s, ms in result.timings_ms.items() if s not in result.cached})
            for mode in self.modes:
                _, stages = MODE_OUTPUTS[mode]
                out.ms[mode_key(mode)] = sum(self._stage_ms.get(s, 0.0) if s in result.cached else result.timings_ms[s]
                                             for s in stages)
                dets = _mode_detections(result, mode)
                out.results[mode_key(mode)] = detections_to_results(frame.image_id, dets)
            if "rectified" in self.modes:
                out.summary = result.summary()
                out.plane_reason = result.planes.reason
                if self.diagnose:
                    from hazviz.detect.diagnose import diagnose_result

                    out.diagnosis = diagnose_result(result)
            outcomes.append(out)
        return outcomes


def _mode_detections(result: FrameResult, mode: str) -> Detections:
    dets = {"baseline": result.baseline, "baseline-tiled": result.baseline_tiled, "rectified": result.detections}[mode]
    return dets if dets is not None else Detections.empty()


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


def mode_report(gt: dict[str, Any], outcomes: Sequence[FrameOutcome], mode: str) -> dict[str, Any]:
    """``{"overall", "by", "ms_per_frame"}`` of one mode over the evaluated frames."""
    from hazviz.eval.coco import evaluate_grouped

    grouped = evaluate_grouped(gt, results_of(outcomes, mode), image_ids=[o.image_id for o in outcomes])
    ms = [o.ms[mode_key(mode)] for o in outcomes]
    return {"overall": grouped["overall"], "by": grouped["by"],
            "ms_per_frame": round(sum(ms) / len(ms), 2) if ms else 0.0}


def results_of(outcomes: Sequence[FrameOutcome], mode: str) -> list[dict[str, Any]]:
    """The COCO results list of one mode over all frames."""
    return [r for o in outcomes for r in o.results[mode_key(mode)]]
