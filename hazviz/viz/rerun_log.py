"""Map a :class:`~hazviz.pipeline.FrameResult` onto rerun entities, one batch per entity.

The world frame is the camera frame (OpenCV: x right, y down, z forward); the camera is static.
Entity paths live in the constants below and nowhere else. :func:`log_static` writes what never
changes (coordinates, class colours, series styles, the method description); :func:`log_frame`
writes one frame on the ``frame`` timeline. Entities whose number varies from frame to frame
(planes, virtual views, tiles, detections) are cleared before each frame is written, so a frame
re-logged with other parameters (the live app) never shows stale planes.
"""

from __future__ import annotations

import colorsys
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

from hazviz.detect import Detections
from hazviz.params import Params
from hazviz.params import STAGES
from hazviz.pipeline import FrameResult
from hazviz.detect.boxes import match_to_ground_truth

FRAME_TIMELINE = "frame"        # the dataset frame index
REVISION_TIMELINE = "revision"  # the live app: parameter sets requested so far (before/after a change)

# --- entity paths -----------------------------------------------------------------------------
WORLD = "/world"
IMAGE = "/world/camera/image"                 # Pinhole(K): 2D views of the original image start here
RGB = f"{IMAGE}/rgb"
GT = f"{IMAGE}/gt"
DETECTIONS = f"{IMAGE}/detections"            # merged, back-projected: boxes + quads below
DETECTION_BOXES = f"{DETECTIONS}/boxes"
DETECTION_QUADS = f"{DETECTIONS}/quads"
MISSED = f"{IMAGE}/missed"                    # ground truth no detection matched (FN)
BASELINE = f"{IMAGE}/baseline"
TILE_FOOTPRINTS = f"{IMAGE}/tile_footprints"
DEPTH_CAMERA = "/world/camera/depth"          # Pinhole at the depth's (reduced) resolution
DEPTH = f"{DEPTH_CAMERA}/image"
CLOUD = "/world/cloud"                        # points of no plane; plane points live under PLANES
PLANES = "/world/planes"
VIRTUAL = "/world/virtual"
TILES = "/tiles"                              # every tile image in one mosaic
TILE_MOSAIC = f"{TILES}/images"
TILE_GRID = f"{TILES}/grid"
TILE_DETECTIONS = f"{TILES}/detections"
TIMINGS = "/timings"
METRICS = "/metrics"
LOG = "/log"
PARAMS = "/params"
PLANE_TABLE = "/plane_table"
DESCRIPTION = "/description"

# Per recording: how many planes and views were ever logged, so that those beyond this frame's
# count get cleared. Everything else is re-logged every frame, as an empty batch when absent:
# clearing an entity and re-logging it at the same time makes rerun's transform tree drop a
# Pinhole ("does not form the root of a 2D subspace").
_LOGGED_COUNTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LOGGED_PARAMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # rec -> the Params last logged
_LOGGED_VIEWS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # rec -> the views tuple last logged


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


def view_path(k: int) -> str:
    """``/world/virtual/{k}``: Transform3D pose; ``image`` Pinhole with ``rectified``, ``tiles``, ``regions``, ``detections``."""
    return f"{VIRTUAL}/{k}"


VIEW_IMAGE_CHILDREN = ("rectified", "tiles", "detections")  # under view_path(k)/image


def timing_path(stage: str) -> str:
    return f"{TIMINGS}/{stage}"


