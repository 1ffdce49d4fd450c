"""The Ray engine of ``eval`` and ``sweep``: every (parameter set, frame chunk) is one Ray task.

The driver puts one job record in the object store: the dataset path, the modes, every parameter
set and the detector model's bytes. A task carries only a reference to that record, a cell index
(which parameter set) and its frame indices. Each worker process fetches the record once, keyed
by its object id, and keeps the detector and one :class:`~hazviz.eval.runner.FrameEvaluator`
per parameter set for the tasks that follow, so a model crosses the network once per worker, not
once per task.

Workers read the frames themselves from the dataset path the driver was given, resolved to an
absolute path: every node must see the dataset at that path (a shared filesystem, or object
storage mounted at the same place). A worker that cannot open it stops the run with one line
naming the path and the node.

Results equal the local engine's: each worker runs the detector on one onnxruntime thread and
one OpenMP thread, as the local engine's workers do, and the driver puts each cell's outcomes
back in frame order before scoring, so the COCO evaluator sees the same results in the same
order (image order, then each frame's result order) whatever the chunking.

A task whose worker dies (killed, out of memory, node lost) is retried up to ``max_retries``
times by Ray; evaluation has no side effects, so a rerun chunk returns the same outcomes.

This module imports Ray at import time; the CLI imports it only for ``--engine ray``.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import sys
import tempfile
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence
from urllib.parse import urlsplit

import ray
from ray.exceptions import RayTaskError

from hazviz.data.sources.folder import SAMPLE_DIR
from hazviz.data.sources import SourceRef, as_source
from hazviz.detect import Detector
from hazviz.detect.loading import load_detector_for
from hazviz.errors import USER_ERRORS, DatasetError, ServerError
from hazviz.eval.provenance import model_file
from hazviz.eval.runner import FrameEvaluator, FrameOutcome
from hazviz.net import NoAnswer, probe_grpc
from hazviz.params import Params

LOCAL = "local"            # --address default: start a private Ray instance on this machine
TASKS_PER_CPU = 4          # chunks are sized so the cluster gets about this many tasks per CPU
MAX_CHUNK = 64             # frames; a retried chunk and a progress step never cover more
MAX_RETRIES = 3            # reruns of a task whose worker died
EVALUATORS_PER_WORKER = 16  # parameter sets a worker process keeps a FrameEvaluator for
# The job-level environment of every worker: one OpenMP thread, as the local engine's workers
# have, which keeps RANSAC reproducible.
WORKER_ENV = {"OMP_NUM_THREADS": "1"}
PROBE_TIMEOUT_S = 3.0  # a cluster's head (GCS or Ray client server) answering at --address: connect and first byte


@contextmanager
def ray_session(address: str | None = LOCAL, num_cpus: int | None = None) -> Iterator[int]:
    """Connect to Ray for the ``with`` block; yields the cluster's CPU count.

    Args:
        address: ``local`` (or None) starts a private instance on this machine with ``num_cpus``
            CPUs (None = every core) and shuts it down afterwards; ``auto`` joins the cluster
            running on this machine (``ray start``); ``HOST:PORT`` or ``ray://HOST:PORT`` joins that one.
        num_cpus: CPUs of a local instance; ignored when joining a cluster.

    Raises ServerError (one line) when the cluster cannot be reached. An already connected Ray
    (``ray.init`` called by the caller) is used as it is and left running.
    """
    if ray.is_initialized():
        yield _cluster_cpus()
        return
    address = address or LOCAL
    check_ray_address(address)
    try:
        ray.init(address=address, num_cpus=num_cpus if address == LOCAL else None,
                 include_dashboard=False, logging_level=logging.WARNING,
                 runtime_env={"env_vars": dict(WORKER_ENV)})
    except (ConnectionError, ValueError, RuntimeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ServerError(f"--address {address}: cannot connect to Ray ({first})") from None
    try:
        yield _cluster_cpus()
    finally:
        ray.shutdown()


def check_ray_address(address: str, timeout: float = PROBE_TIMEOUT_S) -> None:
    """Raise :class:`ServerError` (one line) unless ``HOST:PORT`` or ``ray://HOST:PORT`` answers
    the gRPC handshake within ``timeout`` seconds; ``local`` and ``auto`` pass unprobed.

    ``ray.init`` retries an address where nothing listens for minutes, and waits without end on
    one that accepts and never answers."""
    if address in (LOCAL, "auto"):
        return
    parts = urlsplit(address if "://" in address else f"//{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise ServerError(f"--address {address}: expected local, auto, HOST:PORT or ray://HOST:PORT")
    try:
        probe_grpc(host, port, timeout)
    except NoAnswer as exc:
        raise ServerError(f"--address {address}: no Ray cluster answers at {host}:{port} ({exc})") from None


def _cluster_cpus() -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def chunk_frames(frames: Sequence[int], cells: int, cpus: int, size: int = 0) -> list[list[int]]:
    """Split ``frames`` (kept in order) into contiguous chunks, one Ray task each per cell.

    ``size`` frames per chunk, or (0) enough chunks that ``cells`` × chunks is about
    :data:`TASKS_PER_CPU` tasks per CPU, at most :data:`MAX_CHUNK` frames each.
    """
    frames = list(frames)
    if not frames:
        return []
    if size <= 0:
        per_cell = max(1, math.ceil(TASKS_PER_CPU * cpus / max(1, cells)))
        size = min(MAX_CHUNK, max(1, math.ceil(len(frames) / per_cell)))
    return [frames[i:i + size] for i in range(0, len(frames), size)]


@dataclass(frozen=True)
class _Job:
    """What every worker needs once: shipped through the object store, cached per worker."""

    dataset: SourceRef  # its spec resolved to an absolute path
    param_dicts: tuple[dict[str, Any], ...]
    modes: tuple[str, ...]
    model_name: str
    model_bytes: bytes
    diagnose: bool


class _WorkerJob:
    """A worker process's state for one job: the detector, and an evaluator per parameter set."""

    def __init__(self, job: _Job):
        self.job = job
        root = Path(job.dataset.spec)
        if not root.exists():
            raise DatasetError(f"{root}: the dataset is not there on Ray node {ray.util.get_node_ip_address()}; "
                               "workers read the dataset at the driver's path, so put it on a filesystem every node mounts")
        self.detector = _job_detector(job.dataset, job.param_dicts[0], _model_file(job.model_name, job.model_bytes))
        self.evaluators: OrderedDict[int, FrameEvaluator] = OrderedDict()

    def evaluator(self, cell: int) -> FrameEvaluator:
        ev = self.evaluators.pop(cell, None)
        if ev is None:
            job = self.job
            ev = FrameEvaluator(job.dataset, [Params.from_dict(job.param_dicts[cell])], job.modes,
                                detector=self.detector, diagnose=job.diagnose)
        self.evaluators[cell] = ev
        while len(self.evaluators) > EVALUATORS_PER_WORKER:
            self.evaluators.popitem(last=False)
        return ev


