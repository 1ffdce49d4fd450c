"""Run the evaluation modes (:mod:`hazviz.eval.modes`) over a dataset's frames, in parallel, with
one detector per worker.

A mode's time per frame is the sum of its stages' :attr:`~hazviz.pipeline.FrameResult.timings_ms`.

Each worker process opens the dataset and loads the detector once; onnxruntime gets one
thread per worker when several workers share the cores. The workers' log records go to the
parent's handlers (the ``hazviz: warning:`` prefix), each distinct message once: every worker
loads the same model and would say the same about it.
"""

from __future__ import annotations

import dataclasses
import logging
import logging.handlers
import multiprocessing as mp
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from hazviz.errors import DatasetError
from hazviz.data.sources import SourceRef, as_source
from hazviz.detect.yolo import ULTRALYTICS_NMS_CONF
from hazviz.eval.coco import detections_to_results
from hazviz.eval.modes import mode
from hazviz.geometry.planes import NoPlane
from hazviz.params import Params
from hazviz.pipeline import FrameResult, Pipeline, detection_floor

log = logging.getLogger(__name__)


@dataclass
class FrameOutcome:
    """One frame evaluated in every requested mode for one parameter set.

    ``results`` hold every detection down to ``score_floor``: COCO AP is scored on the whole curve;
    the display confidence picks what a person sees (and the precision and recall at it).
    Without ground truth ``image_id`` is the frame index.
    """

    index: int
    image_id: int
    results: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # mode key -> COCO results
    ms: dict[str, float] = field(default_factory=dict)                       # mode key -> wall time
    summary: str = ""                                                        # the pipeline's one-liner
    plane_reason: NoPlane | None = None                                      # why no plane, if none
    diagnosis: list[dict[str, Any]] = field(default_factory=list)            # per GT sign, rectified mode
    score_floor: float = 0.0     # the lowest score scored: detector.score_floor, or the model's own floor
    planes: int = 0              # accepted planes (rectified mode)
    tiles: int = 0               # tiles the detector ran on (rectified mode)


def scoring_params(params: Params) -> Params:
    """The parameters a frame is scored with: every output down to the detector's score floor."""
    return params.update({"detector.confidence": detection_floor(params)})


def above_confidence(result: FrameResult, confidence: float) -> FrameResult:
    """A result run with the :func:`scoring_params`, as a viewer shows it: every detection output,
    and the detections per tile and per region, above ``confidence``, which ``params`` then holds.

    The merge ran on the boxes down to the floor, so a box a low-scoring one suppressed there is
    not back (see :mod:`hazviz.detect.merge`): this is the top of the curve the AP integrates.
    """
    def above(dets: Any) -> Any:
        return None if dets is None else dets.above(confidence)

    dense = result.region_detections is not None
    return dataclasses.replace(
        result, params=result.params.update({"detector.confidence": confidence}),
        detections=above(result.detections), baseline=above(result.baseline),
        baseline_tiled=above(result.baseline_tiled),
        region_detections=[above(d) for d in result.region_detections] if dense else None,
        # dense: the tile view is cut from the regions again on first read
        _tile_detections=None if dense or result.tile_detections is None else [above(d) for d in result.tile_detections])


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
            from hazviz.detect.loading import load_detector_for
            from hazviz.detect.onnx import THREADS

            detector = load_detector_for(replace(self.param_sets[0].detector, model=str(model)), self.dataset.categories,
                                         threads or THREADS)
        self.detector = detector
        # One pipeline for all sets: its cache reuses cloud and planes across a sweep's view/tile
        # points on the same frame, because its keys are the dependent parameter blocks.
        self.pipeline = Pipeline(detector=self.detector, cache_size=max(4, len(self.param_sets) + 1))
        self._stage_ms: dict[str, float] = {}  # the last uncached time of each pipeline stage

    def score_floor(self, params: Params) -> float:
        """The lowest score scored: ``detector.score_floor``, or the model's own floor when higher."""
        return max(detection_floor(params), getattr(self.detector, "score_floor", None) or 0.0)

    def evaluate(self, index: int) -> list[FrameOutcome]:
        """Frame ``index`` in every mode, once per parameter set."""
        frame = self.dataset[index]
        image_id = frame.image_id
        if image_id is None:
            if self.dataset.coco is not None:
                raise DatasetError(f"{self.dataset.root}: frame {frame.stem} has no image record in the ground truth")
            image_id = index
        modes = [mode(name) for name in self.modes]
        outputs = [m.output for m in modes]
        outcomes = []
        for params in self.param_sets:
            out = FrameOutcome(index=index, image_id=image_id, score_floor=self.score_floor(params))
            result = self.pipeline.run(frame, scoring_params(params), outputs=outputs)
            shown = above_confidence(result, params.detector.confidence)
            if self.on_result is not None and not outcomes:
                self.on_result(shown)
            # A sweep's later points get cloud and planes from the cache; charge every point what
            # those stages cost when they ran, so the times compare.
            self._stage_ms.update({s: ms for s, ms in result.timings_ms.items() if s not in result.cached})
            for m in modes:
                out.ms[m.key] = sum(self._stage_ms.get(s, 0.0) if s in result.cached else result.timings_ms[s]
                                    for s in m.stages)
                out.results[m.key] = detections_to_results(image_id, m.detections(result))
            if "rectified" in self.modes:
                out.summary = shown.summary()
                out.plane_reason = result.planes.reason
                out.planes, out.tiles = len(result.planes.accepted), len(result.tiles)
                if self.diagnose and frame.image_id is not None:
                    from hazviz.detect.diagnose import diagnose_result

                    out.diagnosis = diagnose_result(shown)
            outcomes.append(out)
        return outcomes


