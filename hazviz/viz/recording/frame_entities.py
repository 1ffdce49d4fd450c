"""What one frame logs, entity family by entity family.

These writers hold no state: what depends on what the recording already holds (which planes and
view slots to clear, whether the views on screen changed, whether the parameters did) is decided
by :class:`~hazviz.viz.recording.frame_logger.FrameLogger`, which calls them.

Colours and labels follow :mod:`hazviz.viz.style`: green hit, red false positive, yellow missed,
one colour per plane for everything derived from it.
"""

from __future__ import annotations

import math
from typing import Mapping

import cv2
import numpy as np
import rerun as rr

from hazviz.params import STAGES
from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.canvas import plane_region, rectify, view_canvas, view_image_transform
from hazviz.viz.outcomes import Judged, Outcomes, caption, counts_line, meaningful_tiles
from hazviz.viz.recording.jpeg import JpegEncoder
from hazviz.viz.recording.outlines import box_strips, closed, log_no_outlines, log_outlines, rect_strips
from hazviz.viz.recording.paths import (BASELINE, BASELINE_MISSED, CAPTION, CLOUD, DEPTH, DEPTH_CAMERA, DETECTIONS,
                                        GT, IMAGE, LOG, MISSED, PLANE_COUNT, PLANE_TABLE, RGB, TILE_COUNT,
                                        TILE_DETECTIONS, TILE_FOOTPRINTS, TILE_GRID, TILE_MOSAIC, TILE_SKIPPED,
                                        VIEW_OUTLINES, crop_path, metric_path, plane_path, timing_path, view_path)

# --- display budget: what one frame costs the viewer -----------------------------------------------
DEPTH_STEP = 2              # log every n-th depth pixel (full-resolution 16-bit depth alone is ~1.4 MB)
MAX_CLOUD_POINTS = 25_000   # cloud points shown (evenly strided, display only)
MAX_VIEW_SIDE = 800         # long side of the fixed canvas of every rectified view; larger views are downscaled
MAX_CROP_SIDE = 400         # long side of the fixed canvas of every raw plane crop
MAX_MOSAIC_TILES = 64       # tiles in the mosaic (the footprints show all)
MOSAIC_SCALE = 0.5          # mosaic cells at half the tile size: its JPEG was most of a frame's logging time
VIEW_FRUSTUM_DEPTH = 0.3    # m; the rectified image itself is shown in 2D only (its canvas is padded)


def view_canvases(result: FrameResult) -> tuple[tuple[int, int], tuple[int, int]]:
    """(width, height) of the fixed canvases of the rectified views and of the raw plane crops."""
    return view_canvas(result.frame.size, MAX_VIEW_SIDE), view_canvas(result.frame.size, MAX_CROP_SIDE)


# --- the camera's inputs --------------------------------------------------------------------------
def log_camera(rec: rr.RecordingStream, result: FrameResult, names: Mapping[int, str], jpegs: JpegEncoder) -> None:
    """The colour image, the depth image at :data:`DEPTH_STEP`, both pinholes, and the ground truth."""
    frame = result.frame
    w, h = frame.size
    rec.log(IMAGE, rr.Pinhole(image_from_camera=frame.K, width=w, height=h, image_plane_distance=0.4,
                              color=style.CAMERA))
    jpegs.post(RGB, frame.rgb)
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


# --- cloud and planes -----------------------------------------------------------------------------
def log_cloud_and_planes(rec: rr.RecordingStream, result: FrameResult, labels: str) -> None:
    """The cloud's points of no plane, each plane's inliers, outline and normal, and the plane table
    with the budget's selection (each plane kept, or why not)."""
    cloud, planeset = result.cloud, result.planes
    n = len(cloud)
    step = max(1, math.ceil(n / max(1, MAX_CLOUD_POINTS)))
    shown = np.zeros(n, bool)
    shown[::step] = True
    free = shown & (np.asarray(planeset.labels) < 0)
    rec.log(CLOUD, rr.Points3D(cloud.points[free], colors=style.UNASSIGNED, radii=0.004))
    rows = ["# Planes", "", "| plane | normal n | d (m) | inliers | kept? |", "|---|---|---|---|---|"]
    rows += [_log_plane(rec, result, k, shown, labels) for k in range(len(planeset.planes))]
    if not planeset.planes:
        rows.append(f"| - | | | | {planeset.reason or 'no plane'} |")
    # under the table, the budget's selection: each candidate kept, or why not, and its expected yield
    text = "\n".join(rows) + "\n\n## Selection (grey: not kept)\n\n" + style.selection_markdown(planeset)
    rec.log(PLANE_TABLE, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))


