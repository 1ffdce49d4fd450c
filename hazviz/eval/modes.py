"""The evaluation modes: one table that the runner, the report and the plots all read.

Each mode is a detection output of :meth:`hazviz.pipeline.Pipeline.run`:

- ``baseline``: the pipeline's ``baseline`` stage, the detector on the raw image, as in the paper;
- ``baseline-tiled``: its ``baseline_tiled`` stage, the rectified mode's tiling, detector and merge
  over the raw image at native resolution: the tiling and scale of the rectified mode without
  its warp;
- ``rectified``: the full pipeline, cloud to merge.

A new mode is one row of :data:`MODES` (and the pipeline output it reads).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

from hazviz.detect import Detections
from hazviz.errors import ParamError
from hazviz.pipeline import RECTIFIED_STAGES
from hazviz.viz.style import BASELINE, BASELINE_TILED, OURS, hex_color


@dataclass(frozen=True)
class Mode:
    """One evaluation mode.

    Attributes:
        cli: its name on the command line (``--mode baseline-tiled``).
        key: its key in the JSON report and in the results file name (``baseline_tiled``).
        label: its name in tables and plot legends.
        colour: its matplotlib colour in plots: the method's colour of :mod:`hazviz.viz.style`,
            the same in the recording and the export.
        output: the :meth:`~hazviz.pipeline.Pipeline.run` output it asks for (``OUTPUT_STAGES``).
        field: the :class:`~hazviz.pipeline.FrameResult` attribute holding its detections.
        stages: the pipeline stages whose times add up to its time per frame.
    """

    cli: str
    key: str
    label: str
    colour: str
    output: str
    field: str
    stages: tuple[str, ...]

    def detections(self, result: Any) -> Detections:
        """This mode's detections in a FrameResult (empty when its stage did not run)."""
        dets = getattr(result, self.field)
        return dets if dets is not None else Detections.empty()


MODES: tuple[Mode, ...] = (
    Mode("baseline", "baseline", "baseline", hex_color(BASELINE), "baseline", "baseline", ("baseline",)),
    Mode("baseline-tiled", "baseline_tiled", "baseline-tiled", hex_color(BASELINE_TILED), "baseline_tiled", "baseline_tiled",
         ("baseline_tiled",)),
    Mode("rectified", "rectified", "ours (rectified)", hex_color(OURS), "merge", "detections", RECTIFIED_STAGES),
)
MODE_NAMES = tuple(m.cli for m in MODES)  # the --mode choices, in table order
_BY_NAME = {name: m for m in MODES for name in (m.cli, m.key)}


def mode(name: str) -> Mode:
    """The mode called ``name`` on the command line or in a report (``baseline-tiled`` or ``baseline_tiled``)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ParamError(f"mode {name!r}: choose from {', '.join(MODE_NAMES)}") from None


def label(key: str) -> str:
    """A mode's label by its report key; any other name unchanged (a sweep point's own label)."""
    return _BY_NAME[key].label if key in _BY_NAME else key


def parse_modes(text: str) -> list[str]:
    """``all`` or a comma list of :data:`MODE_NAMES` -> mode names in table order."""
    wanted = {m.strip() for m in text.split(",") if m.strip()}
    if "all" in wanted:
        return list(MODE_NAMES)
    unknown = wanted - set(MODE_NAMES)
    if unknown or not wanted:
        raise ParamError(f"--mode {text!r}: choose all or a comma list of {', '.join(MODE_NAMES)}")
    return [m for m in MODE_NAMES if m in wanted]


def in_order(keys: Sequence[str]) -> list[str]:
    """The report keys among ``keys``, in table order."""
    return [m.key for m in MODES if m.key in keys]
