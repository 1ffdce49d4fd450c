"""Map a :class:`~hazviz.pipeline.FrameResult` onto rerun entities, one batch per entity.

The world frame is the camera frame (OpenCV: x right, y down, z forward); the camera is static.
Entity paths live in the constants below and nowhere else. :func:`log_static` writes what never
changes (coordinates, class labels, series styles, the method description); :func:`log_frame`
writes one frame on the ``frame`` timeline. Entities whose number varies from frame to frame
(planes, virtual views, tiles, detections) are cleared before each frame is written, so a frame
re-logged with other parameters (the live app) never shows stale planes.

Colours and labels follow :mod:`hazviz.viz.style`: green hit, red false positive, yellow missed,
one colour per plane for everything derived from it. Virtual views are logged in order of
meaning (:func:`hazviz.viz.outcomes.view_order`): slot 0 is the view of the plane with the most
signs, so the board comes before its wall; each slot has the raw crop of the same plane region
beside it under :func:`crop_path`.
"""

from __future__ import annotations

import functools
import math
import time
import weakref
from concurrent.futures import Future, ThreadPoolExecutor
from importlib.resources import files
from typing import Callable, Mapping

import cv2
import numpy as np
import rerun as rr

from hazviz.params import Params
from hazviz.params import STAGES
from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.compose import plane_region, rectify, view_canvas, view_image_transform
from hazviz.viz.outcomes import Judged, Outcomes, caption, counts_line, judge

FRAME_TIMELINE = "frame"        # the dataset frame index
REVISION_TIMELINE = "revision"  # the live app: parameter sets requested so far (before/after a change)

# --- entity paths -----------------------------------------------------------------------------
WORLD = "/world"
IMAGE = "/world/camera/image"                 # Pinhole(K): 2D views of the original image start here
RGB = f"{IMAGE}/rgb"
GT = f"{IMAGE}/gt"                            # thin white outlines; class in the hover/selection info
DETECTIONS = f"{IMAGE}/detections"            # ours: merged, back-projected quadrilaterals
MISSED = f"{IMAGE}/missed"                    # ground truth we missed, labelled with the diagnosed cause
BASELINE = f"{IMAGE}/baseline"                # the raw-image baseline's boxes
BASELINE_MISSED = f"{IMAGE}/baseline_missed"  # ground truth the baseline missed
TILE_FOOTPRINTS = f"{IMAGE}/tile_footprints"
TILE_SKIPPED = f"{IMAGE}/tile_skipped"        # footprints of the tiles the budget did not run, labelled why
DEPTH_CAMERA = "/world/camera/depth"          # Pinhole at the depth's (reduced) resolution
DEPTH = f"{DEPTH_CAMERA}/image"
CLOUD = "/world/cloud"                        # points of no plane; plane points live under PLANES
PLANES = "/world/planes"
VIRTUAL = "/world/virtual"
CROPS = "/crops"                              # per view slot: the raw image's region of that plane
TILES = "/tiles"                              # every tile image in one mosaic
TILE_MOSAIC = f"{TILES}/images"
TILE_GRID = f"{TILES}/grid"
TILE_DETECTIONS = f"{TILES}/detections"
CAPTION = "/caption"                          # "60° · 1.5 m · baseline 3/13 · ours 13/13 · 1 FP"
TIMINGS = "/timings"
METRICS = "/metrics"
LOG = "/log"
RUN_LOG = f"{LOG}/run"                        # a frame that could not be recorded says why here, at its frame
PARAMS = "/params"
PLANE_TABLE = "/plane_table"
DESCRIPTION = "/description"
TALK = "/talk"                                # the talk layout's step texts and the eval plot
EVAL_PLOT = f"{TALK}/ap50_vs_angle"

# --- display budget: what one frame costs the viewer -----------------------------------------------
DEPTH_STEP = 2              # log every n-th depth pixel (full-resolution 16-bit depth alone is ~1.4 MB)
MAX_CLOUD_POINTS = 25_000   # cloud points shown (evenly strided, display only)
MAX_VIEW_SIDE = 800         # long side of the fixed canvas of every rectified view; larger views are downscaled
MAX_CROP_SIDE = 400         # long side of the fixed canvas of every raw plane crop
MAX_MOSAIC_TILES = 64       # tiles in the mosaic (the footprints show all)
MOSAIC_SCALE = 0.5          # mosaic cells at half the tile size: its JPEG was most of a frame's logging time
JPEG_THREADS = 2            # images of one frame are JPEG-encoded in parallel (OpenCV releases the GIL); 0: inline
JPEG_QUALITY = 80           # colour, rectified and tile images
VIEW_FRUSTUM_DEPTH = 0.3    # m; the rectified image itself is shown in 2D only (its canvas is padded)