# Worker-process state: one FrameEvaluator per process, built by the pool initializer.
_WORKER: FrameEvaluator | None = None
_INIT_ERROR: BaseException | None = None


class _OncePerMessage(logging.Handler):
    """Hands the workers' records to the parent's loggers, each (level, message) once."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[tuple[int, str]] = set()

    def emit(self, record: logging.LogRecord) -> None:
        key = (record.levelno, record.getMessage())
        if key not in self.seen:
            self.seen.add(key)
            logging.getLogger(record.name).handle(record)


def _log_to_parent(queue: Any, levels: tuple[int, int]) -> None:
    """In a worker: every record at the parent's levels (root, hazviz) goes to ``queue``."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
    root.addHandler(logging.handlers.QueueHandler(queue))
    root.setLevel(levels[0])
    logging.getLogger("hazviz").setLevel(levels[1])


def _init_worker(dataset: SourceRef, param_dicts: list[dict], modes: list[str], model: str, threads: int,
                 diagnose: bool, log_queue: Any = None, log_levels: tuple[int, int] = (logging.WARNING,) * 2) -> None:
    global _WORKER, _INIT_ERROR
    if log_queue is not None:
        _log_to_parent(log_queue, log_levels)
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
            log_queue = ctx.Queue()
            levels = (logging.getLogger().getEffectiveLevel(), logging.getLogger("hazviz").getEffectiveLevel())
            listener = logging.handlers.QueueListener(log_queue, _OncePerMessage())
            listener.start()
            try:
                pool = ctx.Pool(workers, initializer=_init_worker,
                                initargs=(SourceRef.of(dataset), [p.to_dict() for p in param_sets], list(modes), model, 1,
                                          diagnose, log_queue, levels))
            except BaseException:
                listener.stop()
                raise
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
            try:
                with pool:
                    for outcomes in pool.imap_unordered(_evaluate_in_worker, list(frames)):
                        collect(outcomes)
            finally:
                listener.stop()
    finally:
        bar.close()
    return [by_index[i] for i in frames]


def mode_report(gt: dict[str, Any], outcomes: Sequence[FrameOutcome], name: str, confidence: float,
                errors: bool = False) -> dict[str, Any]:
    """``{"overall", "by", "ms_per_frame"}`` of mode ``name`` over the evaluated frames: COCO metrics
    on every detection down to the score floor, beside precision, recall and F1 at ``confidence``
    (see :mod:`hazviz.eval.errors`); with ``errors`` also the error breakdown, ``"errors"``."""
    from hazviz.eval.coco import evaluate_grouped, metadata_groups, normalize_gt
    from hazviz.eval.errors import JudgedResults, error_report

    ids = [o.image_id for o in outcomes]
    results = results_of(outcomes, name)
    grouped = evaluate_grouped(gt, results, image_ids=ids)
    evaluated = normalize_gt(gt, ids)
    judged = JudgedResults(evaluated, results)
    groups = metadata_groups(evaluated["images"])
    grouped["overall"].update(judged.operating_point(confidence))
    for key, values in grouped["by"].items():
        for value, cell in values.items():
            cell.update(judged.operating_point(confidence, groups[key][value]))
    ms = [o.ms[mode(name).key] for o in outcomes]
    report = {"overall": grouped["overall"], "by": grouped["by"],
              "ms_per_frame": round(sum(ms) / len(ms), 2) if ms else 0.0}
    if errors:
        causes = ({(int(r["image_id"]), int(r["sign"])): r["cause"] for o in outcomes for r in o.diagnosis}
                  if mode(name).key == "rectified" and any(o.diagnosis for o in outcomes) else None)
        report["errors"] = error_report(gt, results, confidence, ids, causes, judged)
    return report


def scored_floor(outcomes: Sequence[FrameOutcome], params: Params, model: Any) -> float:
    """The lowest score the outcomes were scored at, said once when the model's own floor held the
    curve above ``detector.score_floor``."""
    asked = detection_floor(params)
    floor = max((o.score_floor for o in outcomes), default=asked)
    if floor > asked:
        log.warning("model %s outputs no score below %g (its graph drops the rest: an Ultralytics export(nms=True) "
                    "keeps %g unless exported with another conf=): COCO AP is scored down to %g, not to "
                    "detector.score_floor %g, so the precision/recall curve stops there; export without nms=True "
                    "for the whole curve", model, floor, ULTRALYTICS_NMS_CONF, floor, asked)
    return floor


def results_of(outcomes: Sequence[FrameOutcome], name: str) -> list[dict[str, Any]]:
    """The COCO results list of mode ``name`` over all frames."""
    key = mode(name).key
    return [r for o in outcomes for r in o.results[key]]
