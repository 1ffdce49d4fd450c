"""The rerun layouts, built in code: ``default`` (the method at a glance) and ``talk`` (the method
revealed step by step).

**default** (fits 1600×1000): left, the 3D scene seen from the board's front three-quarter, the
depth image colour-mapped over its metric range with its colour bar beside the tile mosaic (the
tile footprints in the next tab), and the numbers (per-frame precision/recall of ours against the
baseline on a fixed [0, 1] axis, stage times, tiles). Middle, the before/after pair on the same raw
image, each with its count badge ("baseline 2 / 13", "ours 12 / 13 · 1 FP"), under the frame's
caption, and below it every view the run used: the raw crop of a plane beside its rectified
view, most meaningful first. Right, the method, parameters, planes and the log.

**talk** (fits 1280×720): seven tabs, one per step of the method in order (RGB-D in; cloud and
planes; virtual camera, no tiles yet; rectified view with one tile and its neighbour; detections
on the tiles; result beside the baseline; signs found per angle), each with text built from the
frame's own facts.

Both start paused on the first frame.
"""

from __future__ import annotations

import inspect
from typing import Iterable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hazviz.params import spec_for
from hazviz.pipeline import FrameResult
from hazviz.viz.canvas import PAIR_ASPECT, PAIR_MARGIN, focus_region, result_boxes, view_image_transform
from hazviz.viz.outcomes import Outcomes, judge
from hazviz.viz.recording.frame_entities import MAX_MOSAIC_TILES, MOSAIC_SCALE, mosaic_layout, view_canvases
from hazviz.viz.recording import paths as E
from hazviz.viz.recording.talk import TALK_STEPS

LAYOUTS = ("default", "talk")
SHOWN_VIEWS = 2  # view slots before the run says how many it used
MAX_VIEWS = int(spec_for("planes.max_planes").max)  # one view per accepted plane at most
DEFAULT_EYE = rrb.EyeControls3D(position=(1.3, -0.9, -0.9), look_target=(0.0, 0.1, 1.5), eye_up=(0, -1, 0))
# the direction the 3D eye looks from without a board: right of, above and behind the camera (camera frame: y down)
EYE_DIRECTION = np.array([0.45, -0.35, -0.82])
UP = np.array([0.0, -1.0, 0.0])  # camera frame: y points down
EYE_YAW_DEG, EYE_PITCH_DEG = 35.0, 25.0  # the board's front three-quarter: off its normal sideways and from above


def three_quarter(normal: np.ndarray, towards: np.ndarray) -> np.ndarray:
    """(3,) unit direction from a board to an eye at its front three-quarter: its front normal
    turned :data:`EYE_YAW_DEG` about the up axis, to the side of ``towards`` (the camera, so both
    stay in view), and raised :data:`EYE_PITCH_DEG`."""
    front = -np.asarray(normal, np.float64)
    front = front - UP * (front @ UP)
    if np.linalg.norm(front) < 1e-6:
        return EYE_DIRECTION / np.linalg.norm(EYE_DIRECTION)
    front /= np.linalg.norm(front)
    side = np.cross(UP, front)
    t = np.asarray(towards, np.float64)
    sign = 1.0 if side @ t >= 0 else -1.0
    yaw, pitch = np.radians(EYE_YAW_DEG), np.radians(EYE_PITCH_DEG)
    d = np.cos(yaw) * front + sign * np.sin(yaw) * side
    d = np.cos(pitch) * d + np.sin(pitch) * UP
    return d / np.linalg.norm(d)