# Per recording: how many planes and views were ever logged, so that those beyond this frame's
# count get cleared. Everything else is re-logged every frame, as an empty batch when absent:
# clearing an entity and re-logging it at the same time makes rerun's transform tree drop a
# Pinhole ("does not form the root of a 2D subspace").
_LOGGED_COUNTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LOGGED_PARAMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # rec -> the Params last logged
# rec -> (views tuple, slot order) last logged: while only tile, detector or merge parameters move,
# the pipeline's cache hands out the same views, whose poses and images are on screen already
_LOGGED_VIEWS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@functools.cache
def _encoder() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(JPEG_THREADS, thread_name_prefix="hazviz-jpeg")


class _Images:
    """The JPEG images of one :func:`log_frame` call: encoded in :data:`JPEG_THREADS` threads while
    the rest of the frame is logged, then logged in the order they were posted."""

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self.pending: list[tuple[str, Future]] = []

    def post(self, path: str, rgb: np.ndarray, quality: int) -> None:
        if JPEG_THREADS < 1:
            self.rec.log(path, _jpeg(rgb, quality))
            return
        self.pending.append((path, _encoder().submit(_jpeg, rgb, quality)))

    def flush(self) -> None:
        for path, future in self.pending:
            self.rec.log(path, future.result())
        self.pending.clear()


def plane_path(k: int) -> str:
    """``/world/planes/{k}`` with ``inliers`` (Points3D), ``polygon`` (LineStrips3D), ``normal`` (Arrows3D)."""
    return f"{PLANES}/{k}"


def view_path(slot: int) -> str:
    """``/world/virtual/{slot}``: Transform3D pose; ``image`` Pinhole with ``rectified``, ``border``,
    ``tiles``, ``regions``, ``detections``. Slot 0 is the most meaningful view of the frame."""
    return f"{VIRTUAL}/{slot}"


VIEW_OUTLINES = ("border", "tiles", "regions")  # the view image's children that are plain line strips
VIEW_IMAGE_CHILDREN = ("rectified", *VIEW_OUTLINES, "detections")  # under view_path(k)/image


def crop_path(slot: int) -> str:
    """``/crops/{slot}``: ``image`` (the raw image's region of slot's plane) and its ``border``."""
    return f"{CROPS}/{slot}"


def timing_path(stage: str) -> str:
    return f"{TIMINGS}/{stage}"


def metric_path(method: str, metric: str) -> str:
    """``/metrics/{ours|baseline}/{precision|recall}``: per-frame precision/recall of a method."""
    return f"{METRICS}/{method}/{metric}"


# --- static ---------------------------------------------------------------------------------------
def description() -> str:
    """The method description shipped as ``hazviz/viz/description.md``."""
    return files("hazviz.viz").joinpath("description.md").read_text(encoding="utf-8")


# The talk layout's steps: (tab title, two lines for the audience).
TALK_STEPS: tuple[tuple[str, str], ...] = (
    ("1 · RGB-D in", "One RGB-D frame: a colour image and a metric depth image from the same camera. "
                     "A detector trained on fronto-parallel signs sees the boards at a steep angle."),
    ("2 · cloud and planes", "The depth becomes a point cloud; RANSAC peels off planes, one colour each. "
                             "Floor and ceiling are rejected (grey)."),
    ("3 · virtual camera", "For each plane a virtual camera looks straight at it from 1.2 m, in the plane's "
                           "colour. The plane-induced homography maps the image into that camera."),
    ("4 · rectified view + tiles", "Left: the raw image of the plane. Right: the same plane rectified, "
                                   "signs at their canonical shape, covered with 320 px tiles at 50 % overlap."),
    ("5 · detections on the tiles", "The canonical-view detector runs on every tile (white boxes), "
                                    "exactly as it was trained."),
    ("6 · result vs baseline", "The tile boxes are warped back and merged. Green: hit, red: false positive, "
                               "yellow: missed. Left the detector on the raw image, right ours."),
    ("7 · AP50 vs angle", "Over the benchmark: the baseline collapses beyond ±45°, the rectified pipeline "
                          "stays flat."),
)


def talk_step_path(i: int) -> str:
    return f"{TALK}/step{i + 1}"


