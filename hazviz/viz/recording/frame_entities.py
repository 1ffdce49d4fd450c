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
from hazviz.viz.canvas import pair_region, pair_safe_region, plane_region, rectify, view_canvas, view_image_transform
from hazviz.viz.canvas_draw import draw_badge, draw_judged, false_positive_outlines, label_px
from hazviz.viz.outcomes import (MISSED as MISSED_LABEL, Judged, Outcomes, badge_text, caption, counts_line,
                                 detection_outlines, meaningful_tiles)
from hazviz.viz.recording.image_marks import (DRAW_ORDER, LABEL_FRACTION, OUTLINE_RADIUS, empty_slot_jpeg,
                                             log_overlay, png)
from hazviz.viz.recording.jpeg import JpegEncoder
from hazviz.viz.recording.repeats import Repeats
from hazviz.viz.recording.outlines import box_strips, closed, log_no_outlines, log_outlines, rect_strips
from hazviz.viz.recording.paths import (BASELINE, BASELINE_MISSED, CAPTION, CLOUD, DEPTH, DEPTH_CAMERA,
                                        DEPTH_INVALID, DETECTIONS, GT, IMAGE, LOG, MISSED, PLANE_COUNT,
                                        PLANE_TABLE, RGB, SCENE_LABELS, TILE_COUNT, TILE_DETECTIONS,
                                        TILE_FOOTPRINTS, TILE_GRID, TILE_MOSAIC, TILE_SKIPPED, VIEW_OUTLINES,
                                        crop_path, false_positive_path, label_path, metric_path, overlay_path,
                                        plane_path, timing_path, view_path)

# --- display budget: what one frame costs the viewer -----------------------------------------------
DEPTH_STEP = 2              # log every n-th depth pixel (full-resolution 16-bit depth alone is ~1.4 MB)
MAX_CLOUD_POINTS = 25_000   # cloud points shown (evenly strided, display only)
MAX_VIEW_SIDE = 640         # long side of the fixed canvas of every rectified view: the widest panel showing one
                            # (the talk layout at 1280 px); larger views are downscaled
MAX_CROP_SIDE = 400         # long side of the fixed canvas of every raw plane crop
MAX_MOSAIC_TILES = 64       # tiles in the mosaic (the footprints show all)
MOSAIC_SCALE = 0.5          # mosaic cells at half the tile size: its JPEG was most of a frame's logging time
VIEW_FRUSTUM_DEPTH = 0.3    # m; the rectified image itself is shown in 2D only (its canvas is padded)



def view_canvases(result: FrameResult) -> tuple[tuple[int, int], tuple[int, int]]:
    """(width, height) of the fixed canvases of the rectified views and of the raw plane crops."""
    return view_canvas(result.frame.size, MAX_VIEW_SIDE), view_canvas(result.frame.size, MAX_CROP_SIDE)