def _job_detector(dataset: SourceRef, param_dict: dict[str, Any], model_path: Path) -> Detector:
    """The detector a job's tasks run, loaded as every worker loads it: the first parameter set's
    detector block with its model at ``model_path`` (a worker's copy of the driver's file), the
    classes matched to the dataset's categories, one onnxruntime thread. The driver calls it
    before it submits any task."""
    source = as_source(dataset)  # validate here, once, with the file-naming error a local run gives
    categories = source.categories
    source.close()
    detector = replace(Params.from_dict(param_dict).detector, model=str(model_path))
    return load_detector_for(detector, categories, 1)


def _model_file(name: str, data: bytes) -> Path:
    """The shipped model bytes as a file on this node (onnxruntime's loader here takes a path),
    named by content so workers of a node share one copy and a changed model never reuses it."""
    digest = hashlib.sha256(data).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / "hazviz-models" / f"{digest}-{name}"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.part")
        tmp.write_bytes(data)
        os.replace(tmp, path)  # atomic: a concurrent worker sees the whole file or none
    return path


_JOBS: OrderedDict[str, _WorkerJob] = OrderedDict()  # per worker process: job object id -> state


def _worker_job(job_ref: ray.ObjectRef) -> _WorkerJob:
    key = job_ref.hex()
    state = _JOBS.get(key)
    if state is None:
        _JOBS.clear()  # one job at a time per worker; a finished job's detector is dropped
        state = _JOBS[key] = _WorkerJob(ray.get(job_ref))
    return state


@ray.remote(num_cpus=1, max_retries=MAX_RETRIES)
def evaluate_chunk(job: list[ray.ObjectRef], cell: int, frames: list[int]) -> list[FrameOutcome]:
    """Frames ``frames`` for parameter set ``cell``; ``job`` is ``[ref]``, nested so Ray passes the
    reference and the worker fetches the record only when it has no cached state for it."""
    evaluator = _worker_job(job[0]).evaluator(cell)
    return [evaluator.evaluate(i)[0] for i in frames]