class RunBounds:
    """What a run's layout must frame: in 3D both cameras and every plane with a view; in the
    original image every sign and detection; on the timeline the frames logged."""

    def __init__(self) -> None:
        self.lo = np.zeros(3)  # the real camera sits at the origin
        self.hi = np.zeros(3)
        self.frames: tuple[int, int] | None = None
        self.image_size: tuple[int, int] | None = None
        self._boxes: list[np.ndarray] = []
        self._board: list[tuple[np.ndarray, np.ndarray]] = []  # (normal, centroid) of each frame's first view
        self.view_size = np.zeros(2)  # the largest (w, h) the first view covers on its canvas
        self.mosaic_size = np.zeros(2)  # the mosaic's part holding every tile with a detection

    def add(self, result: FrameResult, outcomes: Outcomes | None = None) -> None:
        """Widen the bounds by ``result``; ``outcomes``: its judgement when the caller has it
        (else it is judged here, without the miss diagnosis)."""
        pts = [np.zeros((1, 3))]
        for view in result.views:
            plane = result.planes.planes[view.plane]
            pts += [np.asarray(plane.polygon, np.float64).reshape(-1, 3), np.asarray(view.center, np.float64)[None]]
        if result.views:
            # the view whose plane holds the most signs comes first in the layout: the board
            j = (outcomes or judge(result, diagnose=False)).view_order[0]
            first = result.planes.planes[result.views[j].plane]
            self._board.append((np.asarray(first.normal, np.float64), np.asarray(first.centroid, np.float64)))
            canvas, _ = view_canvases(result)
            _, size = view_image_transform(result.views[j].box, canvas)
            self.view_size = np.maximum(self.view_size, size)
        found = sum(1 for d in result.tile_detections or () if len(d))
        if found:
            cells = max(1, min(result.params.tiles.max_tiles, MAX_MOSAIC_TILES))
            cols, _ = mosaic_layout(cells, (1, 1))
            cell = result.params.tiles.tile_size * MOSAIC_SCALE
            used = np.array([min(found, cols), -(-found // cols)], np.float64) * cell
            self.mosaic_size = np.maximum(self.mosaic_size, used)
        p = np.concatenate(pts)
        p = p[np.isfinite(p).all(1)]
        self.lo, self.hi = np.minimum(self.lo, p.min(0)), np.maximum(self.hi, p.max(0))
        t = result.frame.index
        self.frames = (t, t) if self.frames is None else (min(self.frames[0], t), max(self.frames[1], t))
        self.image_size = result.frame.size
        boxes = result_boxes(result)
        if len(boxes):
            self._boxes.append(np.concatenate([boxes[:, :2].min(0), boxes[:, 2:].max(0)])[None])

    def eye(self) -> rrb.EyeControls3D:
        """An eye that frames the 3D box (60° field of view) from the board's front three-quarter
        (:func:`three_quarter`; :data:`EYE_DIRECTION` without a board)."""
        target = (self.lo + self.hi) / 2
        radius = max(0.3, float(np.linalg.norm(self.hi - self.lo)) / 2)
        if self._board:
            normal = np.mean([n for n, _ in self._board], axis=0)
            centroid = np.mean([c for _, c in self._board], axis=0)
            d = three_quarter(normal / max(np.linalg.norm(normal), 1e-9), -centroid)
        else:
            d = EYE_DIRECTION / np.linalg.norm(EYE_DIRECTION)
        position = target + d * radius * 1.4
        return rrb.EyeControls3D(position=tuple(position), look_target=tuple(target), eye_up=(0, -1, 0))

    def image_bounds(self, aspect: float) -> rrb.VisualBounds2D | None:
        """The original-image region holding every sign and detection of the run, widened to a
        view's ``aspect`` (w / h), for the before/after pair."""
        if self.image_size is None or not self._boxes:
            return None
        x0, y0, x1, y1 = focus_region(np.concatenate(self._boxes), self.image_size, aspect, margin=PAIR_MARGIN)
        return rrb.VisualBounds2D(x_range=(x0, x1), y_range=(y0, y1))

    def view_bounds(self) -> rrb.VisualBounds2D | None:
        """The first view's rectified image (not its padded canvas, nor tiles past its edge)."""
        if not self.view_size.any():
            return None
        return rrb.VisualBounds2D(x_range=(0.0, float(self.view_size[0])), y_range=(0.0, float(self.view_size[1])))

    def mosaic_bounds(self) -> rrb.VisualBounds2D | None:
        """The mosaic's cells that hold a detection (they come first), in every frame of the run."""
        if not self.mosaic_size.any():
            return None
        return rrb.VisualBounds2D(x_range=(0.0, float(self.mosaic_size[0])), y_range=(0.0, float(self.mosaic_size[1])))

    def time_axis(self) -> rrb.TimeAxis | None:
        """The frames logged with one frame of room either side, so no end point is cut in half."""
        if self.frames is None:
            return None
        start, end = self.frames
        return rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.absolute(seq=start - 1),
                                                     end=rrb.TimeRangeBoundary.absolute(seq=end + 1)))


def _scene(name: str, eye: rrb.EyeControls3D, contents: Iterable[str] | None = None) -> rrb.Spatial3DView:
    # The half-resolution depth back-projects to ~200k points: off (the cloud is shown). The
    # rectified images are padded canvases: shown in 2D, their frustums only in 3D.
    hidden = [f"- {E.DEPTH}", *(f"- {E.view_path(k)}/image/{child}/**" for k in range(MAX_VIEWS)
                                for child in E.VIEW_IMAGE_CHILDREN)]
    # the origin's own entity holds only its view coordinates, which rerun draws as axis arrows
    return rrb.Spatial3DView(origin=E.WORLD, name=name, contents=[*(contents or ["+ $origin/**"]), f"- {E.WORLD}",
                                                                   *hidden],
                             eye_controls=eye, defaults=[rr.TransformAxes3D(0.0)])


def _before(bounds: RunBounds | None) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.IMAGE, name="Before: the detector on the raw image",
                             contents=[f"+ {E.RGB}", f"+ {E.BASELINE}/**", f"+ {E.BASELINE_MISSED}/**"],
                             visual_bounds=bounds.image_bounds(PAIR_ASPECT) if bounds else None)