# --- the camera's inputs --------------------------------------------------------------------------
def log_camera(rec: rr.RecordingStream, result: FrameResult, names: Mapping[int, str], jpegs: JpegEncoder,
               repeats: Repeats | None = None) -> None:
    """The colour image, the depth image at :data:`DEPTH_STEP`, both pinholes, and the ground truth;
    the pinholes and the no-depth mask only where they differ from what ``repeats`` holds."""
    frame = result.frame
    repeats = repeats or Repeats()
    w, h = frame.size
    K = np.asarray(frame.K, np.float64)
    if repeats.changed(IMAGE, (K, w, h)):
        rec.log(IMAGE, rr.Pinhole(image_from_camera=K, width=w, height=h, image_plane_distance=0.4,
                                  color=style.CAMERA))
    jpegs.post(RGB, frame.rgb)
    # Depth gets its own pinhole at the reduced resolution, so that it still back-projects exactly.
    s = DEPTH_STEP
    depth_mm = np.clip(np.rint(frame.depth[::s, ::s] * 1000.0), 0, 65535).astype(np.uint16)
    K_depth = np.diag([1.0 / s, 1.0 / s, 1.0]) @ K
    if repeats.changed(DEPTH_CAMERA, (K_depth, depth_mm.shape)):
        rec.log(DEPTH_CAMERA, rr.Pinhole(image_from_camera=K_depth, width=depth_mm.shape[1],
                                         height=depth_mm.shape[0], image_plane_distance=0.4, color=style.CAMERA))
    # a fixed metric colour range (the cloud's depth limits): the same colour is the same distance in every frame
    cloud = result.params.cloud
    lo, hi = cloud.depth_min * 1000.0, cloud.depth_max * 1000.0
    invalid = (depth_mm < lo) | (depth_mm > hi)
    depth_mm[invalid] = 0
    rec.log(DEPTH, rr.DepthImage(depth_mm, meter=1000.0, colormap="turbo", point_fill_ratio=0.5,
                                 depth_range=(lo, hi)))
    # black over every pixel without a depth in range, so no hole reads as near or far; at half the
    # depth's resolution (a 2x2 block with a hole is black), shown at twice its size: a quarter of
    # the encoding time
    mask = no_depth_mask(invalid)
    if repeats.changed(DEPTH_INVALID, mask):
        rec.log(DEPTH_INVALID, rr.Transform3D(scale=2.0), png(mask, DRAW_ORDER["overlay"]))
    gt_names = [style.class_label(names, c) for c in frame.gt_classes]
    rec.log(GT, rr.Boxes2D(array=np.asarray(frame.gt_boxes, np.float32).reshape(-1, 4),
                           array_format=rr.Box2DFormat.XYXY, class_ids=np.asarray(frame.gt_classes, np.uint16),
                           labels=gt_names, show_labels=False, colors=style.GROUND_TRUTH, radii=0.5))


def no_depth_mask(invalid: np.ndarray) -> np.ndarray:
    """(H, W) bool -> (ceil(H/2), ceil(W/2), 4) uint8 RGBA, opaque black over every 2x2 block
    holding an invalid pixel, transparent elsewhere."""
    h, w = invalid.shape
    holes = np.zeros((h + h % 2, w + w % 2), bool)
    holes[:h, :w] = invalid
    # four strided views, not a reshape's any(): a tenth of the time
    blocks = holes[0::2, 0::2] | holes[1::2, 0::2] | holes[0::2, 1::2] | holes[1::2, 1::2]
    mask = np.zeros((*blocks.shape, 4), np.uint8)
    mask[..., 3] = blocks.view(np.uint8) * np.uint8(255)
    return mask


# --- cloud and planes -----------------------------------------------------------------------------
def log_cloud_and_planes(rec: rr.RecordingStream, result: FrameResult, labels: str, outcomes: Outcomes) -> None:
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
    rows += [_log_plane(rec, result, k, shown, labels, outcomes.plane_ids) for k in range(len(planeset.planes))]
    if not planeset.planes:
        rows.append(f"| - | | | | {planeset.reason or 'no plane'} |")
    # under the table, the budget's selection: each candidate kept, or why not, and its expected yield
    text = "\n".join(rows) + "\n\n## Selection (grey: not kept)\n\n" + style.selection_markdown(planeset)
    rec.log(PLANE_TABLE, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))


def _log_plane(rec: rr.RecordingStream, result: FrameResult, k: int, shown: np.ndarray, labels: str,
               plane_ids: tuple[int, ...] | None) -> str:
    """Plane ``k``'s shown inliers, outline and normal; returns its row of the plane table."""
    plane, points = result.planes.planes[k], result.cloud.points
    color = style.cloud_plane_color(plane, k, plane_ids)
    status = style.plane_verdict(plane)
    nx, ny, nz = (float(v) for v in plane.normal)
    text = style.plane_label(plane, k)
    path = plane_path(k)
    members = np.asarray(plane.inliers, np.int64)
    members = members[shown[members]]
    rec.log(f"{path}/inliers", rr.Points3D(points[members], colors=color, radii=0.004 if plane.rejected else 0.006))
    polygon = closed(np.asarray(plane.polygon, np.float32).reshape(1, -1, 3)) if len(plane.polygon) else []
    rec.log(f"{path}/polygon", rr.LineStrips3D(polygon, colors=color, radii=0.006))
    # the colour links a plane to its view; its verdict ("plane 0 not kept: blank") is there on hover
    rec.log(f"{path}/normal", rr.Arrows3D(origins=[plane.centroid], vectors=[np.asarray(plane.normal) * -0.25],
                                          colors=color, radii=0.008, labels=text, show_labels=False))
    return f"| {k} | ({nx:+.3f}, {ny:+.3f}, {nz:+.3f}) | {plane.offset:+.3f} | {len(plane.inliers)} | {status} |"