def put_job(dataset: SourceRef | str | Path, param_sets: Sequence[Params], modes: Sequence[str], model: str = "",
            diagnose: bool = False) -> ray.ObjectRef:
    """The job record in the object store: what every :func:`evaluate_chunk` task of a run shares.

    The model is loaded here first exactly as the workers load it (:func:`_job_detector`), so a
    missing or broken one, or class names that match no category, fail in one line before any task.
    """
    model_path = model_file(model)
    ref = SourceRef.of(dataset)
    ref = SourceRef(str(Path(ref.spec).resolve() if ref.spec else SAMPLE_DIR), ref.options)
    param_dicts = tuple(p.to_dict() for p in param_sets)
    _job_detector(ref, param_dicts[0], model_path)
    return ray.put(_Job(dataset=ref, param_dicts=param_dicts, modes=tuple(modes), model_name=model_path.name,
                        model_bytes=model_path.read_bytes(), diagnose=diagnose))


def evaluate_cells(dataset: SourceRef | str | Path, frames: Sequence[int], param_sets: Sequence[Params], modes: Sequence[str],
                   model: str = "", diagnose: bool = False, progress: bool = True, chunk_size: int = 0,
                   on_outcome: Callable[[list[FrameOutcome]], None] | None = None,
                   on_cell: Callable[[int, list[FrameOutcome]], None] | None = None,
                   max_retries: int = MAX_RETRIES) -> list[list[FrameOutcome]]:
    """Evaluate every parameter set on ``frames`` as Ray tasks; needs a connected Ray (:func:`ray_session`).

    Every (cell, chunk) task is submitted at once, cell by cell, so a cluster runs the whole grid
    in parallel and the first cells finish first.

    Args:
        dataset, frames, param_sets, modes, model, diagnose: as :func:`hazviz.eval.runner.evaluate_frames`.
        chunk_size: frames per task (0 = sized by :func:`chunk_frames` from the cluster's CPUs).
        on_outcome: sees ``[outcome]`` of each frame as its chunk arrives (for logging).
        on_cell: sees ``(cell index, outcomes in frame order)`` as soon as a cell's last chunk arrives.
        max_retries: reruns of a task whose worker process died.

    Returns:
        Per parameter set, one :class:`FrameOutcome` per frame, in ``frames`` order.

    A user error raised in a worker (a dataset it cannot read, a bad model) is raised here as
    itself, in one line. On any exception, Ctrl-C included, the wait stops; the cells already handed
    to ``on_cell`` are complete. The tasks still pending are not cancelled one by one: cancelling
    tasks that are finishing at that moment can abort the driver inside Ray's task manager, while
    the ``ray.shutdown`` of :func:`ray_session` (or the end of the driver's job, on a cluster)
    stops them anyway. In a Ray session the caller started itself they run to their end.
    """
    from tqdm import tqdm

    frames = list(frames)
    job_ref = put_job(dataset, param_sets, modes, model, diagnose)
    chunks = chunk_frames(frames, len(param_sets), _cluster_cpus(), chunk_size)
    task = evaluate_chunk.options(max_retries=max_retries)
    pending: dict[ray.ObjectRef, tuple[int, int]] = {}
    for cell in range(len(param_sets)):
        for c, chunk in enumerate(chunks):
            pending[task.remote([job_ref], cell, chunk)] = (cell, c)
    parts: list[dict[int, list[FrameOutcome]]] = [{} for _ in param_sets]
    done: list[list[FrameOutcome] | None] = [None] * len(param_sets)
    bar = tqdm(total=len(frames) * len(param_sets), desc="eval (ray)", unit="frame", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            cell, c = pending.pop(ready[0])
            outcomes = _get(ready[0])
            parts[cell][c] = outcomes
            bar.update(len(outcomes))
            if on_outcome is not None:
                for o in outcomes:
                    on_outcome([o])
            if len(parts[cell]) == len(chunks):
                done[cell] = [o for k in range(len(chunks)) for o in parts[cell].pop(k)]
                if len(done) > 1:
                    bar.set_postfix_str(f"points {sum(d is not None for d in done)}/{len(done)}")
                if on_cell is not None:
                    on_cell(cell, done[cell])
    finally:
        bar.close()
    return [d if d is not None else [] for d in done]


def _get(ref: ray.ObjectRef) -> Any:
    try:
        return ray.get(ref)
    except RayTaskError as exc:
        if isinstance(exc.cause, USER_ERRORS):
            raise exc.cause from None  # the worker's one-line message, not Ray's traceback
        raise
