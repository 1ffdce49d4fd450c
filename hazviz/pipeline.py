"""The cached pipeline: one frame in, one :class:`FrameResult` holding every stage's output out.

Each stage is a pure function of its upstream results and its own parameter block. The
pipeline memoises every stage by (frame, the parameter blocks it depends on), so moving a tile
slider re-runs tiles -> warp -> detector -> merge and never RANSAC. Stage names are those of
:data:`hazviz.params.STAGES`.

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
from concurrent.futures import ThreadPoolExecutor
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Collection, Iterable, Iterator

import numpy as np

from hazviz.data.dataset import DatasetError, Frame
from hazviz.detect import Detections, Detector
from hazviz.geometry.cloud import Cloud, backproject
from hazviz.geometry.dense import cut_tiles, dense_regions, warp_regions
from hazviz.geometry.planes import PlaneSet, find_planes
from hazviz.geometry.tiles import TileSet, grid_tiles, make_tiles, warp_tiles
from hazviz.geometry.viewpoint import VirtualView, virtual_view
from hazviz.params import STAGES, ParamError, Params, spec_for

log = logging.getLogger(__name__)

SKIP_WORDS = {"magnified": "over-magnified", "blank": "blank", "budget": "over budget"}

# The detector runs at this score floor (or lower, when the confidence is set lower) and the
# confidence threshold is applied afterwards; see Detections.above. Moving the confidence slider
# then re-runs only the merge, never the CNN.
CONFIDENCE_FLOOR = 0.05

_GEOMETRY = ("cloud", "planes", "view", "tiles")
_DETECTOR_RUN = ("detector.model", "detector.names", "detector.provider", "detector.nms_iou", "detection_floor")

# Stage name -> what its output depends on, upstream included: a parameter block, one
# "block.field" parameter, or "detection_floor". This table is the whole cache-invalidation rule.
STAGE_DEPENDENCIES: dict[str, tuple[str, ...]] = {
    "cloud": ("cloud",),
    "planes": ("cloud", "planes"),
    "view": ("cloud", "planes", "view"),
    "tiles": _GEOMETRY,
    "warp": _GEOMETRY + ("detector.model",),  # a fixed-input model is never run dense
    "detector": _GEOMETRY + _DETECTOR_RUN + ("detector.classifier",),
    "merge": _GEOMETRY + _DETECTOR_RUN + ("detector.classifier", "detector.confidence", "merge"),
    "baseline": _DETECTOR_RUN + ("detector.baseline_size",),
    "baseline_tiled": ("tiles", "merge") + _DETECTOR_RUN + ("detector.confidence",),
}
RECTIFY_STAGES = ("cloud", "planes", "view", "tiles", "warp")
RECTIFIED_STAGES = RECTIFY_STAGES + ("detector", "merge")  # everything the rectified detections cost
# The detection outputs Pipeline.run can be asked for, by the stage that produces each.
OUTPUT_STAGES = ("merge", "baseline", "baseline_tiled")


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

            self._tile_detections = detections_in_tiles(self.region_detections, self.regions, self.tiles)
        return self._tile_detections

    @tile_detections.setter
    def tile_detections(self, value: list[Detections] | None) -> None:
        self._tile_detections = value

    @property
    def rectify_ms(self) -> float:
        return sum(self.timings_ms.get(s, 0.0) for s in RECTIFY_STAGES)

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
                         + ", ".join(f"{n} {SKIP_WORDS[r]}" for r, n in skipped.items()) + ")")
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


def frame_gravity(frame: Frame) -> np.ndarray | None:
    """(3,) gravity in the camera frame when the frame's source measured it (an IMU; a synthetic
    frame's ``gravity`` record), else None."""
    g = frame.meta.get("gravity") if frame.meta else None
    if g is None:
        return None
    g = np.asarray(g, np.float64).reshape(-1)
    return g if g.shape == (3,) and np.all(np.isfinite(g)) and np.linalg.norm(g) > 0 else None


def detection_floor(params: Params) -> float:
    """The score the detector runs at: the confidence threshold, or the cacheable floor when higher."""
    return min(params.detector.confidence, CONFIDENCE_FLOOR)


