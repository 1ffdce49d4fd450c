"""Run the evaluation modes over a dataset's frames, in parallel, with one detector per worker.

Modes (all three reuse the project's stage functions; none is re-implemented here):

- ``baseline``: :func:`hazviz.detect.merge.detect_baseline` on the raw image, as in the paper;
- ``baseline-tiled``: :func:`hazviz.geometry.tiles.grid_tiles` over the raw image at native
  resolution, :func:`~hazviz.geometry.tiles.warp_tiles`, the detector, and
  :func:`~hazviz.detect.merge.back_project_and_merge` with no views: the tiling and scale of the
  rectified mode without its warp;
- ``rectified``: :meth:`hazviz.pipeline.Pipeline.run`, the full pipeline.

Each worker process opens the dataset and loads the detector once; onnxruntime gets one
thread per worker when several workers share the cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from hazviz.data.dataset import Dataset, DatasetError, Frame
from hazviz.detect import Detections
from hazviz.eval.coco import detections_to_results
from hazviz.params import ParamError, Params

MODES = ("baseline", "baseline-tiled", "rectified")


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


def parse_frames(text: str | None, count: int) -> list[int]:
    """``A:B`` (or ``A:B:S``, Python slice rules) over ``count`` frames; None = all."""
    if not text:
        return list(range(count))
    try:
        parts = [int(p) if p.strip() else None for p in text.split(":")]
        if len(parts) == 1:
            parts = [parts[0], parts[0] + 1 if parts[0] is not None else None]
        if len(parts) > 3:
            raise ValueError(text)
        sl = slice(*parts)
    except (TypeError, ValueError):
        raise ParamError(f"--frames {text!r}: expected A:B (a Python slice of frame indices)") from None
    frames = list(range(count))[sl]
    if not frames:
        raise ParamError(f"--frames {text!r} selects no frame of {count}")
    return frames


def run_baseline(frame: Frame, detector: Any, params: Params) -> Detections:
    from hazviz.detect.merge import detect_baseline

    return detect_baseline(detector, frame.rgb, params.detector)


def run_baseline_tiled(frame: Frame, detector: Any, params: Params) -> Detections:
    """The rectified mode's tiles, detector and merge on the raw image: no plane, no warp."""
    from hazviz.detect.merge import back_project_and_merge
    from hazviz.geometry.tiles import grid_tiles, warp_tiles

    tiles = grid_tiles(frame.size, params.tiles)
    images = warp_tiles(frame.rgb, tiles)
    det = params.detector
    tile_dets = detector.detect(list(images), det.confidence, det.nms_iou)
    return back_project_and_merge(tile_dets, tiles, (), frame.size, params.merge)


@dataclass
class FrameOutcome:
    """One frame evaluated in every requested mode for one parameter set."""

    index: int
    image_id: int
    results: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # mode key -> COCO results
    ms: dict[str, float] = field(default_factory=dict)                       # mode key -> wall time
    summary: str = ""                                                        # the pipeline's one-liner
    diagnosis: list[dict[str, Any]] = field(default_factory=list)            # per GT sign, rectified mode


