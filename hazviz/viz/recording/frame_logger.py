"""Map a :class:`~hazviz.pipeline.FrameResult` onto rerun entities, one batch per entity.

:class:`FrameLogger` writes one frame on the ``frame`` timeline and holds everything that depends on
what its recording already holds. Entities whose number varies from frame to frame (planes,
virtual views) are cleared or emptied when a frame has fewer of them, so a frame re-logged with
other parameters (the live app) never shows stale planes. :func:`log_frame` is the same for a bare
stream: it keeps the stream's logger on the stream itself.

The entity paths are in :mod:`.paths`, what holds for the whole recording in :mod:`.static`, the
writers of each entity family in :mod:`.frame_entities`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Mapping

import rerun as rr

from hazviz.params import Params
from hazviz.params_text import describe
from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.outcomes import Outcomes, judge
from hazviz.viz.plane_identity import PlaneTracker, board_plane
from hazviz.viz.recording.current import current_recording
from hazviz.viz.recording.blueprint import SHOWN_VIEWS
from hazviz.viz.recording.frame_entities import (MOSAIC_SCALE, log_camera, log_cloud_and_planes, log_detections,
                                                 log_numbers, log_scene_labels, log_tiles, log_views, park_view,
                                                 view_canvases)
from hazviz.viz.recording.image_marks import log_depth_legend
from hazviz.viz.recording.talk import TALK_STEPS, AngleTally, angle_plot, log_step_text, log_talk
from hazviz.viz.recording.jpeg import JPEG_THREADS, JpegEncoder, jpeg
from hazviz.viz.recording.paths import EVAL_PLOT, FRAME_TIMELINE, PARAMS, plane_path, timing_path, view_path
from hazviz.viz.recording.repeats import Repeats

_ON_STREAM = "_hazviz_frame_logger"  # the attribute of a RecordingStream that holds its FrameLogger


@dataclass
class Slots:
    """Indexed entities whose number varies from frame to frame (planes, view slots): how many any
    frame of the recording logged."""

    logged: int = 0

    def vanished(self, count: int) -> range:
        """The indices an earlier frame logged that a frame of ``count`` leaves empty; from then on
        ``count`` counts as logged too."""
        gone = range(count, self.logged)
        self.logged = max(self.logged, count)
        return gone


class FrameLogger:
    """Logs frames to one recording and holds what that recording already holds.

    Vanished planes are cleared; vanished view slots are emptied instead (see
    :func:`~hazviz.viz.recording.frame_entities.park_view`). Everything else is re-logged every
    frame, as an empty batch when absent: clearing an entity and re-logging it at the same time
    makes rerun's transform tree drop a Pinhole ("does not form the root of a 2D subspace").
    When the frames come in order (``repeats.in_order``, which ``hazviz run`` sets), the camera's
    pinholes, the no-depth mask and an empty view slot are left out where they equal the frame
    before's (:mod:`~hazviz.viz.recording.repeats`): the viewer shows them all the same.

    Args:
        rec: the recording.
        jpeg_threads: threads that JPEG-encode a frame's images (0: inline).
        mosaic_scale: mosaic cells at this fraction of the tile size.

    Attributes:
        planes: the planes logged (``/world/planes/{k}``).
        view_slots: the view slots logged (``/world/virtual/{slot}``, ``/crops/{slot}``).
        inputs_of: the key of the frame whose camera inputs were logged last.
        plane_ids: the planes shown so far, by identity: a plane keeps its colour from frame to frame.
        angles: hits per board angle over the frames logged (the talk's last step without an eval plot).
        repeats: what the recording holds already, for frames logged in order.
    """

    def __init__(self, rec: rr.RecordingStream, *, jpeg_threads: int = JPEG_THREADS,
                 mosaic_scale: float = MOSAIC_SCALE):
        self.rec = rec
        self.mosaic_scale = mosaic_scale
        self.jpegs = JpegEncoder(rec, jpeg_threads)
        self.planes = Slots()
        self.view_slots = Slots()
        self.inputs_of: str | None = None
        self.plane_ids = PlaneTracker()
        self.angles = AngleTally()
        self._depth_range_shown: tuple[float, float] | None = None
        self._talk_shown: dict[int, str] = {}  # the talk's step texts on screen
        # the views and slot order on screen: while only tile, detector or merge parameters move, the
        # pipeline's cache hands out the same views, whose poses and images are on screen already
        self._views_shown: tuple | None = None
        self._params_shown: Params | None = None  # a document that has not changed is not logged again
        self.repeats = Repeats()  # what need not be logged again (only for frames logged in order)

    @classmethod
    def of(cls, rec: rr.RecordingStream) -> FrameLogger:
        """The logger kept on ``rec`` (made on first use), so that every caller logging to one
        stream shares what it holds."""
        logger = getattr(rec, _ON_STREAM, None)
        if logger is None:
            logger = cls(rec)
            setattr(rec, _ON_STREAM, logger)
        return logger

    @staticmethod
    def release(rec: rr.RecordingStream) -> None:
        """End the encoder threads of the logger kept on ``rec`` and forget it (a closed recording)."""
        logger = rec.__dict__.pop(_ON_STREAM, None)
        if logger is not None:
            logger.close()

    def close(self) -> None:
        self.jpegs.close()

    def log(self, result: FrameResult, *, frame_time: int | None = None,
            class_names: Mapping[int, str] | None = None, log_inputs: bool = True,
            labels: str = style.LABELS_ERRORS, outcomes: Outcomes | None = None) -> float:
        """Log every stage of ``result`` at ``frame_time`` (default: the frame's dataset index).

        Args:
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
        rec, frame = self.rec, result.frame
        names = style.class_names(class_names)
        outcomes = outcomes or judge(result)
        board = board_plane(result, outcomes)
        outcomes = replace(outcomes, plane_ids=self.plane_ids.identify(result.planes.planes, board))
        time_logged = frame.index if frame_time is None else frame_time
        rec.set_time(FRAME_TIMELINE, sequence=time_logged)
        self.repeats.start_frame(time_logged)
        self._clear_vanished(result)
        if log_inputs:
            log_camera(rec, result, names, self.jpegs, self.repeats)
            self.inputs_of = frame.key
        self._log_depth_legend(result.params)
        log_views(rec, result, outcomes, names, labels, self.jpegs, images=self._views_changed(result, outcomes))
        log_tiles(rec, result, outcomes, names, labels, self.jpegs, self.mosaic_scale)
        log_cloud_and_planes(rec, result, labels, outcomes)
        log_scene_labels(rec, result, outcomes)
        log_detections(rec, result, outcomes, names, labels)
        log_numbers(rec, result, outcomes)
        self.angles.add(result, outcomes)
        log_talk(rec, result, outcomes, self._talk_shown)
        self._log_params(result.params)
        self.jpegs.flush()
        ms = (time.perf_counter() - t0) * 1e3
        rec.log(timing_path("logging"), rr.Scalars(ms))
        return ms

    def _clear_vanished(self, result: FrameResult) -> None:
        for k in self.planes.vanished(len(result.planes.planes)):
            self.rec.log(plane_path(k), rr.Clear(recursive=True))
        canvas, crop_canvas = view_canvases(result)
        views = len(result.views)
        for slot in range(views):
            self.repeats.forget(view_path(slot))
        # the slots an earlier frame filled, and those every layout shows from the start
        for slot in sorted(set(self.view_slots.vanished(views)) | set(range(views, SHOWN_VIEWS))):
            if self.repeats.changed(view_path(slot), ("empty", views, canvas, crop_canvas)):
                park_view(self.rec, slot, canvas, crop_canvas, self.jpegs, views)

    def _views_changed(self, result: FrameResult, outcomes: Outcomes) -> bool:
        """Whether ``result``'s views, in their slot order, differ from those on screen; they are on screen next."""
        shown, self._views_shown = self._views_shown, (result.views, outcomes.view_order)
        return shown is None or shown[0] is not result.views or shown[1] != outcomes.view_order

    def _log_depth_legend(self, params: Params) -> None:
        depth_range = (params.cloud.depth_min, params.cloud.depth_max)
        if depth_range != self._depth_range_shown:
            log_depth_legend(self.rec, depth_range)
            self._depth_range_shown = depth_range

    def _log_params(self, params: Params) -> None:
        if params != self._params_shown:
            self.rec.log(PARAMS, rr.TextDocument(describe(True, params), media_type=rr.MediaType.MARKDOWN))
            self._params_shown = params


def log_frame(rec: rr.RecordingStream | None, result: FrameResult, **options) -> float:
    """Log every stage of ``result`` to ``rec``: the entities ``hazviz run`` records.

    Args:
        rec: the recording; None logs to rerun's current one (thread-local, else the global one
            ``rr.init`` made), as rerun's own functions do.
        result: one :meth:`~hazviz.pipeline.Pipeline.run`.
        options: those of :meth:`FrameLogger.log` (``frame_time``, ``class_names``, ``labels``, ...).

    Returns:
        The milliseconds this call spent logging (also logged as ``/timings/logging``).

    Raises:
        RecordingError: ``rec`` is None and there is no current recording.
    """
    return FrameLogger.of(current_recording(rec)).log(result, **options)


def log_angle_plot(rec: rr.RecordingStream) -> None:
    """The talk's last step without an eval plot: signs found per board angle over the frames
    logged to ``rec``, baseline against ours (nothing when no frame told its angle)."""
    angles = FrameLogger.of(rec).angles
    if angles.angles:
        rec.log(EVAL_PLOT, jpeg(angle_plot(angles), 90), static=True)
        log_step_text(rec, len(TALK_STEPS) - 1, angles.summary())


def logged_view_slots(rec: rr.RecordingStream) -> int:
    """The most view slots any frame logged to ``rec`` so far (the layout shows that many)."""
    return FrameLogger.of(rec).view_slots.logged