def log_static(rec: rr.RecordingStream, categories: Mapping[int, str | tuple[str, str]], *,
               description_md: str | None = None, eval_plot: np.ndarray | None = None) -> None:
    """Log what holds for the whole recording.

    Args:
        rec: the recording.
        categories: category id -> name (or ``(name, artwork)`` as in ``dataset.CATEGORIES``).
        description_md: markdown for the description document; default the shipped one.
        eval_plot: (H, W, 3) uint8 RGB image of the eval's AP50-vs-angle plot for the talk layout.
    """
    rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
    names = style.class_names(categories)
    # Classes get labels, not colours: a placard colour would read as an outcome (see style).
    rec.log("/", rr.AnnotationContext(
        [rr.ClassDescription(info=rr.AnnotationInfo(id=0, label="background", color=style.UNASSIGNED))]
        + [rr.ClassDescription(info=rr.AnnotationInfo(id=cid, label=name, color=style.GROUND_TRUTH))
           for cid, name in sorted(names.items())]), static=True)
    rec.log(DESCRIPTION, rr.TextDocument(description_md or description(), media_type=rr.MediaType.MARKDOWN),
            static=True)
    for i, (title, text) in enumerate(TALK_STEPS):
        rec.log(talk_step_path(i), rr.TextDocument(f"**{title}**: {text}", media_type=rr.MediaType.MARKDOWN),
                static=True)
    if eval_plot is not None:
        rec.log(EVAL_PLOT, _jpeg(eval_plot, 90), static=True)
    for i, stage in enumerate((*(s.name for s in STAGES), "total", "logging")):
        rec.log(timing_path(stage), rr.SeriesLines(colors=style.series_color(i), names=f"{stage} ms", widths=2),
                static=True)
    rec.log(f"{METRICS}/tiles", rr.SeriesLines(colors=style.TILES_SERIES, names="tiles", widths=2), static=True)
    rec.log(f"{METRICS}/planes", rr.SeriesLines(colors=style.PLANES_SERIES, names="accepted planes", widths=1),
            static=True)
    # colour = method (ours blue, baseline magenta), marker = metric; names say both
    for method, color in (("ours", style.OURS), ("baseline", style.BASELINE)):
        for metric, marker in style.METRIC_MARKERS.items():
            rec.log(metric_path(method, metric), rr.SeriesPoints(colors=color, names=f"{method} {metric}",
                                                                 markers=marker, marker_sizes=6 if metric == "recall" else 4),
                    static=True)


# --- per frame -------------------------------------------------------------------------------------
def log_frame(rec: rr.RecordingStream, result: FrameResult, *, frame_time: int | None = None,
              class_names: Mapping[int, str] | None = None, log_inputs: bool = True,
              labels: str = style.LABELS_ERRORS, outcomes: Outcomes | None = None) -> float:
    """Log every stage of ``result`` at ``frame_time`` (default: the frame's dataset index).

    Args:
        rec: the recording.
        result: one pipeline run.
        class_names: category id -> name for labels; default the detector's/dataset's 13 classes.
        log_inputs: log the camera's colour, depth and ground truth. The live app passes False when it
            re-logs the same frame with new parameters: those inputs have not changed.
        labels: ``errors`` (misses and false positives, the default), ``all`` or ``none``.
        outcomes: the judged result, when the caller already has it.

    Returns:
        the time this call took, in ms (also logged as ``/timings/logging``).
    """
    t0 = time.perf_counter()
    style.show_label(True, labels)  # a bad mode fails before anything is logged
    frame = result.frame
    names = style.class_names(class_names)
    outcomes = outcomes or judge(result)
    rec.set_time(FRAME_TIMELINE, sequence=frame.index if frame_time is None else frame_time)
    _clear_vanished(rec, "planes", len(result.planes.planes), plane_path)
    _clear_vanished(rec, "views", len(result.views),
                    _park_view(rec, view_canvas(frame.size, MAX_VIEW_SIDE), view_canvas(frame.size, MAX_CROP_SIDE)))

    images = _Images(rec)
    if log_inputs:
        _log_camera(rec, result, names, images)
    _log_views(rec, result, outcomes, names, labels, images)
    _log_tiles(rec, result, outcomes, names, labels, images)
    _log_cloud_and_planes(rec, result, labels)
    _log_detections(rec, result, outcomes, names, labels)
    _log_numbers(rec, result, outcomes)
    images.flush()

    ms = (time.perf_counter() - t0) * 1e3
    rec.log(timing_path("logging"), rr.Scalars(ms))
    return ms