# --- colours ------------------------------------------------------------------------------------
# Placard background colours of the 13 DOT classes, by dataset category name.
PLACARD_COLORS: dict[str, tuple[int, int, int]] = {
    "explosive": (255, 130, 0),                 # orange
    "flammable": (225, 30, 30),                 # red
    "non-flammable-gas": (0, 160, 80),          # green
    "inhalation-hazard": (245, 245, 245),       # white
    "flammable-solid": (255, 140, 140),         # red and white stripes
    "spontaneously-combustible": (190, 0, 70),  # white over red
    "dangerous-when-wet": (30, 100, 230),       # blue
    "oxidizer": (255, 225, 0),                  # yellow
    "organic-peroxide": (255, 170, 60),         # red over yellow
    "poison": (185, 185, 200),                  # white, skull
    "infectious-substance": (210, 180, 255),    # white, biohazard
    "radioactive": (250, 245, 150),             # yellow over white
    "corrosive": (110, 110, 130),               # white over black
}
TP_COLOR = (40, 230, 90)
FP_COLOR = (255, 40, 40)
FN_COLOR = (255, 230, 0)
BASELINE_COLOR = (0, 200, 255)
UNASSIGNED_COLOR = (140, 140, 140)
REJECTED_COLOR = (120, 30, 30)
CAMERA_COLOR = (200, 200, 200)
VIEW_COLOR = (255, 140, 0)
REGION_COLOR = (255, 255, 255)  # dense-mode detector regions on the rectified views
VIEW_FRUSTUM_DEPTH = 0.3  # m; the rectified image itself is shown in 2D only (its canvas is padded)

# --- display budget: what one frame costs the viewer -----------------------------------------------
DEPTH_STEP = 2              # log every n-th depth pixel (full-resolution 16-bit depth alone is ~1.4 MB)
MAX_CLOUD_POINTS = 25_000   # cloud points shown (evenly strided, display only)
MAX_VIEW_SIDE = 800         # long side of the fixed canvas of every rectified view; larger views are downscaled
MAX_MOSAIC_TILES = 64       # tiles in the mosaic (the footprints show all)
MOSAIC_SCALE = 0.5          # mosaic cells at half the tile size: its JPEG was most of a frame's logging time
JPEG_THREADS = 2            # images of one frame are JPEG-encoded in parallel (OpenCV releases the GIL); 0: inline
JPEG_QUALITY = 80           # colour, rectified and tile images


def _palette(i: int) -> tuple[int, int, int]:
    """Distinct bright colours for planes and views (golden-ratio hues)."""
    r, g, b = colorsys.hsv_to_rgb((0.13 + 0.618034 * i) % 1.0, 0.75, 1.0)
    return int(r * 255), int(g * 255), int(b * 255)


def class_color(name: str, cid: int) -> tuple[int, int, int]:
    return PLACARD_COLORS.get(name, _palette(cid))


def _names(categories: Mapping[int, str | tuple[str, str]]) -> dict[int, str]:
    return {int(c): (v if isinstance(v, str) else v[0]) for c, v in categories.items()}


# --- static ---------------------------------------------------------------------------------------
def description() -> str:
    """The method description shipped as ``hazviz/viz/description.md``."""
    return files("hazviz.viz").joinpath("description.md").read_text(encoding="utf-8")


def log_static(rec: rr.RecordingStream, categories: Mapping[int, str | tuple[str, str]], *,
               description_md: str | None = None) -> None:
    """Log what holds for the whole recording.

    Args:
        rec: the recording.
        categories: category id -> name (or ``(name, artwork)`` as in ``dataset.CATEGORIES``).
        description_md: markdown for the description document; default the shipped one.
    """
    rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
    names = _names(categories)
    rec.log("/", rr.AnnotationContext(
        [rr.ClassDescription(info=rr.AnnotationInfo(id=0, label="background", color=UNASSIGNED_COLOR))]
        + [rr.ClassDescription(info=rr.AnnotationInfo(id=cid, label=name, color=class_color(name, cid)))
           for cid, name in sorted(names.items())]), static=True)
    rec.log(DESCRIPTION, rr.TextDocument(description_md or description(), media_type=rr.MediaType.MARKDOWN),
            static=True)
    for i, stage in enumerate((*(s.name for s in STAGES), "total", "logging")):
        rec.log(timing_path(stage), rr.SeriesLines(colors=_palette(i), names=f"{stage} ms", widths=2), static=True)
    rec.log(f"{METRICS}/tiles", rr.SeriesLines(colors=(255, 255, 255), names="tiles", widths=2), static=True)
    rec.log(f"{METRICS}/planes", rr.SeriesLines(colors=(180, 180, 180), names="accepted planes", widths=1), static=True)
    # colour = metric, marker = method (filled circle: rectified tiles; cross: raw-image baseline)
    for name, color in (("precision", TP_COLOR), ("recall", FN_COLOR)):
        rec.log(f"{METRICS}/{name}", rr.SeriesPoints(colors=color, names=f"rectified {name}", markers="circle",
                                                     marker_sizes=5), static=True)
        rec.log(f"{METRICS}/baseline_{name}", rr.SeriesPoints(colors=color, names=f"baseline {name}",
                                                              markers="cross", marker_sizes=5), static=True)