def log_scene_labels(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes) -> None:
    """Names in 3D: the camera, each virtual camera (in its plane's colour) and each plane with a view."""
    points, texts, colors = [np.zeros(3)], ["camera"], [style.CAMERA]
    for slot, j in enumerate(outcomes.view_order):
        view = result.views[j]
        plane = result.planes.planes[view.plane]
        color = outcomes.view_color(result, j)
        points += [np.asarray(view.center, np.float64), np.asarray(plane.centroid, np.float64)]
        texts += [f"virtual camera {slot + 1}", f"plane of view {slot + 1}"]
        colors += [color, color]
    rec.log(SCENE_LABELS, rr.Points3D(np.array(points, np.float32), colors=colors, radii=0.01, labels=texts,
                                      show_labels=True))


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
            _log_view_image(rec, result, j, slot, A, size, canvas, jpegs, outcomes.view_color(result, j))
        path, color = view_path(slot), outcomes.view_color(result, j)
        tiles = [t for t in result.tiles.tiles if t.view == j]
        strips = rect_strips(np.array([t.origin for t in tiles]), np.array([t.size for t in tiles]), A)
        rec.log(f"{path}/image/tiles", rr.LineStrips2D(strips, colors=color, radii=1.0,
                                                       labels=[f"t{t.id}" for t in tiles] if show_all else None,
                                                       show_labels=show_all))
        # one tile (dark, thick) and its neighbour (the plane's colour, thick): what 50 % overlap means
        pair = tile_pair(tiles, result.tile_detections)
        rec.log(f"{path}/image/tile_pair", rr.LineStrips2D(
            rect_strips(*pair, A), colors=[style.LABEL_BACKGROUND, color][:len(pair[0])], radii=5.0,
            labels=[f"{result.params.tiles.tile_size} px tile, its neighbour at {result.params.tiles.overlap:.0%} "
                    "overlap", ""][:len(pair[0])], show_labels=True))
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
            _log_crop(rec, result, j, slot, crop_canvas, jpegs, outcomes.view_color(result, j))


def tile_pair(tiles, tile_detections=None) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) origins and (K, 2) sizes of one tile and its right (else lower) neighbour, K = 2
    (K = 0 with fewer than two tiles): the tile with the most detections that has a neighbour."""
    empty = (np.zeros((0, 2)), np.zeros((0, 2)))
    if len(tiles) < 2:
        return empty
    origins = np.array([t.origin for t in tiles], np.float64)
    counts = np.array([len(tile_detections[t.id]) if tile_detections is not None else 0 for t in tiles])
    for i in np.lexsort((origins[:, 0], origins[:, 1], -counts)):
        o = origins[i]
        right = np.flatnonzero((np.abs(origins[:, 1] - o[1]) < 1e-6) & (origins[:, 0] > o[0]))
        below = np.flatnonzero((np.abs(origins[:, 0] - o[0]) < 1e-6) & (origins[:, 1] > o[1]))
        for near in (right, below):
            if len(near):
                k = near[np.argmin(np.abs(origins[near] - o).sum(1))]
                return origins[[i, k]], np.array([tiles[i].size, tiles[k].size], np.float64)
    return empty


def _log_view_image(rec: rr.RecordingStream, result: FrameResult, j: int, slot: int, A: np.ndarray,
                    size: tuple[int, int], canvas: tuple[int, int], jpegs: JpegEncoder, color: style.RGB) -> None:
    """View ``j``'s pose and pinhole in ``slot``, its rectified image on the fixed ``canvas`` and its border."""
    view, path = result.views[j], view_path(slot)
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
              jpegs: JpegEncoder, color: style.RGB) -> None:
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
                                                         colors=color, radii=3.0))