def _dependency_value(params: Params, dependency: str) -> Any:
    if dependency == "detection_floor":
        return detection_floor(params)
    return params.get(dependency) if "." in dependency else getattr(params, dependency)


_tile_notices: set[tuple[str, int, int]] = set()  # (model, tile side, input side) already said once


def tiles_for_detector(params: Params, detector: Detector | None) -> Params:
    """The params a frame runs with for ``detector``: tiles at its fixed input side.

    A fixed-input model letterboxes every tile to its input, so 320 px tiles into a 640 model are
    upscaled 2x and the sign's pixel size no longer matches the canonical views. While
    ``tiles.tile_size`` is at its default, the tiles take the model's input side; a size set on
    purpose is kept, with one warning per model and size.
    """
    fixed = getattr(detector, "fixed_input", None)
    size = params.tiles.tile_size
    if not fixed or min(fixed) == size:
        return params
    side = int(min(fixed))
    notice = (str(getattr(detector, "path", "")), size, side)
    if size == spec_for("tiles.tile_size").default:
        try:
            fitted = params.update({"tiles.tile_size": side})
        except ParamError:
            fitted = None
        if fitted is not None:
            if notice not in _tile_notices:
                _tile_notices.add(notice)
                log.info("model %s takes a fixed %dx%d input: tiles are %d px to match", notice[0], *fixed, side)
            return fitted
    if notice not in _tile_notices:
        _tile_notices.add(notice)
        log.warning("model %s takes a fixed %dx%d input: each %d px tile is scaled %.2fx to it "
                    "(set tiles.tile_size=%d to match)", notice[0], fixed[0], fixed[1], size, side / size, side)
    return params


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


NO_DEPTH_REASONS = ("no valid depth", "only ")  # PlaneSet.reason when the cloud itself was empty