def _log_plane(rec: rr.RecordingStream, result: FrameResult, k: int, shown: np.ndarray, labels: str) -> str:
    """Plane ``k``'s shown inliers, outline and normal; returns its row of the plane table."""
    plane, points = result.planes.planes[k], result.cloud.points
    color = style.cloud_plane_color(plane, k)
    status = style.plane_verdict(plane)
    nx, ny, nz = (float(v) for v in plane.normal)
    text = style.plane_label(plane, k)
    path = plane_path(k)
    members = np.asarray(plane.inliers, np.int64)
    members = members[shown[members]]
    rec.log(f"{path}/inliers", rr.Points3D(points[members], colors=color, radii=0.004 if plane.rejected else 0.006))
    polygon = closed(np.asarray(plane.polygon, np.float32).reshape(1, -1, 3)) if len(plane.polygon) else []
    rec.log(f"{path}/polygon", rr.LineStrips3D(polygon, colors=color, radii=0.006))
    # the colour links a plane to its view; its name and verdict ("plane 0 not kept: blank") are there on demand
    rec.log(f"{path}/normal", rr.Arrows3D(origins=[plane.centroid], vectors=[np.asarray(plane.normal) * -0.25],
                                          colors=color, radii=0.008, labels=text,
                                          show_labels=labels == style.LABELS_ALL))
    return f"| {k} | ({nx:+.3f}, {ny:+.3f}, {nz:+.3f}) | {plane.offset:+.3f} | {len(plane.inliers)} | {status} |"


# --- virtual views --------------------------------------------------------------------------------
def log_views(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, names: Mapping[int, str],
              labels: str, jpegs: JpegEncoder, images: bool) -> None:
    """Every view in its slot (:attr:`Outcomes.view_order`): its tiles, dense regions and tile
    detections, and with ``images`` also its pose, pinhole, rectified image and raw crop (False
    when the views on screen are the very ones of this result)."""
    canvas, crop_canvas = view_canvases(result)
    show_all = labels == style.LABELS_ALL
    for slot, j in enumerate(outcomes.view_order):
        A, size = view_image_transform(result.views[j].box, canvas)
        if images:
            _log_view_image(rec, result, j, slot, A, size, canvas, jpegs)
        path, color = view_path(slot), style.view_color(result, j)
        tiles = [t for t in result.tiles.tiles if t.view == j]
        strips = rect_strips(np.array([t.origin for t in tiles]), np.array([t.size for t in tiles]), A)
        rec.log(f"{path}/image/tiles", rr.LineStrips2D(strips, colors=color, radii=1.0,
                                                       labels=[f"t{t.id}" for t in tiles] if show_all else None,
                                                       show_labels=show_all))
        # dense mode: the rectangles the detector really ran on (empty on tiles)
        regions = [r for r in result.regions.tiles if r.view == j] if result.regions is not None else []
        rec.log(f"{path}/image/regions", rr.LineStrips2D(
            rect_strips(np.array([r.origin for r in regions]), np.array([r.size for r in regions]), A),
            colors=style.REGION, radii=2.0, labels=[f"region {r.id}" for r in regions] if show_all else None,
            show_labels=show_all))
        # tile px -> virtual px is a shift by the tile's origin, then A to the canvas
        boxes, classes, texts = _tile_detections(result, tiles, [np.asarray(t.origin, np.float64) for t in tiles], names)
        log_outlines(rec, f"{path}/image/detections", box_strips(boxes * A[0, 0] + np.tile(A[:2, 2], 2)),
                     style.DETECTION, texts, [show_all] * len(texts), 1.5, classes)
        if images:
            _log_crop(rec, result, j, slot, crop_canvas, jpegs)


def _log_view_image(rec: rr.RecordingStream, result: FrameResult, j: int, slot: int, A: np.ndarray,
                    size: tuple[int, int], canvas: tuple[int, int], jpegs: JpegEncoder) -> None:
    """View ``j``'s pose and pinhole in ``slot``, its rectified image on the fixed ``canvas`` and its border."""
    view, path, color = result.views[j], view_path(slot), style.view_color(result, j)
    (cw, ch), (w, h) = canvas, size
    rec.log(path, rr.Transform3D(translation=view.center, mat3x3=view.R))
    # A fixed canvas: rerun shows JPEG entities as a video stream, which warns when the size changes.
    rec.log(f"{path}/image", rr.Pinhole(image_from_camera=A @ view.K, width=cw, height=ch,
                                        image_plane_distance=VIEW_FRUSTUM_DEPTH, color=color))
    image = np.zeros((ch, cw, 3), np.uint8)
    image[:h, :w] = rectify(result.frame.rgb, view.H, A, (w, h))
    jpegs.post(f"{path}/image/rectified", image)
    rec.log(f"{path}/image/border", rr.LineStrips2D(box_strips([[0, 0, w, h]]), colors=color, radii=3.0))