def park_view(rec: rr.RecordingStream, slot: int, canvas: tuple[int, int], crop_canvas: tuple[int, int],
              jpegs: JpegEncoder, views: int = 0) -> None:
    """Empty view slot ``slot`` of a frame with ``views`` views: an invisible Pinhole at the camera,
    images of its canvases that say why they are empty, and empty outlines. With its Pinhole
    cleared, the 3D view reports "2D visualizers require a pinhole ancestor" for the children."""
    path = view_path(slot)
    rec.log(path, rr.Transform3D(translation=(0.0, 0.0, 0.0), mat3x3=np.eye(3)))
    rec.log(f"{path}/image", rr.Pinhole(focal_length=float(canvas[0]), width=canvas[0], height=canvas[1],
                                        image_plane_distance=1e-4, color=(0, 0, 0, 0), line_width=0.0))
    why = f"{views} plane{'s' if views != 1 else ''} in this frame: no view {slot + 1}" if views else \
        "no plane in this frame"
    rec.log(f"{path}/image/rectified", empty_slot_jpeg(canvas, why))
    for child in VIEW_OUTLINES:
        rec.log(f"{path}/image/{child}", rr.LineStrips2D([]))
    log_no_outlines(rec, f"{path}/image/detections", style.DETECTION, 1.5)
    rec.log(f"{crop_path(slot)}/image", empty_slot_jpeg(crop_canvas, why))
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
    _log_footprints(rec, result, show_all, outcomes)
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
    dets = result.tile_detections
    for t, (x, y) in zip(tiles, offsets):
        img = images[t.id]
        cell = img if img.shape[:2] == (th, tw) else cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        # a tile the detector found nothing in is dimmed: the eye goes to the tiles that matter
        mosaic[y:y + th, x:x + tw] = cell if dets is not None and len(dets[t.id]) else cell // 3
    jpegs.post(TILE_MOSAIC, mosaic)
    rec.log(TILE_GRID, rr.LineStrips2D(
        rect_strips(offsets, np.tile([tw, th], (len(tiles), 1)), np.eye(3)), radii=2.0,
        colors=outcomes.tile_colors(result, tiles), show_labels=show_all,
        labels=[f"t{t.id} ({t.valid_fraction:.0%} seen)" for t in tiles] if show_all else None))
    boxes, classes, texts = _tile_detections(result, tiles, offsets, names, scale=mosaic_scale)
    log_outlines(rec, TILE_DETECTIONS, box_strips(boxes), style.DETECTION, texts, [show_all] * len(texts), 2.0,
                 classes)


def _log_footprints(rec: rr.RecordingStream, result: FrameResult, show_all: bool, outcomes: Outcomes) -> None:
    tiles, skipped = result.tiles.tiles, result.tiles.skipped
    footprints = np.array([t.footprint for t in tiles], np.float32).reshape(-1, 4, 2)
    rec.log(TILE_FOOTPRINTS, rr.LineStrips2D(closed(footprints), radii=0.75, colors=outcomes.tile_colors(result),
                                             labels=[f"t{t.id}" for t in tiles] if show_all else None,
                                             show_labels=show_all))
    rec.log(TILE_SKIPPED, rr.LineStrips2D(
        closed(np.array([t.footprint for t in skipped], np.float32).reshape(-1, 4, 2)), radii=0.5,
        colors=[style.SKIPPED[t.reason] for t in skipped], show_labels=False,
        labels=[f"skipped: {t.reason} ({t.value:.1f})" for t in skipped]))