class FrameEvaluator:
    """Holds a dataset, a detector and one pipeline per parameter set; evaluates frames.

    Args:
        dataset: the dataset root.
        param_sets: the parameter sets to evaluate (one for ``eval``, the grid for ``sweep``).
        modes: names from :data:`MODES`.
        model: ONNX model file ("" = the shipped model).
        threads: onnxruntime intra-op threads (0 = the detector's default, 2).
        detector: an already loaded detector (tests, or the in-process run); loaded when None.
        diagnose: follow every GT sign through the rectified stages (:mod:`hazviz.eval.diagnose`).
    """

    def __init__(self, dataset: str | Path, param_sets: Sequence[Params], modes: Sequence[str],
                 model: str = "", threads: int = 0, detector: Any = None, diagnose: bool = False):
        from hazviz.pipeline import Pipeline

        self.dataset = Dataset(dataset)
        self.param_sets = list(param_sets)
        self.modes = list(modes)
        self.diagnose = diagnose
        if detector is None:
            from hazviz.detect.onnx import THREADS, load_detector

            detector = load_detector(model, threads or THREADS, names=self.param_sets[0].detector.names,
                                     categories=self.dataset.categories)
        self.detector = detector
        # One pipeline for all sets: its cache reuses cloud and planes across a sweep's view/tile
        # points on the same frame, because its keys are the dependent parameter blocks.
        self.pipeline = Pipeline(detector=self.detector, cache_size=max(4, len(self.param_sets) + 1))
        self._stage_ms: dict[str, float] = {}  # the last uncached time of each pipeline stage

    def evaluate(self, index: int) -> list[FrameOutcome]:
        """Frame ``index`` in every mode, once per parameter set."""
        frame = self.dataset[index]
        if frame.image_id is None:
            raise DatasetError(f"{self.dataset.root / 'annotations.json'}: frame {frame.stem} has no image record")
        outcomes = []
        for params in self.param_sets:
            out = FrameOutcome(index=index, image_id=frame.image_id)
            for mode in self.modes:
                t0 = time.perf_counter()
                if mode == "baseline":
                    dets = run_baseline(frame, self.detector, params)
                elif mode == "baseline-tiled":
                    dets = run_baseline_tiled(frame, self.detector, params)
                else:
                    # The pipeline's own baseline stage is off: the baseline mode times it alone.
                    result = self.pipeline.run(frame, params.replace(detector__baseline=False))
                    dets = result.detections if result.detections is not None else Detections.empty()
                    out.summary = result.summary()
                    if self.diagnose:
                        from hazviz.eval.diagnose import diagnose_result

                        out.diagnosis = diagnose_result(result)
                    # A sweep's later points get cloud and planes from the cache; charge every point
                    # what those stages cost when they ran, so the times compare.
                    self._stage_ms.update({s: ms for s, ms in result.timings_ms.items() if s not in result.cached})
                    t0 -= sum(self._stage_ms.get(s, 0.0) for s in result.cached) / 1e3
                out.ms[mode_key(mode)] = (time.perf_counter() - t0) * 1e3
                out.results[mode_key(mode)] = detections_to_results(frame.image_id, dets)
            outcomes.append(out)
        return outcomes


# Worker-process state: one FrameEvaluator per process, built by the pool initializer.
_WORKER: FrameEvaluator | None = None
_INIT_ERROR: BaseException | None = None


def _init_worker(dataset: str, param_dicts: list[dict], modes: list[str], model: str, threads: int,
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


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def evaluate_frames(dataset: str | Path, frames: Sequence[int], param_sets: Sequence[Params], modes: Sequence[str],
                    model: str = "", workers: int = 1, progress: bool = True, detector: Any = None,
                    on_outcome: Callable[[list[FrameOutcome]], None] | None = None,
                    diagnose: bool = False) -> list[list[FrameOutcome]]:
    """Evaluate ``frames``; returns, per frame in order, one :class:`FrameOutcome` per parameter set.

    ``workers > 1`` runs frames in that many spawned processes, each with its own detector and
    one onnxruntime thread (and one OpenMP thread, so RANSAC stays reproducible).
    ``on_outcome`` sees each frame's outcomes as they arrive (for logging).
    """
    from tqdm import tqdm

    workers = max(1, min(int(workers), len(frames)))
    bar = tqdm(total=len(frames), desc="eval", unit="frame", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    by_index: dict[int, list[FrameOutcome]] = {}

    def collect(outcomes: list[FrameOutcome]) -> None:
        by_index[outcomes[0].index] = outcomes
        if on_outcome is not None:
            on_outcome(outcomes)
        bar.update(1)

    try:
        if workers == 1:
            evaluator = FrameEvaluator(dataset, param_sets, modes, model, detector=detector, diagnose=diagnose)
            for i in frames:
                collect(evaluator.evaluate(i))
        else:
            ctx = mp.get_context("spawn")  # fork after onnxruntime/OpenMP threads started can deadlock
            saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS",)}
            os.environ["OMP_NUM_THREADS"] = "1"  # read by the children at start-up
            try:
                pool = ctx.Pool(workers, initializer=_init_worker,
                                initargs=(str(dataset), [p.to_dict() for p in param_sets], list(modes), model, 1, diagnose))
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