@dataclass
class FrameTally:
    """Which frames of a run found no plane or had no valid depth, for one summary line."""

    frames: int = 0
    no_plane: list[int] = field(default_factory=list)
    no_depth: list[int] = field(default_factory=list)

    def add(self, index: int, plane_reason: str | None) -> None:
        """Count frame ``index``; ``plane_reason`` is its ``PlaneSet.reason`` (None: planes found)."""
        self.frames += 1
        if plane_reason:
            (self.no_depth if plane_reason.startswith(NO_DEPTH_REASONS) else self.no_plane).append(index)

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
        detector: a :class:`Detector`, or a callable ``model_path -> Detector`` used to (re)load the
            model named by ``detector.model`` (called with ``names=`` when ``detector.names`` is set
            and ``provider=`` when ``detector.provider`` is not cpu); None runs the geometry only.
            A fixed-input detector sets the tile size (:func:`tiles_for_detector`).
        cache_size: results kept per stage (a few frames back and forth while stepping).
    """

    def __init__(self, params: Params | None = None, detector: Detector | Callable[..., Detector] | None = None,
                 cache_size: int = 4):
        self.params = params or Params()
        self._detector_source = detector
        self._detectors: dict[tuple[str, str], Detector] = {}
        self._detector_lock = threading.Lock()
        self._caches = {stage.name: _StageCache(cache_size) for stage in STAGES}
        self.stage_runs: dict[str, int] = {stage.name: 0 for stage in STAGES}  # how often each stage really ran

    def detector(self, params: Params) -> Detector | None:
        src = self._detector_source
        if src is None:
            return None
        if not callable(src) or hasattr(src, "detect"):
            return src  # a ready Detector
        model, names, provider = params.detector.model, params.detector.names, params.detector.provider
        key = (model, names, provider)
        options = {**({"names": names} if names else {}), **({"provider": provider} if provider != "cpu" else {})}
        with self._detector_lock:
            if key not in self._detectors:
                self._detectors.clear()  # keep one model in memory
                self._detectors[key] = src(model, **options)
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
        params = tiles_for_detector(params, detector)
        if outputs is None:
            outputs = ("merge", "baseline") if params.detector.baseline else ("merge",)
        unknown = set(outputs) - set(OUTPUT_STAGES)
        if unknown:
            raise ValueError(f"unknown pipeline outputs {sorted(unknown)}; choose from {', '.join(OUTPUT_STAGES)}")
        timings: dict[str, float] = {}
        cached: set[str] = set()

        def stage(name: str, fn: Callable[[], Any]) -> Any:
            key = (frame.key, tuple(_dependency_value(params, dep) for dep in STAGE_DEPENDENCIES[name]))
            hit = self._caches[name].get(key)
            if hit is not _MISS:
                timings[name] = 0.0
                cached.add(name)
                return hit
            t0 = time.perf_counter()
            value = fn()
            timings[name] = (time.perf_counter() - t0) * 1e3
            self.stage_runs[name] += 1
            self._caches[name].put(key, value)
            return value

        cloud = stage("cloud", lambda: backproject(frame.depth, frame.K, frame.rgb, params.cloud))
        planes = stage("planes", lambda: find_planes(cloud, params.planes, frame_gravity(frame)))
        views = stage("view", lambda: tuple(
            virtual_view(i, planes.planes[i], frame.K, frame.size, params.view, planes.up) for i in planes.accepted))
        tiles = stage("tiles", lambda: make_tiles(
            views, frame.size, params.tiles, frame.rgb, [(p.support, p.support_stride) for p in planes.planes]))
        regions, region_images, tile_images = None, None, None
        # A model with a fixed input size would letterbox (rescale) a region: the scale the
        # rectification fixed is kept only on tiles of its input size.
        if params.tiles.dense and getattr(detector, "dynamic", True):
            regions, region_images = stage("warp", lambda: _warp_dense(frame.rgb, tiles, views))
        else:
            tile_images = stage("warp", lambda: warp_tiles(frame.rgb, tiles))
        result = FrameResult(frame=frame, params=params, cloud=cloud, planes=planes, views=views, tiles=tiles,
                             warped_tiles=tile_images, regions=regions, region_images=region_images,
                             timings_ms=timings)

        if detector is not None:
            from hazviz.detect.classify import reclassify
            from hazviz.detect.merge import back_project_and_merge, detect_baseline

            det = params.detector
            floor = detection_floor(params)
            result.model = getattr(detector, "path", None)
            if "merge" in outputs:
                inputs = region_images if region_images is not None else list(tile_images)
                raw = [d.above(det.confidence) for d in stage("detector", lambda: reclassify(
                    inputs, detector.detect(inputs, floor, det.nms_iou), det.classifier, result.model))]
                if regions is not None:
                    result.region_detections = raw  # tile_detections follow on first read
                else:
                    result.tile_detections = raw
                result.detections = stage("merge", lambda: back_project_and_merge(
                    raw, regions if regions is not None else tiles, views, frame.size, params.merge))
            if "baseline" in outputs:
                result.baseline = stage("baseline", lambda: detect_baseline(
                    detector, frame.rgb, dataclasses.replace(det, confidence=floor))).above(det.confidence)
            if "baseline_tiled" in outputs:
                result.baseline_tiled = stage("baseline_tiled", lambda: _baseline_tiled(detector, frame, params))
        result.cached = frozenset(cached)
        return result


def run_overlapped(pipeline: Pipeline, frames: Iterable[Frame], params: Params | None = None,
                   outputs: Collection[str] | None = None) -> Iterator[FrameResult]:
    """:meth:`Pipeline.run` over ``frames``, in order, with frame t+1 read and its geometry
    (cloud .. warp) computed in a second thread while frame t's detector, merge and whatever the
    caller does with the result (logging) run in this one.

    onnxruntime, OpenCV and most numpy kernels release the GIL, so the two threads overlap on two
    cores. Each result carries the geometry's real stage times (not the cache hits of the second
    call).
    """
    frames = iter(frames)

    def advance() -> tuple[Frame | None, FrameResult | None]:
        # the next frame is read (decoded) in the geometry thread too
        frame = next(frames, None)
        return frame, None if frame is None else pipeline.run(frame, params, outputs=())

    with ThreadPoolExecutor(1, thread_name_prefix="hazviz-geometry") as pool:
        pending = pool.submit(advance)
        while True:
            frame, geo = pending.result()
            if frame is None:
                return
            pending = pool.submit(advance)
            result = pipeline.run(frame, params, outputs)
            result.timings_ms.update(geo.timings_ms)
            result.cached = (result.cached - set(geo.timings_ms)) | geo.cached
            yield result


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
