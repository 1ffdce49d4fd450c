"""The rerun layouts, built in code: ``default`` (the method at a glance) and ``talk`` (the method
revealed step by step).

**default** (fits 1600×1000): left, the 3D scene framed on the planes and both cameras, the depth
image colour-mapped over its metric range beside the tile mosaic, and the numbers (per-frame
precision/recall of ours against the baseline on a fixed [0, 1] axis, stage times, tiles).
Middle, the before/after pair on the same raw image under the frame's caption ("60° · 1.5 m ·
baseline 3/13 · ours 13/13"), and below it every active view at once: the raw crop of a plane
beside its rectified view, most meaningful first. Right, the method, parameters, planes and the log.

**talk**: seven tabs, one per step of the method (RGB-D in; cloud and planes; virtual camera;
rectified view and tiles; detections on the tiles; result beside the baseline; AP50 vs angle),
each with two lines of text for the audience.

Both start paused on the first frame.
"""

from __future__ import annotations

import inspect
from typing import Iterable

import numpy as np
import rerun.blueprint as rrb

from hazviz.params import spec_for
from hazviz.pipeline import FrameResult
from hazviz.viz.canvas import focus_region, result_boxes
from hazviz.viz.recording import paths as E
from hazviz.viz.recording.talk import TALK_STEPS

LAYOUTS = ("default", "talk")
SHOWN_VIEWS = 2  # view slots before the run says how many it used
MAX_VIEWS = int(spec_for("planes.max_planes").max)  # one view per accepted plane at most
DEFAULT_EYE = rrb.EyeControls3D(position=(1.3, -0.9, -0.9), look_target=(0.0, 0.1, 1.5), eye_up=(0, -1, 0))
# the direction the 3D eye looks from: right of, above and behind the camera (camera frame: y down)
EYE_DIRECTION = np.array([0.45, -0.35, -0.82])


class RunBounds:
    """What a run's layout must frame: in 3D both cameras and every plane with a view; in the
    original image every sign and detection; on the timeline the frames logged."""

    def __init__(self) -> None:
        self.lo = np.zeros(3)  # the real camera sits at the origin
        self.hi = np.zeros(3)
        self.frames: tuple[int, int] | None = None
        self.image_size: tuple[int, int] | None = None
        self._boxes: list[np.ndarray] = []

    def add(self, result: FrameResult) -> None:
        pts = [np.zeros((1, 3))]
        for view in result.views:
            plane = result.planes.planes[view.plane]
            pts += [np.asarray(plane.polygon, np.float64).reshape(-1, 3), np.asarray(view.center, np.float64)[None]]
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
        """An eye that frames the 3D box (60° field of view) from :data:`EYE_DIRECTION`."""
        target = (self.lo + self.hi) / 2
        radius = max(0.3, float(np.linalg.norm(self.hi - self.lo)) / 2)
        d = EYE_DIRECTION / np.linalg.norm(EYE_DIRECTION)
        position = target + d * radius * 1.4
        return rrb.EyeControls3D(position=tuple(position), look_target=tuple(target), eye_up=(0, -1, 0))

    def image_bounds(self, aspect: float) -> rrb.VisualBounds2D | None:
        """The original-image region holding every sign and detection of the run, widened to a
        view's ``aspect`` (w / h), for the before/after pair."""
        if self.image_size is None or not self._boxes:
            return None
        x0, y0, x1, y1 = focus_region(np.concatenate(self._boxes), self.image_size, aspect, margin=0.12)
        return rrb.VisualBounds2D(x_range=(x0, x1), y_range=(y0, y1))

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
    return rrb.Spatial3DView(origin=E.WORLD, name=name, contents=[*(contents or ["+ $origin/**"]), *hidden],
                             eye_controls=eye)


def _before(bounds: RunBounds | None, aspect: float) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.IMAGE, name="Before: the detector on the raw image",
                             contents=[f"+ {E.RGB}", f"+ {E.BASELINE}/**", f"+ {E.BASELINE_MISSED}/**"],
                             visual_bounds=bounds.image_bounds(aspect) if bounds else None)


def _after(bounds: RunBounds | None, aspect: float) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.IMAGE, name="After: rectified tiles, back-projected",
                             contents=[f"+ {E.RGB}", f"+ {E.TILE_FOOTPRINTS}", f"+ {E.DETECTIONS}/**", f"+ {E.MISSED}/**"],
                             visual_bounds=bounds.image_bounds(aspect) if bounds else None)


def _caption() -> rrb.TextDocumentView:
    return rrb.TextDocumentView(origin=E.CAPTION, name="This frame")


def _depth(depth_range: tuple[float, float]) -> rrb.Spatial2DView:
    lo, hi = depth_range
    return rrb.Spatial2DView(origin=E.DEPTH_CAMERA, name=f"Depth {lo:g}–{hi:g} m",
                             contents=[f"+ {E.DEPTH}"])


def _rectified(slot: int, name: str | None = None) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=f"{E.view_path(slot)}/image",
                             name=name or f"View {slot + 1} rectified + tiles")


def _crop(slot: int) -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.crop_path(slot), name=f"View {slot + 1}: raw image of the plane")


def _mosaic(name: str = "Tiles") -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=E.TILES, name=name)


def _view_grid(views: int) -> rrb.Container:
    pairs = [rrb.Horizontal(_crop(k), _rectified(k), column_shares=[1, 1]) for k in range(max(1, views))]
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
                         rrb.Horizontal(_depth(depth_range), _mosaic()), numbers, row_shares=[3, 2, 2]),
            rrb.Vertical(_caption(), rrb.Horizontal(_before(bounds, 1.0), _after(bounds, 1.0)), _view_grid(views),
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
    steps = [
        rrb.Horizontal(rrb.Spatial2DView(origin=E.IMAGE, name="Colour image", contents=[f"+ {E.RGB}"]),
                       _depth(depth_range)),
        _scene("Point cloud and planes", eye, planes_only),
        rrb.Horizontal(_scene("The camera and a virtual camera per plane", eye),
                       rrb.Spatial2DView(origin=E.IMAGE, name="Tile footprints on the image",
                                         contents=[f"+ {E.RGB}", f"+ {E.TILE_FOOTPRINTS}"]),
                       column_shares=[3, 2]),
        rrb.Horizontal(_crop(0), rrb.Spatial2DView(origin=f"{E.view_path(0)}/image", name="Rectified + tiles",
                                                   contents=["+ $origin/rectified", "+ $origin/border", "+ $origin/tiles"])),
        rrb.Horizontal(_rectified(0, "Rectified view with the tile detections"), _mosaic("Every tile, as the detector sees it")),
        rrb.Vertical(_caption(), rrb.Horizontal(_before(bounds, 1.35), _after(bounds, 1.35)), row_shares=[1, 8]),
        rrb.Horizontal(rrb.Spatial2DView(origin=E.EVAL_PLOT, name="AP50 vs board angle (hazviz eval)"),
                       rrb.TextDocumentView(origin=E.DESCRIPTION, name="Method"), column_shares=[3, 2]),
    ]
    return rrb.Blueprint(
        rrb.Tabs(*[_step(i, c) for i, c in enumerate(steps)], active_tab=active),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        _time_panel(),
    )
