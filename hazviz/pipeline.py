"""The cached pipeline: one frame in, one :class:`FrameResult` holding every stage's output out.

Each stage is a pure function of its upstream results and its own parameter block. The
pipeline memoises every stage by (frame, the parameter blocks it depends on), so moving a tile
slider re-runs tiles -> warp -> detector -> merge and never RANSAC. Stage names are those of
:data:`hazviz.params.STAGES`, whose entries also say what each depends on.

Besides the rectified detections (``detector`` -> ``merge``) the pipeline runs two references on
the raw image: ``baseline``, the paper's baseline (the detector on the whole image resized to
``detector.baseline_size``), and ``baseline_tiled``, the rectified mode's tiling, detector and
merge over the raw image at native resolution with no plane and no warp.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Collection

import numpy as np

from hazviz.data.frame import Frame
from hazviz.errors import DatasetError
from hazviz.detect import Detections, Detector
from hazviz.detect.loading import TileFit, fit_tiles
from hazviz.geometry.cloud import Cloud, backproject
from hazviz.geometry.dense import cut_tiles, dense_regions, warp_regions
from hazviz.geometry.planes import NoPlane, PlaneSet, find_planes
from hazviz.geometry.tiles import grid_tiles, make_tiles, warp_tiles
from hazviz.geometry.tileset import TileSet
from hazviz.geometry.viewpoint import VirtualView, virtual_view
from hazviz.params import STAGES, DetectorParams, Params, stage_chain, stage_dependencies

log = logging.getLogger(__name__)

RECTIFY_STAGES = stage_chain("warp")      # the rectification: cloud .. warp
RECTIFIED_STAGES = stage_chain("merge")   # everything the rectified detections cost
# The detection outputs Pipeline.run can be asked for, by the stage that produces each.
OUTPUT_STAGES = tuple(s.name for s in STAGES if s.output)

# A ready Detector, or a loader called with the detector parameters (see Pipeline).
DetectorSource = Detector | Callable[[DetectorParams], Detector | None]


@dataclass(eq=False)
class FrameResult:
    """Everything the pipeline produced for one frame with one parameter set.

    ``detections`` are in original-image pixels after the cross-tile merge; ``tile_detections[t]``
    are in tile ``t``'s pixels. With ``tiles.dense`` the detector runs on ``regions`` (see
    :mod:`hazviz.geometry.dense`), ``region_detections[r]`` are in region ``r``'s pixels, and
    ``tile_detections[t]`` are the region detections lying inside tile ``t``, for the tile view; ``baseline`` and ``baseline_tiled`` are in original-image pixels.
    Detector-dependent fields are None when no detector was given or their stage was not asked for.
    """

    frame: Frame
    params: Params
    cloud: Cloud
    planes: PlaneSet
    views: tuple[VirtualView, ...]
    tiles: TileSet
    warped_tiles: np.ndarray | None  # (T, h, w, 3) uint8 tile images; None with tiles.dense (see tile_images)
    regions: TileSet | None = None  # with tiles.dense: what the detector ran on, one region per tile cluster
    region_images: list[np.ndarray] | None = None  # with tiles.dense: (h_r, w_r, 3) uint8 per region
    # per tile, in its pixels; with tiles.dense derived from region_detections (see tile_detections)
    _tile_detections: list[Detections] | None = field(default=None, repr=False)
    region_detections: list[Detections] | None = None  # with tiles.dense: per region, in its pixels
    detections: Detections | None = None
    baseline: Detections | None = None
    baseline_tiled: Detections | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)  # time spent in this run; 0 when cached
    cached: frozenset[str] = frozenset()  # stages served from the cache
    model: str | None = None  # the detector's model path
    tile_fit: TileFit | None = None  # how a fixed-input model's input met tiles.tile_size (see fit_tiles)

    @property
    def tile_images(self) -> np.ndarray:
        """(T, h, w, 3) uint8 tile images. With ``tiles.dense`` they are cut out of the region
        images on first use: only displays need them, so the pipeline does not pay for it."""
        if self.warped_tiles is None:
            if self.regions is None or self.region_images is None:
                raise ValueError("a FrameResult needs warped_tiles or regions with their images")
            self.warped_tiles = cut_tiles(self.region_images, self.regions, self.tiles)
        return self.warped_tiles

    @property
    def tile_detections(self) -> list[Detections] | None:
        """Per-tile detections, in each tile's pixels; None without a detector. With ``tiles.dense``
        they are picked out of ``region_detections`` on first use: only displays and the diagnosis
        read them, so the pipeline does not pay for it."""
        if self._tile_detections is None and self.region_detections is not None and self.regions is not None:
            from hazviz.detect.merge import detections_in_tiles

            names = self.region_detections[0].names if self.region_detections else {}
            self._tile_detections = [d.named(names) for d in
                                     detections_in_tiles(self.region_detections, self.regions, self.tiles)]
        return self._tile_detections

    @tile_detections.setter
    def tile_detections(self, value: list[Detections] | None) -> None:
        self._tile_detections = value

    @property
    def rectify_ms(self) -> float:
        return sum(self.timings_ms.get(s, 0.0) for s in RECTIFY_STAGES)

    def __repr__(self) -> str:
        """``FrameResult(2 planes, 12 tiles, 13 detections, 9 baseline; 38.1 ms)``, the time of the stages run."""
        n, t = len(self.planes.accepted), len(self.tiles)
        parts = [f"{n} plane{'s' * (n != 1)}", f"{t} tile{'s' * (t != 1)}"] + [
            f"{len(d)} {name}" + ("s" * (len(d) != 1) if name == "detection" else "") for name, d in
            (("detection", self.detections), ("baseline", self.baseline), ("baseline (tiled)", self.baseline_tiled))
            if d is not None]
        return f"FrameResult({', '.join(parts)}; {sum(self.timings_ms.values()):.1f} ms)"

    def summary(self) -> str:
        """One line on what happened, e.g. for a status bar or a text log."""
        planes = self.planes.planes
        rejected = [p.rejected for p in planes if p.rejected]
        parts = [f"{len(planes) - len(rejected)} plane{'s' if len(planes) - len(rejected) != 1 else ''}"]
        if rejected:
            parts[0] += f" ({len(rejected)} rejected: {', '.join(sorted(set(rejected)))})"
        if self.planes.reason:
            parts.append(f"no plane: {self.planes.reason}")
        skipped = self.tiles.skipped_by_reason()
        if skipped:
            parts.append(f"{len(self.tiles)} of {self.tiles.requested} tiles (skipped "
                         + ", ".join(f"{n} {r.words}" for r, n in skipped.items()) + ")")
        else:
            parts.append(f"{len(self.tiles)} tiles" + (f" (capped from {self.tiles.requested})" if self.tiles.capped else ""))
        parts.append(f"up from {self.planes.up_source}")
        if self.detections is not None:
            parts.append(f"{len(self.detections)} detections")
        if self.baseline is not None:
            parts.append(f"{len(self.baseline)} baseline")
        if self.baseline_tiled is not None:
            parts.append(f"{len(self.baseline_tiled)} baseline (tiled)")
        return ", ".join(parts)


def detection_floor(params: Params) -> float:
    """The score the detector runs at: ``detector.score_floor``, or the confidence threshold when lower.

    The confidence threshold is applied afterwards (see Detections.above), so moving it re-runs
    only the merge, never the CNN.
    """
    return min(params.detector.confidence, params.detector.score_floor)


def _dependency_value(params: Params, dependency: str) -> Any:
    if dependency == "detection_floor":
        return detection_floor(params)
    return params.get(dependency) if "." in dependency else getattr(params, dependency)


def check_frame(frame: Frame) -> None:
    """Refuse a frame the stages would misread: rgb (H, W, 3) uint8 beside depth (H, W), finite K."""
    name = f"frame {frame.stem or frame.index}"
    rgb, depth, K = np.asarray(frame.rgb), np.asarray(frame.depth), np.asarray(frame.K)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise DatasetError(f"{name}: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if depth.shape != rgb.shape[:2]:
        raise DatasetError(f"{name}: depth is {depth.shape[1] if depth.ndim > 1 else '?'}x{depth.shape[0]} "
                           f"but rgb is {rgb.shape[1]}x{rgb.shape[0]}; they must be aligned and the same size")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise DatasetError(f"{name}: intrinsics K must be a finite 3x3 matrix with positive fx, fy, got {K.tolist()}")


@dataclass
class FrameTally:
    """Which frames of a run found no plane or had no valid depth, for one summary line."""

    frames: int = 0
    no_plane: list[int] = field(default_factory=list)
    no_depth: list[int] = field(default_factory=list)

    def add(self, index: int, plane_reason: NoPlane | None) -> None:
        """Count frame ``index``; ``plane_reason`` is its ``PlaneSet.reason`` (None: planes found)."""
        self.frames += 1
        if plane_reason is not None:
            (self.no_depth if plane_reason.no_depth else self.no_plane).append(index)

    def summary(self) -> str | None:
        """E.g. ``"2 of 18 frames found no plane (frames 3, 7); 1 had no valid depth (frame 5)"``, or None."""
        def listed(indices: list[int]) -> str:
            shown = ", ".join(map(str, indices[:10])) + (" ..." if len(indices) > 10 else "")
            return f"frame{'s' if len(indices) > 1 else ''} {shown}"
        parts = []
        if self.no_plane:
            parts.append(f"{len(self.no_plane)} found no plane ({listed(self.no_plane)})")
        if self.no_depth:
            parts.append(f"{len(self.no_depth)} had no valid depth ({listed(self.no_depth)})")
        return f"of {self.frames} frames, " + "; ".join(parts) if parts else None


class _StageCache:
    """A small LRU per stage; the key is (frame key, dependent parameter blocks)."""

    def __init__(self, size: int):
        self.size = size
        self.entries: OrderedDict[Any, Any] = OrderedDict()
        self._lock = threading.Lock()  # run_overlapped fills it from a second thread

    def get(self, key: Any) -> Any:
        with self._lock:
            if key in self.entries:
                self.entries.move_to_end(key)
                return self.entries[key]
            return _MISS

    def put(self, key: Any, value: Any) -> None:
        with self._lock:
            self.entries[key] = value
            self.entries.move_to_end(key)
            while len(self.entries) > self.size:
                self.entries.popitem(last=False)


_MISS = object()


class Pipeline:
    """Runs and caches the stages for frames.

    Args:
        params: default parameters for :meth:`run`.
        detector: a :class:`Detector`, or a loader called with the ``detector`` parameter block
            whenever ``detector.model``, ``detector.names`` or ``detector.provider`` changes
            (:func:`~hazviz.detect.loading.load_detector_for`, or one that returns None when the
            model is missing); None runs the geometry only. A fixed-input detector sets the tile
            size (:func:`~hazviz.detect.loading.fit_tiles`), said once per pipeline.
        cache_size: results kept per stage (a few frames back and forth while stepping).
    """

    def __init__(self, params: Params | None = None, detector: DetectorSource | None = None, cache_size: int = 4):
        self.params = params or Params()
        self._detector_source = detector
        self._detectors: dict[tuple[str, str, bool, str], Detector | None] = {}
        self._detector_lock = threading.Lock()
        self._caches = {stage.name: _StageCache(cache_size) for stage in STAGES}
        self.stage_runs: dict[str, int] = {stage.name: 0 for stage in STAGES}  # how often each stage really ran
        self._tile_fits_told: set[TileFit] = set()

    def __repr__(self) -> str:
        """``Pipeline(detector=OnnxDetector('hazmat_centernet.onnx', ...), params: 2 changed)``."""
        src, changed = self._detector_source, len(self.params.diff())
        shown = repr(src) if src is None or not callable(src) or hasattr(src, "detect") else getattr(src, "__name__", "loader")
        return f"Pipeline(detector={shown[:140]}, params: {f'{changed} changed' if changed else 'defaults'})"

    def detector(self, params: Params) -> Detector | None:
        """The detector ``params`` run with: the given one, or the loader's for ``params.detector``
        (one model kept in memory)."""
        src = self._detector_source
        if src is None:
            return None
        if not callable(src) or hasattr(src, "detect"):
            return src  # a ready Detector
        det = params.detector
        key = (det.model, det.names, det.names_override, det.provider)
        with self._detector_lock:
            if key not in self._detectors:
                self._detectors.clear()  # keep one model in memory
                self._detectors[key] = src(det)
            return self._detectors[key]

    def clear(self) -> None:
        for cache in self._caches.values():
            cache.entries.clear()

    def run(self, frame: Frame, params: Params | None = None, outputs: Collection[str] | None = None) -> FrameResult:
        """Run (or serve from the cache) the stages ``outputs`` need for ``frame``.

        Args:
            outputs: detection stages to produce, from :data:`OUTPUT_STAGES`: ``merge`` fills
                ``detections`` (and ``tile_detections``), ``baseline`` and ``baseline_tiled`` the
                fields of those names. None: ``merge``, plus ``baseline`` when ``detector.baseline``
                is on. The geometry stages always run.

        Raises:
            DatasetError: rgb is not (H, W, 3) uint8, depth not (H, W) of the same size, or K not a
                finite (3, 3) matrix with positive focal lengths.
        """
        check_frame(frame)
        params = params or self.params
        detector = self.detector(params)
        params, tile_fit = fit_tiles(params, detector)
        self._tell(tile_fit)
        outputs = check_outputs(params, outputs)
        run = _Run(self, frame, params)
        result = self._rectify(run, detector)
        result.tile_fit = tile_fit
        if detector is not None:
            self._detect(run, detector, result, outputs)
        result.cached = frozenset(run.cached)
        return result

    def _tell(self, fit: TileFit | None) -> None:
        """Log how a fixed-input model met the tile size, once per pipeline and fit."""
        with self._detector_lock:
            if fit is None or fit in self._tile_fits_told:
                return
            self._tile_fits_told.add(fit)
        if fit.fitted:
            log.info("%s", fit.message())
        else:
            log.warning("%s", fit.message())

    def _rectify(self, run: _Run, detector: Detector | None) -> FrameResult:
        """The geometry stages, cloud .. warp, into a new result."""
        frame, params = run.frame, run.params
        cloud = run.stage("cloud", lambda: backproject(frame.depth, frame.K, frame.rgb, params.cloud))
        planes = run.stage("planes", lambda: find_planes(cloud, params.planes, frame.gravity, frame.rgb, frame.K))
        views = run.stage("view", lambda: tuple(
            virtual_view(i, planes.planes[i], frame.K, frame.size, params.view, planes.up) for i in planes.accepted))
        tiles = run.stage("tiles", lambda: make_tiles(
            views, frame.size, params.tiles, frame.rgb, [(p.support, p.support_stride) for p in planes.planes]))
        regions, region_images, tile_images = None, None, None
        # A model with a fixed input size would letterbox (rescale) a region: the scale the
        # rectification fixed is kept only on tiles of its input size.
        if params.tiles.dense and getattr(detector, "dynamic", True):
            regions, region_images = run.stage("warp", lambda: _warp_dense(frame.rgb, tiles, views))
        else:
            tile_images = run.stage("warp", lambda: warp_tiles(frame.rgb, tiles))
        return FrameResult(frame=frame, params=params, cloud=cloud, planes=planes, views=views, tiles=tiles,
                           warped_tiles=tile_images, regions=regions, region_images=region_images,
                           timings_ms=run.timings)

    def _detect(self, run: _Run, detector: Detector, result: FrameResult, outputs: Collection[str]) -> None:
        """The detection stages ``outputs`` asks for, into ``result``."""
        from hazviz.detect.classify import reclassify
        from hazviz.detect.merge import back_project_and_merge, detect_baseline

        frame, params = run.frame, run.params
        det = params.detector
        floor = detection_floor(params)
        names = getattr(detector, "class_names", None) or {}  # every output carries the detector's names
        result.model = getattr(detector, "path", None)
        if "merge" in outputs:
            regions = result.regions
            inputs = result.region_images if regions is not None else list(result.warped_tiles)
            raw = [d.above(det.confidence).named(names) for d in run.stage("detector", lambda: reclassify(
                inputs, detector.detect(inputs, floor, det.nms_iou), det.classifier, result.model))]
            if regions is not None:
                result.region_detections = raw  # tile_detections follow on first read
            else:
                result.tile_detections = raw
            result.detections = run.stage("merge", lambda: back_project_and_merge(
                raw, regions if regions is not None else result.tiles, result.views, frame.size, params.merge)).named(names)
        if "baseline" in outputs:
            result.baseline = run.stage("baseline", lambda: detect_baseline(
                detector, frame.rgb, dataclasses.replace(det, confidence=floor))).above(det.confidence).named(names)
        if "baseline_tiled" in outputs:
            result.baseline_tiled = run.stage("baseline_tiled", lambda: _baseline_tiled(detector, frame, params)).named(names)


class _Run:
    """One :meth:`Pipeline.run` call: its frame and parameters, and the stages it ran or found cached."""

    def __init__(self, pipeline: Pipeline, frame: Frame, params: Params):
        self.pipeline, self.frame, self.params = pipeline, frame, params
        self.timings: dict[str, float] = {}
        self.cached: set[str] = set()

    def stage(self, name: str, fn: Callable[[], Any]) -> Any:
        """Stage ``name``'s output: from the cache when the frame and everything the stage depends
        on (:func:`~hazviz.params.stage_dependencies`) are unchanged, else ``fn()``, timed."""
        key = (self.frame.key, tuple(_dependency_value(self.params, dep) for dep in stage_dependencies(name)))
        cache = self.pipeline._caches[name]
        hit = cache.get(key)
        if hit is not _MISS:
            self.timings[name] = 0.0
            self.cached.add(name)
            return hit
        t0 = time.perf_counter()
        value = fn()
        self.timings[name] = (time.perf_counter() - t0) * 1e3
        self.pipeline.stage_runs[name] += 1
        cache.put(key, value)
        return value


def check_outputs(params: Params, outputs: Collection[str] | None) -> Collection[str]:
    """``outputs`` checked against :data:`OUTPUT_STAGES`; None: merge, and the baseline when on."""
    if outputs is None:
        return ("merge", "baseline") if params.detector.baseline else ("merge",)
    unknown = set(outputs) - set(OUTPUT_STAGES)
    if unknown:
        raise ValueError(f"unknown pipeline outputs {sorted(unknown)}; choose from {', '.join(OUTPUT_STAGES)}")
    return outputs


def _warp_dense(rgb: np.ndarray, tiles: TileSet, views: tuple[VirtualView, ...]) -> tuple[TileSet, list[np.ndarray]]:
    """Dense mode's warp: the regions and their images."""
    regions = dense_regions(tiles, views)
    return regions, warp_regions(rgb, regions)


def _baseline_tiled(detector: Detector, frame: Frame, params: Params) -> Detections:
    """The rectified mode's tiles, detector and merge on the raw image: no plane, no warp."""
    from hazviz.detect.merge import back_project_and_merge

    tiles = grid_tiles(frame.size, params.tiles)
    det = params.detector
    tile_dets = detector.detect(list(warp_tiles(frame.rgb, tiles)), det.confidence, det.nms_iou)
    return back_project_and_merge(tile_dets, tiles, (), frame.size, params.merge)
