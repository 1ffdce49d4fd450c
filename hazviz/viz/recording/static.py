"""What holds for a whole recording, logged once: coordinates, class labels, series styles, the
method description, and the talk's eval plot when one is given."""

from __future__ import annotations

from typing import Mapping

import numpy as np
import rerun as rr

from hazviz.params import STAGES
from hazviz.viz import style
from hazviz.viz.recording.current import current_recording
from hazviz.viz.recording.jpeg import jpeg
from hazviz.viz.recording.paths import (DESCRIPTION, EVAL_PLOT, PLANE_COUNT, TILE_COUNT, WORLD, metric_path,
                                        timing_path)
from hazviz.viz.recording.talk import TALK_STEPS, description, log_step_text


def log_static(rec: rr.RecordingStream | None, categories: Mapping[int, str | tuple[str, str]], *,
               description_md: str | None = None, eval_plot: np.ndarray | None = None) -> None:
    """Log what holds for the whole recording.

    Args:
        rec: the recording; None: rerun's current one, as for :func:`~hazviz.viz.recording.frame_logger.log_frame`.
        categories: category id -> name (or ``(name, artwork)`` as in ``dataset.CATEGORIES``).
        description_md: markdown for the description document; default the shipped one.
        eval_plot: (H, W, 3) uint8 RGB image of the eval's AP50-vs-angle plot for the talk layout.
    """
    rec = current_recording(rec)
    rec.log(WORLD, rr.ViewCoordinates.RDF, static=True)
    names = style.class_names(categories)
    # Classes get labels, not colours: a placard colour would read as an outcome (see style).
    rec.log("/", rr.AnnotationContext(
        [rr.ClassDescription(info=rr.AnnotationInfo(id=0, label="background", color=style.UNASSIGNED))]
        + [rr.ClassDescription(info=rr.AnnotationInfo(id=cid, label=name, color=style.GROUND_TRUTH))
           for cid, name in sorted(names.items())]), static=True)
    rec.log(DESCRIPTION, rr.TextDocument(description_md or description(), media_type=rr.MediaType.MARKDOWN),
            static=True)
    # the last step's text says what its plot shows: the given eval plot, or (replaced at the end of
    # a run) the signs found per angle over the run
    last = len(TALK_STEPS) - 1
    log_step_text(rec, last, "AP50 per board angle over the benchmark (hazviz eval), the baseline against ours."
                  if eval_plot is not None else TALK_STEPS[last][1])
    if eval_plot is not None:
        rec.log(EVAL_PLOT, jpeg(eval_plot, 90), static=True)
    _log_series_styles(rec)


def _log_series_styles(rec: rr.RecordingStream) -> None:
    for i, stage in enumerate((*(s.name for s in STAGES), "total", "logging")):
        rec.log(timing_path(stage), rr.SeriesLines(colors=style.series_color(i), names=f"{stage} ms", widths=2),
                static=True)
    rec.log(TILE_COUNT, rr.SeriesLines(colors=style.TILES_SERIES, names="tiles", widths=2), static=True)
    rec.log(PLANE_COUNT, rr.SeriesLines(colors=style.PLANES_SERIES, names="accepted planes", widths=1), static=True)
    # colour = method (ours blue, baseline grey, as in every plot), marker = metric; names say both
    for method, color in (("ours", style.OURS), ("baseline", style.BASELINE)):
        for metric, marker in style.METRIC_MARKERS.items():
            rec.log(metric_path(method, metric), rr.SeriesPoints(colors=color, names=f"{method} {metric}",
                                                                 markers=marker, marker_sizes=6 if metric == "recall" else 4),
                    static=True)