def _after(bounds: RunBounds | None) -> rrb.Spatial2DView:
    # only the result: the tile footprints have a view of their own (:func:`_footprints`)
    return rrb.Spatial2DView(origin=E.IMAGE, name="After: ours, rectified and back-projected",
                             contents=[f"+ {E.RGB}", f"+ {E.DETECTIONS}/**", f"+ {E.MISSED}/**"],
                             visual_bounds=bounds.image_bounds(PAIR_ASPECT) if bounds else None)


def _footprints(name: str = "Tile footprints on the image") -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.IMAGE, name=name, contents=[f"+ {E.RGB}", f"+ {E.TILE_FOOTPRINTS}",
                                                                  f"+ {E.TILE_SKIPPED}"])


def _caption() -> rrb.TextDocumentView:
    return rrb.TextDocumentView(origin=E.CAPTION, name="This frame")


def _depth(depth_range: tuple[float, float]) -> rrb.Container:
    lo, hi = depth_range
    return rrb.Vertical(
        rrb.Spatial2DView(origin=E.DEPTH_CAMERA, name=f"Depth {lo:g}–{hi:g} m (black: none)",
                          contents=[f"+ {E.DEPTH}", f"+ {E.DEPTH_INVALID}"]),
        rrb.Spatial2DView(origin=E.DEPTH_LEGEND, name="Depth colours (m)"),
        row_shares=[4, 1])


def _rectified(slot: int, name: str | None = None, bounds: RunBounds | None = None) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=f"{E.view_path(slot)}/image", contents=["+ $origin/**", "- $origin/tile_pair"],
                             name=name or f"View {slot + 1} rectified + tiles",
                             visual_bounds=bounds.view_bounds() if bounds is not None and slot == 0 else None)


def _crop(slot: int) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.crop_path(slot), name=f"View {slot + 1}: raw image of the plane")


def _mosaic(name: str = "Tiles (dim: no detection)", bounds: rrb.VisualBounds2D | None = None) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.TILES, name=name, visual_bounds=bounds)


def _view_grid(views: int, bounds: RunBounds | None = None) -> rrb.Container:
    pairs = [rrb.Horizontal(_crop(k), _rectified(k, bounds=bounds), column_shares=[1, 1]) for k in range(max(1, views))]
    return pairs[0] if len(pairs) == 1 else rrb.Grid(*pairs, grid_columns=1 if len(pairs) <= 2 else 2)


def _precision_recall(bounds: RunBounds | None) -> rrb.TimeSeriesView:
    # [-0.05, 1.05]: points at 0 and 1 are drawn whole, never cut by the frame
    return rrb.TimeSeriesView(origin=E.METRICS, name="Precision / recall per frame: ours vs baseline",
                              contents=[f"+ {E.METRICS}/ours/**", f"+ {E.METRICS}/baseline/**"],
                              axis_y=rrb.ScalarAxis(range=(-0.05, 1.05), zoom_lock=True),
                              axis_x=bounds.time_axis() if bounds else None)


def _time_panel() -> rrb.TimePanel:
    # rerun 0.46's time panel has no play state (the viewer keeps it); 0.41's opens paused when told
    paused = {"play_state": "paused"} if "play_state" in inspect.signature(rrb.TimePanel).parameters else {}
    return rrb.TimePanel(state="collapsed", timeline=E.FRAME_TIMELINE, **paused)


