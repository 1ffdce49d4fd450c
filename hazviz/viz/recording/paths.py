"""Every rerun entity path of a hazviz recording, and the timelines it is logged on.

Paths live here and nowhere else: the frame logger writes them, the blueprint lays them out, the
tests read them back. The world frame is the camera frame (OpenCV: x right, y down, z forward);
the camera is static. Virtual views are logged in order of meaning
(:func:`hazviz.viz.outcomes.view_order`): slot 0 is the view of the plane with the most signs, so
the board comes before its wall; each slot has the raw crop of the same plane region beside it
under :func:`crop_path`.
"""

from __future__ import annotations

FRAME_TIMELINE = "frame"        # the dataset frame index
REVISION_TIMELINE = "revision"  # the live app: parameter sets requested so far (before/after a change)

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
DEPTH_INVALID = f"{DEPTH_CAMERA}/no_depth"   # black where the depth is missing or out of range, over DEPTH
DEPTH_LEGEND = "/depth_legend"                # the depth's colour bar: metres, near and far, black = no depth
SCENE_LABELS = "/world/labels"                # names in 3D: the camera, each virtual camera, each plane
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
TILE_COUNT = f"{METRICS}/tiles"               # tiles run per frame
PLANE_COUNT = f"{METRICS}/planes"             # accepted planes per frame
DROPPED = f"{METRICS}/dropped"                # live sources: frames dropped so far, by the camera or the viewer
LOG = "/log"
RUN_LOG = f"{LOG}/run"                        # a frame that could not be recorded says why here, at its frame
PARAMS = "/params"
PLANE_TABLE = "/plane_table"
DESCRIPTION = "/description"
TALK = "/talk"                                # the talk layout's step texts and the eval plot
EVAL_PLOT = f"{TALK}/ap50_vs_angle"

VIEW_OUTLINES = ("border", "tiles", "regions", "tile_pair")  # the view image's children that are plain line strips
VIEW_IMAGE_CHILDREN = ("rectified", *VIEW_OUTLINES, "detections")  # under view_path(k)/image


def plane_path(k: int) -> str:
    """``/world/planes/{k}`` with ``inliers`` (Points3D), ``polygon`` (LineStrips3D), ``normal`` (Arrows3D)."""
    return f"{PLANES}/{k}"


def view_path(slot: int) -> str:
    """``/world/virtual/{slot}``: Transform3D pose; ``image`` Pinhole with ``rectified``, ``border``,
    ``tiles``, ``regions``, ``tile_pair`` (one tile and its overlapping neighbour), ``detections``. Slot 0 is the most meaningful view of the frame."""
    return f"{VIRTUAL}/{slot}"


def crop_path(slot: int) -> str:
    """``/crops/{slot}``: ``image`` (the raw image's region of slot's plane) and its ``border``."""
    return f"{CROPS}/{slot}"


def timing_path(stage: str) -> str:
    return f"{TIMINGS}/{stage}"


def metric_path(method: str, metric: str) -> str:
    """``/metrics/{ours|baseline}/{precision|recall}``: per-frame precision/recall of a method."""
    return f"{METRICS}/{method}/{metric}"


def false_positive_path(path: str) -> str:
    """``{path}/false_positives``: a method's false positives, drawn above its hits at ``path``."""
    return f"{path}/false_positives"


def overlay_path(path: str) -> str:
    """``{path}/overlay``: a transparent PNG over the image with the labels of the outlines at
    ``path`` on dark chips and the method's count badge, above every outline."""
    return f"{path}/overlay"


def label_path(path: str) -> str:
    """``{path}/labels``: Points2D carrying the labels of the outlines at ``path``."""
    return f"{path}/labels"


def talk_step_path(i: int) -> str:
    """``/talk/step{i + 1}``: the text of the talk layout's step ``i`` (0-based)."""
    return f"{TALK}/step{i + 1}"