def _clear_vanished(rec: rr.RecordingStream, kind: str, count: int,
                    clear: Callable[[int], str | None]) -> None:
    """Clear index k for every k >= ``count`` that any earlier frame of ``rec`` logged: ``clear(k)``
    returns the path to clear recursively, or None when it hid the entity itself."""
    counts = _LOGGED_COUNTS.setdefault(rec, {})
    for k in range(count, counts.get(kind, 0)):
        path = clear(k)
        if path is not None:
            rec.log(path, rr.Clear(recursive=True))
    counts[kind] = max(count, counts.get(kind, 0))


def logged_view_slots(rec: rr.RecordingStream) -> int:
    """The most view slots any frame logged to ``rec`` so far (the layout shows that many)."""
    return _LOGGED_COUNTS.get(rec, {}).get("views", 0)


def _park_view(rec: rr.RecordingStream, canvas: tuple[int, int], crop_canvas: tuple[int, int]):
    """A vanished virtual view keeps an invisible Pinhole and empty children: with its Pinhole
    cleared, the 3D view reports "2D visualizers require a pinhole ancestor" for the children."""

    def park(k: int) -> None:
        path = view_path(k)
        rec.log(f"{path}/image", rr.Pinhole(focal_length=float(canvas[0]), width=canvas[0], height=canvas[1],
                                            image_plane_distance=1e-4, color=(0, 0, 0, 0), line_width=0.0))
        rec.log(f"{path}/image/rectified", _black_jpeg(*canvas, JPEG_QUALITY))
        for child in VIEW_OUTLINES:
            rec.log(f"{path}/image/{child}", rr.LineStrips2D([]))
        _outlines(rec, f"{path}/image/detections", np.zeros((0, 5, 2)), style.DETECTION, [], [], 1.5)
        rec.log(f"{crop_path(k)}/image", _black_jpeg(*crop_canvas, JPEG_QUALITY))
        rec.log(f"{crop_path(k)}/border", rr.LineStrips2D([]))
        return None

    return park


def _jpeg(rgb: np.ndarray, quality: int) -> rr.EncodedImage:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return rr.EncodedImage(contents=buf.tobytes(), media_type=rr.MediaType.JPEG)


@functools.lru_cache(maxsize=8)
def _black_jpeg(width: int, height: int, quality: int) -> rr.EncodedImage:
    """A black image of a stream's size: rerun shows JPEG entities as a video stream, which
    ignores Clear (the last frame would stay) and warns when the size changes."""
    return _jpeg(np.zeros((height, width, 3), np.uint8), quality)


def _closed(quads: np.ndarray) -> np.ndarray:
    """(N, P, 2|3) polygons -> (N, P + 1, 2|3) closed strips."""
    quads = np.asarray(quads, np.float32)
    return np.concatenate([quads, quads[:, :1]], axis=1) if len(quads) else quads


def _box_strips(boxes: np.ndarray) -> np.ndarray:
    """(N, 4) ``x0, y0, x1, y1`` boxes -> (N, 5, 2) closed strips. Outlines are line strips, not
    Boxes2D: rerun wraps a box's label to the box's width, mid-word; a strip's label stays on one line."""
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    return _closed(np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], axis=1))


def label_path(path: str) -> str:
    """``{path}/labels``: Points2D carrying the labels of the outlines at ``path``."""
    return f"{path}/labels"


def _outlines(rec: rr.RecordingStream, path: str, strips: np.ndarray, colors, labels: list[str], shown: list[bool],
              radius: float, class_ids: np.ndarray | None = None, below: bool = False) -> None:
    """Outlines at ``path`` and, at :func:`label_path`, a label for each outline where ``shown`` (the
    style's label rule). A label hangs off a corner of its outline, above it (``below`` for misses),
    so a false positive and the miss it sits on are both readable; rerun wraps a box's label to the
    box's width, mid-word, and centres a strip's on it, over the sign."""
    # class ids for the selection panel; show_labels off, or rerun prints the class name over each outline
    rec.log(path, rr.LineStrips2D(strips, colors=colors, radii=radius, class_ids=class_ids, show_labels=False))
    keep = [i for i, show in enumerate(shown) if show]
    strips = np.asarray(strips, np.float32).reshape(len(shown), -1, 2) if len(shown) else np.zeros((0, 5, 2))
    corners = np.stack([strips[keep, :, 0].min(1), strips[keep, :, 1].max(1) if below else strips[keep, :, 1].min(1)],
                       axis=1) if keep else np.zeros((0, 2))
    point_colors = np.asarray(colors, np.uint8)
    if point_colors.ndim == 2:
        point_colors = point_colors[keep]
    rec.log(label_path(path), rr.Points2D(corners, radii=0.5, colors=point_colors if keep else None,
                                          labels=[labels[i] for i in keep] if keep else None, show_labels=bool(keep)))