# --- per frame -------------------------------------------------------------------------------------
def log_frame(rec: rr.RecordingStream, result: FrameResult, *, frame_time: int | None = None,
              class_names: Mapping[int, str] | None = None, log_inputs: bool = True) -> float:
    """Log every stage of ``result`` at ``frame_time`` (default: the frame's dataset index).

    Args:
        rec: the recording.
        result: one pipeline run.
        class_names: category id -> name for labels; default the detector's/dataset's 13 classes.
        log_inputs: log the camera's colour, depth and ground truth. The live app passes False when it
            re-logs the same frame with new parameters: those inputs have not changed.

    Returns:
        the time this call took, in ms (also logged as ``/timings/logging``).
    """
    t0 = time.perf_counter()
    frame = result.frame
    names = dict(class_names) if class_names is not None else _default_names()
    rec.set_time(FRAME_TIMELINE, sequence=frame.index if frame_time is None else frame_time)
    _clear_vanished(rec, "planes", len(result.planes.planes), plane_path)
    _clear_vanished(rec, "views", len(result.views),
                    _park_view(rec, view_canvas(frame.size, MAX_VIEW_SIDE), JPEG_QUALITY))

    images = _Images(rec)
    if log_inputs:
        _log_camera(rec, result, DEPTH_STEP, JPEG_QUALITY, names, images)
    _log_views(rec, result, MAX_VIEW_SIDE, JPEG_QUALITY, names, images)
    _log_tiles(rec, result, JPEG_QUALITY, names, MAX_MOSAIC_TILES, images)
    _log_cloud_and_planes(rec, result, MAX_CLOUD_POINTS)
    _log_detections(rec, result, names)
    _log_numbers(rec, result)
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


def _park_view(rec: rr.RecordingStream, canvas: tuple[int, int], jpeg_quality: int):
    """A vanished virtual view keeps an invisible Pinhole and empty children: with its Pinhole
    cleared, the 3D view reports "2D visualizers require a pinhole ancestor" for the children."""

    def park(k: int) -> None:
        path = view_path(k)
        rec.log(f"{path}/image", rr.Pinhole(focal_length=float(canvas[0]), width=canvas[0], height=canvas[1],
                                            image_plane_distance=1e-4, color=(0, 0, 0, 0), line_width=0.0))
        rec.log(f"{path}/image/rectified", _black_jpeg(*canvas, jpeg_quality))
        rec.log(f"{path}/image/tiles", rr.LineStrips2D([]))
        rec.log(f"{path}/image/regions", rr.LineStrips2D([]))
        rec.log(f"{path}/image/detections", _boxes(np.zeros((0, 4))))
        return None

    return park


def _default_names() -> dict[int, str]:
    from hazviz.data.dataset import CLASS_NAMES

    return dict(CLASS_NAMES)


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


def _det_labels(dets: Detections, names: Mapping[int, str], prefix: str = "") -> list[str]:
    return [f"{prefix}{names.get(int(c), str(int(c)))} {s:.2f}" for c, s in zip(dets.classes, dets.scores)]


def _boxes(boxes: np.ndarray, **kwargs) -> rr.Boxes2D:
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    return rr.Boxes2D(array=b, array_format=rr.Box2DFormat.XYXY, **kwargs)