def _log_crop(rec: rr.RecordingStream, result: FrameResult, j: int, slot: int, crop_canvas: tuple[int, int],
              jpegs: JpegEncoder) -> None:
    """The raw image's region of view ``j``'s plane, centred on its fixed canvas, beside its rectified view."""
    rgb = result.frame.rgb
    x0, y0, x1, y1 = (int(round(v)) for v in plane_region(result, j))
    x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
    _, (wc, hc) = view_image_transform(np.array([x0, y0, x1, y1]), crop_canvas, upscale=True)
    crop = np.zeros((crop_canvas[1], crop_canvas[0], 3), np.uint8)
    ox, oy = (crop_canvas[0] - wc) // 2, (crop_canvas[1] - hc) // 2
    crop[oy:oy + hc, ox:ox + wc] = cv2.resize(rgb[y0:y1, x0:x1], (wc, hc),
                                              interpolation=cv2.INTER_AREA if wc < x1 - x0 else cv2.INTER_LINEAR)
    jpegs.post(f"{crop_path(slot)}/image", crop)
    rec.log(f"{crop_path(slot)}/border", rr.LineStrips2D(box_strips([[ox, oy, ox + wc, oy + hc]]),
                                                         colors=style.view_color(result, j), radii=3.0))


def park_view(rec: rr.RecordingStream, slot: int, canvas: tuple[int, int], crop_canvas: tuple[int, int],
              jpegs: JpegEncoder) -> None:
    """Empty view slot ``slot``: an invisible Pinhole, black images of its canvases and empty outlines.
    With its Pinhole cleared, the 3D view reports "2D visualizers require a pinhole ancestor" for
    the children."""
    path = view_path(slot)
    rec.log(f"{path}/image", rr.Pinhole(focal_length=float(canvas[0]), width=canvas[0], height=canvas[1],
                                        image_plane_distance=1e-4, color=(0, 0, 0, 0), line_width=0.0))
    rec.log(f"{path}/image/rectified", jpegs.black(*canvas))
    for child in VIEW_OUTLINES:
        rec.log(f"{path}/image/{child}", rr.LineStrips2D([]))
    log_no_outlines(rec, f"{path}/image/detections", style.DETECTION, 1.5)
    rec.log(f"{crop_path(slot)}/image", jpegs.black(*crop_canvas))
    rec.log(f"{crop_path(slot)}/border", rr.LineStrips2D([]))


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