def blueprint(views: int = SHOWN_VIEWS, layout: str = "default", bounds: RunBounds | None = None,
              depth_range: tuple[float, float] | None = None, step: int = 1) -> rrb.Blueprint:
    """The ``layout`` (``default`` or ``talk``) with ``views`` view slots.

    Args:
        views: view slots shown (the most any frame of the run used; empty slots stay hidden).
        layout: ``default`` or ``talk``.
        bounds: what the run showed (:class:`RunBounds`): frames the 3D eye, the before/after
            pair and the time axis; None before a run (a fixed eye, the whole image).
        depth_range: the depth image's colour range in metres (default the cloud's depth limits).
        step: the talk layout's step (tab) shown first, 1-based.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    eye = bounds.eye() if bounds is not None else DEFAULT_EYE
    if depth_range is None:
        depth_range = (float(spec_for("cloud.depth_min").default), float(spec_for("cloud.depth_max").default))
    views = int(np.clip(views, 1, MAX_VIEWS))
    if layout == "talk":
        if not 1 <= step <= len(TALK_STEPS):
            raise ValueError(f"step {step}: the talk has steps 1 to {len(TALK_STEPS)}")
        return _talk(views, eye, depth_range, step - 1, bounds)
    numbers = rrb.Tabs(
        _precision_recall(bounds),
        rrb.TimeSeriesView(origin=E.TIMINGS, name="Stage times (ms)", axis_x=bounds.time_axis() if bounds else None),
        rrb.TimeSeriesView(origin=E.METRICS, name="Tiles and planes",
                           contents=[f"+ {E.TILE_COUNT}", f"+ {E.PLANE_COUNT}"]),
        active_tab=0,
    )
    docs = rrb.Tabs(
        rrb.TextDocumentView(origin=E.DESCRIPTION, name="Method"),
        rrb.TextDocumentView(origin=E.PARAMS, name="Parameters"),
        rrb.TextDocumentView(origin=E.PLANE_TABLE, name="Planes: kept or why not"),
        active_tab=0,
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(_scene("3D: cloud, planes, camera + virtual cameras", eye),
                         rrb.Horizontal(_depth(depth_range), rrb.Tabs(_mosaic(), _footprints("Tile footprints"),
                                                                      active_tab=0)),
                         numbers, row_shares=[3, 2, 2]),
            rrb.Vertical(_caption(), rrb.Horizontal(_before(bounds), _after(bounds)), _view_grid(views, bounds),
                         row_shares=[0.6, 3, 3]),
            rrb.Vertical(docs, rrb.TextLogView(origin=E.LOG, name="Log"), row_shares=[3, 1]),
            column_shares=[3, 5, 2.6],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        _time_panel(),
    )


def _step(i: int, content: rrb.Container | rrb.View) -> rrb.Container:
    title, _ = TALK_STEPS[i]
    text = rrb.TextDocumentView(origin=E.talk_step_path(i), name=title)
    return rrb.Vertical(text, content, row_shares=[1, 7], name=title)


def _talk(views: int, eye: rrb.EyeControls3D, depth_range: tuple[float, float], active: int,
          bounds: RunBounds | None) -> rrb.Blueprint:
    planes_only = [f"+ {E.CLOUD}", f"+ {E.PLANES}/**"]
    view0 = f"{E.view_path(0)}/image"
    steps = [
        rrb.Horizontal(rrb.Spatial2DView(origin=E.IMAGE, name="Colour image", contents=[f"+ {E.RGB}"]),
                       _depth(depth_range)),
        _scene("Point cloud and planes", eye, planes_only),
        # no tiles yet: the cameras, and the plane as virtual camera 1 sees it
        rrb.Horizontal(_scene("The camera and a virtual camera per plane", eye,
                              [*planes_only, f"+ {E.VIRTUAL}/**", f"+ {E.IMAGE}", f"+ {E.SCENE_LABELS}"]),
                       rrb.Spatial2DView(origin=view0, name="What virtual camera 1 sees",
                                         contents=["+ $origin/rectified", "+ $origin/border"]),
                       column_shares=[3, 2]),
        rrb.Horizontal(_crop(0), rrb.Spatial2DView(origin=view0, name="Rectified: one tile and its neighbour",
                                                   contents=["+ $origin/rectified", "+ $origin/border",
                                                             "+ $origin/tiles", "+ $origin/tile_pair"],
                                                   visual_bounds=bounds.view_bounds() if bounds else None)),
        rrb.Horizontal(_rectified(0, "Rectified view with the tile detections", bounds),
                       _mosaic("The tiles with a detection, as the detector sees them",
                               bounds.mosaic_bounds() if bounds else None)),
        # the step's text carries the caption, the images their badges
        rrb.Horizontal(_before(bounds), _after(bounds)),
        rrb.Horizontal(rrb.Spatial2DView(origin=E.EVAL_PLOT, name="Signs found per board angle"),
                       rrb.TextDocumentView(origin=E.DESCRIPTION, name="Method"), column_shares=[3, 2]),
    ]
    return rrb.Blueprint(
        rrb.Tabs(*[_step(i, c) for i, c in enumerate(steps)], active_tab=active),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        _time_panel(),
    )