def _closed(quads: np.ndarray) -> np.ndarray:
    """(N, P, 2|3) polygons -> (N, P + 1, 2|3) closed strips."""
    quads = np.asarray(quads, np.float32)
    return np.concatenate([quads, quads[:, :1]], axis=1) if len(quads) else quads


def _log_camera(rec: rr.RecordingStream, result: FrameResult, depth_step: int, jpeg_quality: int,
                names: Mapping[int, str], images: _Images) -> None:
    frame = result.frame
    w, h = frame.size
    rec.log(IMAGE, rr.Pinhole(image_from_camera=frame.K, width=w, height=h, image_plane_distance=0.4,
                              color=CAMERA_COLOR))
    images.post(RGB, frame.rgb, jpeg_quality)
    # Depth gets its own pinhole at the reduced resolution, so that it still back-projects exactly.
    s = max(1, int(depth_step))
    depth_mm = np.clip(np.rint(frame.depth[::s, ::s] * 1000.0), 0, 65535).astype(np.uint16)
    K_depth = np.diag([1.0 / s, 1.0 / s, 1.0]) @ frame.K
    rec.log(DEPTH_CAMERA, rr.Pinhole(image_from_camera=K_depth, width=depth_mm.shape[1], height=depth_mm.shape[0],
                                     image_plane_distance=0.4, color=CAMERA_COLOR))
    rec.log(DEPTH, rr.DepthImage(depth_mm, meter=1000.0, colormap="turbo", point_fill_ratio=0.5))
    gt_names = [names.get(int(c), str(int(c))) for c in frame.gt_classes]
    rec.log(GT, _boxes(frame.gt_boxes, class_ids=np.asarray(frame.gt_classes, np.uint16), labels=gt_names,
                       show_labels=False, radii=1.0))


def _log_cloud_and_planes(rec: rr.RecordingStream, result: FrameResult, max_points: int) -> None:
    cloud, planeset = result.cloud, result.planes
    n = len(cloud)
    step = max(1, math.ceil(n / max(1, max_points)))
    shown = np.zeros(n, bool)
    shown[::step] = True
    labels = np.asarray(planeset.labels)
    free = shown & (labels < 0)
    rec.log(CLOUD, rr.Points3D(cloud.points[free], colors=UNASSIGNED_COLOR, radii=0.004))
    rows = ["# Planes", "", "| plane | normal n | d (m) | inliers | status |", "|---|---|---|---|---|"]
    for k, plane in enumerate(planeset.planes):
        color = REJECTED_COLOR if plane.rejected else _palette(k)
        status = f"rejected: {plane.rejected}" if plane.rejected else "accepted"
        nx, ny, nz = (float(v) for v in plane.normal)
        # short in 3D (labels overlap); n and d are in the plane table
        text = f"plane {k}: {len(plane.inliers)} pts" + (f", {status}" if plane.rejected else "")
        rows.append(f"| {k} | ({nx:+.3f}, {ny:+.3f}, {nz:+.3f}) | {plane.offset:+.3f} | {len(plane.inliers)} | {status} |")
        path = plane_path(k)
        members = np.asarray(plane.inliers, np.int64)
        members = members[shown[members]]
        rec.log(f"{path}/inliers", rr.Points3D(cloud.points[members], colors=color,
                                               radii=0.004 if plane.rejected else 0.006))
        polygon = _closed(np.asarray(plane.polygon, np.float32).reshape(1, -1, 3)) if len(plane.polygon) else []
        rec.log(f"{path}/polygon", rr.LineStrips3D(polygon, colors=color, radii=0.006))
        rec.log(f"{path}/normal", rr.Arrows3D(origins=[plane.centroid], vectors=[np.asarray(plane.normal) * -0.25],
                                              colors=color, radii=0.008, labels=text,
                                              show_labels=plane.rejected is None))
    if not planeset.planes:
        rows.append(f"| - | | | | {planeset.reason or 'no plane'} |")
    rec.log(PLANE_TABLE, rr.TextDocument("\n".join(rows) + "\n", media_type=rr.MediaType.MARKDOWN))