# --- tiles ----------------------------------------------------------------------------------------
def mosaic_layout(count: int, cell: tuple[int, int]) -> tuple[int, np.ndarray]:
    """Columns and (count, 2) top-left offsets of ``count`` cells of size (w, h) in a near-square grid."""
    cols = max(1, math.ceil(math.sqrt(count)))
    i = np.arange(count)
    return cols, np.stack([(i % cols) * cell[0], (i // cols) * cell[1]], axis=1)


def log_tiles(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, names: Mapping[int, str],
              labels: str, jpegs: JpegEncoder, mosaic_scale: float = MOSAIC_SCALE) -> None:
    """The tile footprints (run and skipped) on the image, and the mosaic of the tiles the detector
    saw, cells at ``mosaic_scale`` of the tile size, with their grid and detections."""
    show_all = labels == style.LABELS_ALL
    _log_footprints(rec, result, show_all)
    images = result.tile_images
    have_images = images is not None and len(images) > 0
    th, tw = images.shape[1:3] if have_images else (result.params.tiles.tile_size,) * 2
    tw, th = max(1, round(tw * mosaic_scale)), max(1, round(th * mosaic_scale))  # mosaic cell
    # The mosaic's size depends on the parameters only, not on this frame's tile count: rerun
    # shows JPEG entities as a video stream, which warns when the size changes and ignores Clear.
    cells = max(1, min(result.params.tiles.max_tiles, MAX_MOSAIC_TILES))
    cols, offsets = mosaic_layout(cells, (tw, th))
    mosaic_size = (cols * tw, math.ceil(cells / cols) * th)
    if not have_images or not len(result.tiles.tiles):
        rec.log(TILE_MOSAIC, jpegs.black(*mosaic_size))
        rec.log(TILE_GRID, rr.LineStrips2D([]))
        log_no_outlines(rec, TILE_DETECTIONS, style.DETECTION, 2.0)
        return
    tiles = meaningful_tiles(result, outcomes, cells)
    offsets = offsets[:len(tiles)]
    mosaic = np.zeros((mosaic_size[1], mosaic_size[0], 3), np.uint8)
    for t, (x, y) in zip(tiles, offsets):
        img = images[t.id]
        mosaic[y:y + th, x:x + tw] = img if img.shape[:2] == (th, tw) else cv2.resize(img, (tw, th),
                                                                                      interpolation=cv2.INTER_AREA)
    jpegs.post(TILE_MOSAIC, mosaic)
    rec.log(TILE_GRID, rr.LineStrips2D(
        rect_strips(offsets, np.tile([tw, th], (len(tiles), 1)), np.eye(3)), radii=2.0,
        colors=style.tile_colors(result, tiles), show_labels=show_all,
        labels=[f"t{t.id} ({t.valid_fraction:.0%} seen)" for t in tiles] if show_all else None))
    boxes, classes, texts = _tile_detections(result, tiles, offsets, names, scale=mosaic_scale)
    log_outlines(rec, TILE_DETECTIONS, box_strips(boxes), style.DETECTION, texts, [show_all] * len(texts), 2.0,
                 classes)


def _log_footprints(rec: rr.RecordingStream, result: FrameResult, show_all: bool) -> None:
    tiles, skipped = result.tiles.tiles, result.tiles.skipped
    footprints = np.array([t.footprint for t in tiles], np.float32).reshape(-1, 4, 2)
    rec.log(TILE_FOOTPRINTS, rr.LineStrips2D(closed(footprints), radii=0.75, colors=style.tile_colors(result),
                                             labels=[f"t{t.id}" for t in tiles] if show_all else None,
                                             show_labels=show_all))
    rec.log(TILE_SKIPPED, rr.LineStrips2D(
        closed(np.array([t.footprint for t in skipped], np.float32).reshape(-1, 4, 2)), radii=0.5,
        colors=[style.SKIPPED[t.reason] for t in skipped], show_labels=False,
        labels=[f"skipped: {t.reason} ({t.value:.1f})" for t in skipped]))


# --- detections and numbers -----------------------------------------------------------------------
def log_detections(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, names: Mapping[int, str],
                   labels: str) -> None:
    """Both methods' outlines and misses, their per-frame precision/recall, and the frame's caption."""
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
    strips = closed(d.quads) if quads else box_strips(d.boxes)
    log_outlines(rec, path, strips, colors, texts, [style.show_label(e, labels) for e in errors], 2.0,
                 np.asarray(d.classes, np.uint16))
    missed = np.flatnonzero(judged.missed) if outcomes.has_gt else np.zeros(0, np.int64)
    # a miss is labelled where its cause is known: yellow alone already says "missed"
    missed_texts = [style.missed_label(names, int(frame.gt_classes[k]), causes.get(int(k))) if causes is not None else ""
                    for k in missed]
    shown = [causes is not None and style.show_label(True, labels) for _ in missed]
    log_outlines(rec, missed_path, box_strips(np.asarray(frame.gt_boxes).reshape(-1, 4)[missed]), style.MISSED,
                 missed_texts, shown, 2.0, below=True)


def log_numbers(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes) -> None:
    """The stage times, the tile and plane counts, and the frame's line in the text log."""
    for stage in (s.name for s in STAGES):
        if stage in result.timings_ms:
            rec.log(timing_path(stage), rr.Scalars(result.timings_ms[stage]))
    rec.log(timing_path("total"), rr.Scalars(sum(result.timings_ms.values())))
    rec.log(TILE_COUNT, rr.Scalars(len(result.tiles)))
    rec.log(PLANE_COUNT, rr.Scalars(len(result.planes.accepted)))
    rec.log(LOG, rr.TextLog(frame_log_line(result, outcomes), level=rr.TextLogLevel.INFO))


def frame_log_line(result: FrameResult, outcomes: Outcomes) -> str:
    """One short line per frame, most telling first (the log view shows the frame beside it):
    ``"11 hits · 0 FP · 2 missed · 2 planes · 3 not kept (blank, over budget) · 24 tiles of 31"``.

    Routine events (a tile cap, a frame without a plane) are INFO: they are what the viewer shows."""
    planes = len(result.planes.accepted)
    parts = [counts_line(outcomes)] if outcomes.ours.ran else []
    parts.append(f"{planes} plane{'s' if planes != 1 else ''}" if planes
                 else f"no plane ({result.planes.reason or 'none found'})")
    not_kept = [style.not_kept_reason(p.rejected) for p in result.planes.planes if p.rejected]
    if not_kept:
        parts.append(f"{len(not_kept)} not kept ({', '.join(dict.fromkeys(not_kept))})")
    parts.append(f"{len(result.tiles)} tiles of {result.tiles.requested}" if result.tiles.capped
                 else f"{len(result.tiles)} tiles")
    return " · ".join(parts)