def _log_camera(rec: rr.RecordingStream, result: FrameResult, names: Mapping[int, str], images: _Images) -> None:
    frame = result.frame
    w, h = frame.size
    rec.log(IMAGE, rr.Pinhole(image_from_camera=frame.K, width=w, height=h, image_plane_distance=0.4,
                              color=style.CAMERA))
    images.post(RGB, frame.rgb, JPEG_QUALITY)
    # Depth gets its own pinhole at the reduced resolution, so that it still back-projects exactly.
    s = DEPTH_STEP
    depth_mm = np.clip(np.rint(frame.depth[::s, ::s] * 1000.0), 0, 65535).astype(np.uint16)
    K_depth = np.diag([1.0 / s, 1.0 / s, 1.0]) @ frame.K
    rec.log(DEPTH_CAMERA, rr.Pinhole(image_from_camera=K_depth, width=depth_mm.shape[1], height=depth_mm.shape[0],
                                     image_plane_distance=0.4, color=style.CAMERA))
    # a fixed metric colour range (the cloud's depth limits): the same colour is the same distance in every frame
    cloud = result.params.cloud
    rec.log(DEPTH, rr.DepthImage(depth_mm, meter=1000.0, colormap="turbo", point_fill_ratio=0.5,
                                 depth_range=(cloud.depth_min * 1000.0, cloud.depth_max * 1000.0)))
    gt_names = [style.class_label(names, c) for c in frame.gt_classes]
    rec.log(GT, rr.Boxes2D(array=np.asarray(frame.gt_boxes, np.float32).reshape(-1, 4),
                           array_format=rr.Box2DFormat.XYXY, class_ids=np.asarray(frame.gt_classes, np.uint16),
                           labels=gt_names, show_labels=False, colors=style.GROUND_TRUTH, radii=0.5))


def _log_cloud_and_planes(rec: rr.RecordingStream, result: FrameResult, labels: str) -> None:
    cloud, planeset = result.cloud, result.planes
    n = len(cloud)
    step = max(1, math.ceil(n / max(1, MAX_CLOUD_POINTS)))
    shown = np.zeros(n, bool)
    shown[::step] = True
    point_labels = np.asarray(planeset.labels)
    free = shown & (point_labels < 0)
    rec.log(CLOUD, rr.Points3D(cloud.points[free], colors=style.UNASSIGNED, radii=0.004))
    rows = ["# Planes", "", "| plane | normal n | d (m) | inliers | status |", "|---|---|---|---|---|"]
    for k, plane in enumerate(planeset.planes):
        color = style.cloud_plane_color(plane, k)
        status = f"rejected: {plane.rejected}" if plane.rejected else "accepted"
        nx, ny, nz = (float(v) for v in plane.normal)
        text = f"plane {k}" + (f" ({plane.rejected})" if plane.rejected else "")
        rows.append(f"| {k} | ({nx:+.3f}, {ny:+.3f}, {nz:+.3f}) | {plane.offset:+.3f} | {len(plane.inliers)} | {status} |")
        path = plane_path(k)
        members = np.asarray(plane.inliers, np.int64)
        members = members[shown[members]]
        rec.log(f"{path}/inliers", rr.Points3D(cloud.points[members], colors=color,
                                               radii=0.004 if plane.rejected else 0.006))
        polygon = _closed(np.asarray(plane.polygon, np.float32).reshape(1, -1, 3)) if len(plane.polygon) else []
        rec.log(f"{path}/polygon", rr.LineStrips3D(polygon, colors=color, radii=0.006))
        # the colour links a plane to its view; its name is there on demand
        rec.log(f"{path}/normal", rr.Arrows3D(origins=[plane.centroid], vectors=[np.asarray(plane.normal) * -0.25],
                                              colors=color, radii=0.008, labels=text,
                                              show_labels=labels == style.LABELS_ALL))
    if not planeset.planes:
        rows.append(f"| - | | | | {planeset.reason or 'no plane'} |")
    rec.log(PLANE_TABLE, rr.TextDocument("\n".join(rows) + "\n", media_type=rr.MediaType.MARKDOWN))