# --- detections and numbers -----------------------------------------------------------------------
def log_detections(rec: rr.RecordingStream, result: FrameResult, outcomes: Outcomes, names: Mapping[int, str],
                   labels: str) -> None:
    """Both methods' outlines and misses with their labels and count badges, their per-frame
    precision/recall, and the frame's caption."""
    region = pair_safe_region(result)
    _log_judged(rec, result, outcomes, outcomes.ours, names, labels, DETECTIONS, MISSED, True, outcomes.causes,
                region, badge_text("ours", outcomes.ours, outcomes), style.OURS)
    _log_judged(rec, result, outcomes, outcomes.baseline, names, labels, BASELINE, BASELINE_MISSED, False, None,
                region, badge_text("baseline", outcomes.baseline, outcomes), style.BASELINE)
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
                quads: bool, causes: Mapping[int, str] | None, region: np.ndarray, badge: str,
                method_color: style.RGB) -> None:
    """One method on the original image, in draw order: hits (green, at ``path``), false positives
    above them (red, a little outside a hit on the same sign), misses above both (yellow), then one
    transparent overlay with the labels on dark chips and the count ``badge``; without ground truth
    every detection is white at ``path``. The labels' top-left corners are logged as points (for
    hover and selection) at :func:`~.paths.label_path` of ``path`` and ``missed_path``."""
    frame = result.frame
    d = judged.detections
    outlines = detection_outlines(judged, quads)
    classes = np.asarray(d.classes, np.uint16)
    fp_path = false_positive_path(path)
    if outcomes.has_gt:
        tp = np.asarray(judged.match.tp, bool)
        grown = false_positive_outlines(judged, outlines, 2.5 * OUTLINE_RADIUS)
        rec.log(path, rr.LineStrips2D(closed(outlines[tp]), colors=style.HIT, radii=OUTLINE_RADIUS,
                                      class_ids=classes[tp], show_labels=False, draw_order=DRAW_ORDER["hits"]))
        rec.log(fp_path, rr.LineStrips2D(closed(grown[~tp]), colors=style.FALSE_POSITIVE, radii=OUTLINE_RADIUS,
                                         class_ids=classes[~tp], show_labels=False,
                                         draw_order=DRAW_ORDER["false_positives"]))
        missed = np.flatnonzero(judged.missed)
    else:
        rec.log(path, rr.LineStrips2D(closed(outlines), colors=style.DETECTION, radii=OUTLINE_RADIUS,
                                      class_ids=classes, show_labels=False, draw_order=DRAW_ORDER["hits"]))
        rec.log(fp_path, rr.LineStrips2D([], draw_order=DRAW_ORDER["false_positives"]))
        missed = np.zeros(0, np.int64)
    rec.log(missed_path, rr.LineStrips2D(box_strips(np.asarray(frame.gt_boxes).reshape(-1, 4)[missed]),
                                         colors=style.MISSED, radii=OUTLINE_RADIUS, show_labels=False,
                                         class_ids=np.asarray(frame.gt_classes, np.uint16)[missed],
                                         draw_order=DRAW_ORDER["missed"]))
    # the overlay covers the pair's region only (every label and the badge stay inside it)
    x0, y0, x1, y1 = (int(round(v)) for v in pair_region(result))
    overlay = np.zeros((max(1, y1 - y0), max(1, x1 - x0), 4), np.uint8)
    to_overlay = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1.0]])
    badge_rect = draw_badge(overlay, badge, np.asarray(region, np.float64) - [x0, y0, x0, y0], method_color)
    drawn = draw_judged(overlay, judged, outcomes, result, names, to_overlay, labels, quads=quads, causes=causes,
                        px=label_px(region[3] - region[1], LABEL_FRACTION, 10), outlines=False,
                        blocked=[badge_rect])
    log_overlay(rec, overlay_path(path), overlay, (x0, y0), drawn=[badge_rect, *(r for _, r in drawn)])
    drawn = [(lab, (r[0] + x0, r[1] + y0, r[2] + x0, r[3] + y0)) for lab, r in drawn]
    for target, chosen in ((path, [x for x in drawn if x[0].outcome != MISSED_LABEL]),
                           (missed_path, [x for x in drawn if x[0].outcome == MISSED_LABEL])):
        rec.log(label_path(target), rr.Points2D(
            np.array([r[:2] for _, r in chosen], np.float32).reshape(-1, 2), radii=0.5,
            colors=[lab.color for lab, _ in chosen] if chosen else None,
            labels=[lab.text for lab, _ in chosen] if chosen else None, show_labels=False,
            draw_order=DRAW_ORDER["anchors"]))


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