def view_canvas(image_size: tuple[int, int], max_side: int) -> tuple[int, int]:
    """(width, height) of the fixed canvas every rectified view is drawn on: the original image's
    aspect with its long side ``max_side``."""
    w, h = image_size
    s = max_side / max(w, h)
    return max(1, int(round(w * s))), max(1, int(round(h * s)))


def view_image_transform(view_box: np.ndarray, canvas: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """The affine (3, 3) virtual px -> canvas px (crop to the box, then downscale to fit the canvas),
    and the (width, height) the box covers on the canvas."""
    x0, y0, x1, y1 = (float(v) for v in view_box)
    w, h = max(1.0, x1 - x0), max(1.0, y1 - y0)
    s = min(1.0, canvas[0] / w, canvas[1] / h)
    A = np.array([[s, 0, -s * x0], [0, s, -s * y0], [0, 0, 1]], np.float64)
    return A, (min(canvas[0], max(1, int(round(w * s)))), min(canvas[1], max(1, int(round(h * s)))))


def _rect_strips(origins: np.ndarray, sizes: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Axis-aligned rectangles (origin, size) mapped by the affine A -> (N, 5, 2) closed strips."""
    o, sz = np.asarray(origins, np.float64).reshape(-1, 2), np.asarray(sizes, np.float64).reshape(-1, 2)
    corners = np.stack([o, o + [1, 0] * sz, o + sz, o + [0, 1] * sz], axis=1)  # TL, TR, BR, BL
    mapped = corners * A[0, 0] + A[:2, 2]
    return _closed(mapped)


def _log_views(rec: rr.RecordingStream, result: FrameResult, max_side: int, jpeg_quality: int,
               names: Mapping[int, str], images: _Images) -> None:
    frame = result.frame
    cw, ch = view_canvas(frame.size, max_side)
    # The pipeline's cache hands out the same views object while only tile, detector or merge
    # parameters move: their pose, pinhole and rectified image are on screen already.
    unchanged = _LOGGED_VIEWS.get(rec) is result.views
    _LOGGED_VIEWS[rec] = result.views
    for k, view in enumerate(result.views):
        path = view_path(k)
        A, (w, h) = view_image_transform(view.box, (cw, ch))
        if not unchanged:
            rec.log(path, rr.Transform3D(translation=view.center, mat3x3=view.R))
            # A fixed canvas: rerun shows JPEG entities as a video stream, which warns when the size changes.
            rec.log(f"{path}/image", rr.Pinhole(image_from_camera=A @ view.K, width=cw, height=ch,
                                                image_plane_distance=VIEW_FRUSTUM_DEPTH, color=VIEW_COLOR))
            canvas = np.zeros((ch, cw, 3), np.uint8)
            canvas[:h, :w] = cv2.warpPerspective(frame.rgb, A @ view.H, (w, h),
                                                 flags=cv2.INTER_AREA if A[0, 0] < 1 else cv2.INTER_LINEAR)
            images.post(f"{path}/image/rectified", canvas, jpeg_quality)
        tiles = [t for t in result.tiles.tiles if t.view == k]
        strips = _rect_strips(np.array([t.origin for t in tiles]), np.array([t.size for t in tiles]), A)
        rec.log(f"{path}/image/tiles", rr.LineStrips2D(strips, colors=_palette(k), radii=1.0,
                                                       labels=[f"t{t.id}" for t in tiles], show_labels=True))
        # dense mode: the rectangles the detector really ran on (empty on tiles)
        regions = [r for r in result.regions.tiles if r.view == k] if result.regions is not None else []
        rec.log(f"{path}/image/regions", rr.LineStrips2D(
            _rect_strips(np.array([r.origin for r in regions]), np.array([r.size for r in regions]), A),
            colors=REGION_COLOR, radii=2.0, labels=[f"region {r.id}" for r in regions], show_labels=False))
        # tile px -> virtual px is a shift by the tile's origin, then A to the canvas
        dets = _gather(result, tiles, [np.asarray(t.origin, np.float64) for t in tiles], names, label_tile=True)
        rec.log(f"{path}/image/detections", _boxes(dets[0] * A[0, 0] + np.tile(A[:2, 2], 2), class_ids=dets[1],
                                                   labels=dets[2], show_labels=False))


def mosaic_layout(count: int, cell: tuple[int, int]) -> tuple[int, np.ndarray]:
    """Columns and (count, 2) top-left offsets of ``count`` cells of size (w, h) in a near-square grid."""
    cols = max(1, math.ceil(math.sqrt(count)))
    i = np.arange(count)
    return cols, np.stack([(i % cols) * cell[0], (i // cols) * cell[1]], axis=1)


def _log_tiles(rec: rr.RecordingStream, result: FrameResult, jpeg_quality: int, names: Mapping[int, str],
               max_mosaic_tiles: int, jpegs: _Images) -> None:
    tiles = result.tiles.tiles
    footprints = np.array([t.footprint for t in tiles], np.float32).reshape(-1, 4, 2)
    rec.log(TILE_FOOTPRINTS, rr.LineStrips2D(_closed(footprints), radii=1.0,
                                             colors=[_palette(t.view) for t in tiles],
                                             labels=[f"t{t.id}" for t in tiles], show_labels=False))
    images = result.tile_images
    have_images = images is not None and len(images) > 0
    th, tw = images.shape[1:3] if have_images else (result.params.tiles.tile_size,) * 2
    tw, th = max(1, round(tw * MOSAIC_SCALE)), max(1, round(th * MOSAIC_SCALE))  # mosaic cell
    # The mosaic's size depends on the parameters only, not on this frame's tile count: rerun
    # shows JPEG entities as a video stream, which warns when the size changes and ignores Clear.
    cells = max(1, min(result.params.tiles.max_tiles, max_mosaic_tiles))
    cols, offsets = mosaic_layout(cells, (tw, th))
    mosaic_size = (cols * tw, math.ceil(cells / cols) * th)
    if not have_images or not len(tiles):
        rec.log(TILE_MOSAIC, _black_jpeg(*mosaic_size, jpeg_quality))
        rec.log(TILE_GRID, rr.LineStrips2D([]))
        rec.log(TILE_DETECTIONS, _boxes(np.zeros((0, 4))))
        return
    tiles, images = tiles[:cells], images[:cells]
    offsets = offsets[:len(tiles)]
    mosaic = np.zeros((mosaic_size[1], mosaic_size[0], 3), np.uint8)
    for img, (x, y) in zip(images, offsets):
        mosaic[y:y + th, x:x + tw] = img if img.shape[:2] == (th, tw) else cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
    jpegs.post(TILE_MOSAIC, mosaic, jpeg_quality)
    rec.log(TILE_GRID, rr.LineStrips2D(
        _rect_strips(offsets, np.tile([tw, th], (len(tiles), 1)), np.eye(3)), radii=1.0,
        colors=[_palette(t.view) for t in tiles], show_labels=True,
        labels=[f"t{t.id} view {t.view} ({t.valid_fraction:.0%} seen)" for t in tiles]))
    boxes, classes, labels = _gather(result, tiles, offsets, names, label_tile=False, scale=MOSAIC_SCALE)
    rec.log(TILE_DETECTIONS, _boxes(boxes, class_ids=classes, labels=labels, show_labels=True))


def _gather(result: FrameResult, tiles, offsets, names: Mapping[int, str],
            label_tile: bool, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The detections of ``tiles``, each scaled by ``scale`` and shifted by its (2,) offset -> (D, 4)
    boxes, (D,) class ids, labels."""
    boxes, classes, labels = [np.zeros((0, 4))], [np.zeros(0, np.uint16)], []
    for t, offset in zip(tiles, offsets):
        d = result.tile_detections[t.id] if result.tile_detections is not None else None
        if d is not None and len(d):
            boxes.append(np.asarray(d.boxes, np.float64) * scale + np.tile(offset, 2))
            classes.append(np.asarray(d.classes, np.uint16))
            labels += _det_labels(d, names, prefix=f"t{t.id} " if label_tile else "")
    return np.concatenate(boxes), np.concatenate(classes), labels


def _log_detections(rec: rr.RecordingStream, result: FrameResult, names: Mapping[int, str]) -> None:
    frame = result.frame
    has_gt = len(frame.gt_boxes) > 0 or frame.image_id is not None
    missed = np.zeros(len(frame.gt_boxes), bool)
    merged_labels: list[str] = []
    for dets, path, is_baseline in ((result.detections, DETECTION_BOXES, False), (result.baseline, BASELINE, True)):
        if dets is None:  # no detector (or no baseline): an empty layer
            rec.log(path, _boxes(np.zeros((0, 4))))
            continue
        match = match_to_ground_truth(dets.boxes, dets.scores, dets.classes, frame.gt_boxes, frame.gt_classes)
        labels = _det_labels(dets, names)
        if is_baseline:
            colors = BASELINE_COLOR
        elif has_gt:
            colors = np.where(match.tp[:, None], TP_COLOR, FP_COLOR).astype(np.uint8)
            labels = [f"{lab} {'TP' if tp else 'FP'}" for lab, tp in zip(labels, match.tp)]
            missed = ~match.gt_matched
        else:
            colors = None
        if not is_baseline:
            merged_labels = labels
        # rerun wraps a box's label to the box's width; the quads (below) show the merged labels unwrapped
        rec.log(path, _boxes(dets.boxes, class_ids=dets.classes.astype(np.uint16), colors=colors, labels=labels,
                             show_labels=is_baseline, radii=2.0 if not is_baseline else 1.0))
        prefix = "baseline_" if is_baseline else ""
        if match.precision is not None and has_gt:
            rec.log(f"{METRICS}/{prefix}precision", rr.Scalars(match.precision))
        if match.recall is not None:
            rec.log(f"{METRICS}/{prefix}recall", rr.Scalars(match.recall))
    quads = result.detections.quads if result.detections is not None else np.zeros((0, 4, 2))
    rec.log(DETECTION_QUADS, rr.LineStrips2D(_closed(quads), radii=1.0, labels=merged_labels, show_labels=True,
                                             class_ids=result.detections.classes.astype(np.uint16)
                                             if result.detections is not None else None))
    gt_names = [f"missed {names.get(int(c), str(int(c)))}" for c in frame.gt_classes[missed]]
    rec.log(MISSED, _boxes(frame.gt_boxes[missed], colors=FN_COLOR, labels=gt_names, show_labels=True, radii=2.0))


def _log_numbers(rec: rr.RecordingStream, result: FrameResult) -> None:
    for stage in (s.name for s in STAGES):
        if stage in result.timings_ms:
            rec.log(timing_path(stage), rr.Scalars(result.timings_ms[stage]))
    rec.log(timing_path("total"), rr.Scalars(sum(result.timings_ms.values())))
    rec.log(f"{METRICS}/tiles", rr.Scalars(len(result.tiles)))
    rec.log(f"{METRICS}/planes", rr.Scalars(len(result.planes.accepted)))
    warn = result.tiles.capped or not result.planes.accepted
    level = rr.TextLogLevel.WARN if warn else rr.TextLogLevel.INFO
    rec.log(LOG, rr.TextLog(f"frame {result.frame.index} ({result.frame.stem}): {result.summary()}", level=level))
    if _LOGGED_PARAMS.get(rec) != result.params:  # a document that has not changed is not logged again
        rec.log(PARAMS, rr.TextDocument(_params_markdown(result.params), media_type=rr.MediaType.MARKDOWN))
        _LOGGED_PARAMS[rec] = result.params


@functools.lru_cache(maxsize=16)
def _params_markdown(params: Params) -> str:
    return params.markdown()  # ~25 ms (it walks every declaration per key); params repeat frame after frame