def _rect_strips(origins: np.ndarray, sizes: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Axis-aligned rectangles (origin, size) mapped by the affine A -> (N, 5, 2) closed strips."""
    o, sz = np.asarray(origins, np.float64).reshape(-1, 2), np.asarray(sizes, np.float64).reshape(-1, 2)
    corners = np.stack([o, o + [1, 0] * sz, o + sz, o + [0, 1] * sz], axis=1)  # TL, TR, BR, BL
    mapped = corners * A[0, 0] + A[:2, 2]
    return _closed(mapped)


def _tile_detections(result: FrameResult, tiles, offsets, names: Mapping[int, str], scale: float = 1.0
                     ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The detections of ``tiles``, each scaled by ``scale`` and shifted by its (2,) offset -> (D, 4)
    boxes, (D,) class ids, labels."""
    boxes, classes, labels = [np.zeros((0, 4))], [np.zeros(0, np.uint16)], []
    for t, offset in zip(tiles, offsets):
        d = result.tile_detections[t.id] if result.tile_detections is not None else None
        if d is not None and len(d):
            boxes.append(np.asarray(d.boxes, np.float64) * scale + np.tile(offset, 2))
            classes.append(np.asarray(d.classes, np.uint16))
            labels += [style.detection_label(names, c, s) for c, s in zip(d.classes, d.scores)]
    return np.concatenate(boxes), np.concatenate(classes), labels


def _log_views(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, names: Mapping[int, str],
               labels: str, images: _Images) -> None:
    frame = result.frame
    cw, ch = view_canvas(frame.size, MAX_VIEW_SIDE)
    crop_canvas = view_canvas(frame.size, MAX_CROP_SIDE)
    show_all = labels == style.LABELS_ALL
    logged = _LOGGED_VIEWS.get(rec)
    unchanged = logged is not None and logged[0] is result.views and logged[1] == outcomes.view_order
    _LOGGED_VIEWS[rec] = (result.views, outcomes.view_order)
    for slot, j in enumerate(outcomes.view_order):
        view = result.views[j]
        color = style.view_color(result, j)
        path = view_path(slot)
        A, (w, h) = view_image_transform(view.box, (cw, ch))
        if not unchanged:
            rec.log(path, rr.Transform3D(translation=view.center, mat3x3=view.R))
            # A fixed canvas: rerun shows JPEG entities as a video stream, which warns when the size changes.
            rec.log(f"{path}/image", rr.Pinhole(image_from_camera=A @ view.K, width=cw, height=ch,
                                                image_plane_distance=VIEW_FRUSTUM_DEPTH, color=color))
            canvas = np.zeros((ch, cw, 3), np.uint8)
            canvas[:h, :w] = rectify(frame.rgb, view.H, A, (w, h))
            images.post(f"{path}/image/rectified", canvas, JPEG_QUALITY)
            rec.log(f"{path}/image/border", rr.LineStrips2D(_box_strips([[0, 0, w, h]]), colors=color, radii=3.0))
        tiles = [t for t in result.tiles.tiles if t.view == j]
        strips = _rect_strips(np.array([t.origin for t in tiles]), np.array([t.size for t in tiles]), A)
        rec.log(f"{path}/image/tiles", rr.LineStrips2D(strips, colors=color, radii=1.0,
                                                       labels=[f"t{t.id}" for t in tiles] if show_all else None,
                                                       show_labels=show_all))
        # dense mode: the rectangles the detector really ran on (empty on tiles)
        regions = [r for r in result.regions.tiles if r.view == j] if result.regions is not None else []
        rec.log(f"{path}/image/regions", rr.LineStrips2D(
            _rect_strips(np.array([r.origin for r in regions]), np.array([r.size for r in regions]), A),
            colors=style.REGION, radii=2.0, labels=[f"region {r.id}" for r in regions] if show_all else None,
            show_labels=show_all))
        # tile px -> virtual px is a shift by the tile's origin, then A to the canvas
        boxes, classes, texts = _tile_detections(result, tiles, [np.asarray(t.origin, np.float64) for t in tiles], names)
        _outlines(rec, f"{path}/image/detections", _box_strips(boxes * A[0, 0] + np.tile(A[:2, 2], 2)),
                  style.DETECTION, texts, [show_all] * len(texts), 1.5, classes)
        if not unchanged:  # the raw image's region of the same plane, beside its rectified view
            x0, y0, x1, y1 = (int(round(v)) for v in plane_region(result, j))
            x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
            _, (wc, hc) = view_image_transform(np.array([x0, y0, x1, y1]), crop_canvas, upscale=True)
            crop = np.zeros((crop_canvas[1], crop_canvas[0], 3), np.uint8)
            ox, oy = (crop_canvas[0] - wc) // 2, (crop_canvas[1] - hc) // 2  # centred on its canvas
            crop[oy:oy + hc, ox:ox + wc] = cv2.resize(frame.rgb[y0:y1, x0:x1], (wc, hc),
                                                      interpolation=cv2.INTER_AREA if wc < x1 - x0 else cv2.INTER_LINEAR)
            images.post(f"{crop_path(slot)}/image", crop, JPEG_QUALITY)
            rec.log(f"{crop_path(slot)}/border", rr.LineStrips2D(_box_strips([[ox, oy, ox + wc, oy + hc]]), colors=color,
                                                                 radii=3.0))


def mosaic_layout(count: int, cell: tuple[int, int]) -> tuple[int, np.ndarray]:
    """Columns and (count, 2) top-left offsets of ``count`` cells of size (w, h) in a near-square grid."""
    cols = max(1, math.ceil(math.sqrt(count)))
    i = np.arange(count)
    return cols, np.stack([(i % cols) * cell[0], (i // cols) * cell[1]], axis=1)


def mosaic_tiles(result: FrameResult, outcomes: Outcomes, limit: int) -> list:
    """The tiles the mosaic shows: those of the most meaningful views first, at most ``limit``."""
    rank = {j: r for r, j in enumerate(outcomes.view_order)}
    return sorted(result.tiles.tiles, key=lambda t: (rank.get(t.view, len(rank)), t.id))[:limit]


def _log_tiles(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, names: Mapping[int, str],
               labels: str, jpegs: _Images) -> None:
    all_tiles = result.tiles.tiles
    show_all = labels == style.LABELS_ALL
    footprints = np.array([t.footprint for t in all_tiles], np.float32).reshape(-1, 4, 2)
    rec.log(TILE_FOOTPRINTS, rr.LineStrips2D(_closed(footprints), radii=0.75, colors=style.tile_colors(result),
                                             labels=[f"t{t.id}" for t in all_tiles] if show_all else None,
                                             show_labels=show_all))
    skipped = result.tiles.skipped
    rec.log(TILE_SKIPPED, rr.LineStrips2D(
        _closed(np.array([t.footprint for t in skipped], np.float32).reshape(-1, 4, 2)), radii=0.5,
        colors=[style.SKIPPED[t.reason] for t in skipped], show_labels=False,
        labels=[f"skipped: {t.reason} ({t.value:.1f})" for t in skipped]))
    images = result.tile_images
    have_images = images is not None and len(images) > 0
    th, tw = images.shape[1:3] if have_images else (result.params.tiles.tile_size,) * 2
    tw, th = max(1, round(tw * MOSAIC_SCALE)), max(1, round(th * MOSAIC_SCALE))  # mosaic cell
    # The mosaic's size depends on the parameters only, not on this frame's tile count: rerun
    # shows JPEG entities as a video stream, which warns when the size changes and ignores Clear.
    cells = max(1, min(result.params.tiles.max_tiles, MAX_MOSAIC_TILES))
    cols, offsets = mosaic_layout(cells, (tw, th))
    mosaic_size = (cols * tw, math.ceil(cells / cols) * th)
    if not have_images or not len(all_tiles):
        rec.log(TILE_MOSAIC, _black_jpeg(*mosaic_size, JPEG_QUALITY))
        rec.log(TILE_GRID, rr.LineStrips2D([]))
        _outlines(rec, TILE_DETECTIONS, np.zeros((0, 5, 2)), style.DETECTION, [], [], 2.0)
        return
    tiles = mosaic_tiles(result, outcomes, cells)
    offsets = offsets[:len(tiles)]
    mosaic = np.zeros((mosaic_size[1], mosaic_size[0], 3), np.uint8)
    for t, (x, y) in zip(tiles, offsets):
        img = images[t.id]
        mosaic[y:y + th, x:x + tw] = img if img.shape[:2] == (th, tw) else cv2.resize(img, (tw, th),
                                                                                      interpolation=cv2.INTER_AREA)
    jpegs.post(TILE_MOSAIC, mosaic, JPEG_QUALITY)
    rec.log(TILE_GRID, rr.LineStrips2D(
        _rect_strips(offsets, np.tile([tw, th], (len(tiles), 1)), np.eye(3)), radii=2.0,
        colors=style.tile_colors(result, tiles), show_labels=show_all,
        labels=[f"t{t.id} ({t.valid_fraction:.0%} seen)" for t in tiles] if show_all else None))
    boxes, classes, texts = _tile_detections(result, tiles, offsets, names, scale=MOSAIC_SCALE)
    _outlines(rec, TILE_DETECTIONS, _box_strips(boxes), style.DETECTION, texts, [show_all] * len(texts), 2.0, classes)


def _log_judged(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, judged: Judged,
                names: Mapping[int, str], labels: str, path: str, missed_path: str,
                quads: bool, causes: Mapping[int, str] | None) -> None:
    """One method's outlines (green hit / red FP, white without ground truth) and its misses (yellow)."""
    frame = result.frame
    d = judged.detections
    if outcomes.has_gt:
        colors = np.where(judged.match.tp[:, None], style.HIT, style.FALSE_POSITIVE).astype(np.uint8).reshape(-1, 3)
        errors = [not tp for tp in judged.match.tp]
    else:
        colors, errors = style.DETECTION, [False] * len(d)
    texts = [judged.label(i, names) for i in range(len(d))]
    strips = _closed(d.quads) if quads else _box_strips(d.boxes)
    _outlines(rec, path, strips, colors, texts, [style.show_label(e, labels) for e in errors], 2.0,
              np.asarray(d.classes, np.uint16))
    missed = np.flatnonzero(judged.missed) if outcomes.has_gt else np.zeros(0, np.int64)
    # a miss is labelled where its cause is known: yellow alone already says "missed"
    missed_texts = [style.missed_label(names, int(frame.gt_classes[k]), causes.get(int(k))) if causes is not None else ""
                    for k in missed]
    shown = [causes is not None and style.show_label(True, labels) for _ in missed]
    _outlines(rec, missed_path, _box_strips(np.asarray(frame.gt_boxes).reshape(-1, 4)[missed]), style.MISSED,
              missed_texts, shown, 2.0, below=True)


def _log_detections(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, names: Mapping[int, str],
                    labels: str) -> None:
    _log_judged(rec, result, outcomes, outcomes.ours, names, labels, DETECTIONS, MISSED, True, outcomes.causes)
    _log_judged(rec, result, outcomes, outcomes.baseline, names, labels, BASELINE, BASELINE_MISSED, False, None)
    for method, judged in (("ours", outcomes.ours), ("baseline", outcomes.baseline)):
        if not judged.ran or not outcomes.has_gt:
            continue
        if judged.match.precision is not None:
            rec.log(metric_path(method, "precision"), rr.Scalars(judged.match.precision))
        if judged.match.recall is not None:
            rec.log(metric_path(method, "recall"), rr.Scalars(judged.match.recall))
    text = f"**{caption(result, outcomes)}**"
    if outcomes.ours.ran and outcomes.has_gt:
        text += f"  \nours: {counts_line(outcomes)}"
    rec.log(CAPTION, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))


def _log_numbers(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes) -> None:
    for stage in (s.name for s in STAGES):
        if stage in result.timings_ms:
            rec.log(timing_path(stage), rr.Scalars(result.timings_ms[stage]))
    rec.log(timing_path("total"), rr.Scalars(sum(result.timings_ms.values())))
    rec.log(f"{METRICS}/tiles", rr.Scalars(len(result.tiles)))
    rec.log(f"{METRICS}/planes", rr.Scalars(len(result.planes.accepted)))
    rec.log(LOG, rr.TextLog(frame_log_line(result, outcomes), level=rr.TextLogLevel.INFO))
    if _LOGGED_PARAMS.get(rec) != result.params:  # a document that has not changed is not logged again
        rec.log(PARAMS, rr.TextDocument(_params_markdown(result.params), media_type=rr.MediaType.MARKDOWN))
        _LOGGED_PARAMS[rec] = result.params


def frame_log_line(result: FrameResult, outcomes: Outcomes) -> str:
    """One short line per frame, most telling first (the log view shows the frame beside it):
    ``"11 hits · 0 FP · 2 missed · 2 planes · 24 tiles of 31"``.

    Routine events (a tile cap, a frame without a plane) are INFO: they are what the viewer shows."""
    planes = len(result.planes.accepted)
    parts = [counts_line(outcomes)] if outcomes.ours.ran else []
    parts.append(f"{planes} plane{'s' if planes != 1 else ''}" if planes
                 else f"no plane ({result.planes.reason or 'none found'})")
    parts.append(f"{len(result.tiles)} tiles of {result.tiles.requested}" if result.tiles.capped
                 else f"{len(result.tiles)} tiles")
    return " · ".join(parts)


@functools.lru_cache(maxsize=16)
def _params_markdown(params: Params) -> str:
    return params.markdown()  # ~25 ms (it walks every declaration per key); params repeat frame after frame
