"""The one visual language of hazviz, shared by the rerun recording, the viser panel and exported frames.

Colours:

- **Outcomes** own three colours and nothing else may use them: green = a hit (a detection
  matched to ground truth), red = a false positive, yellow = a missed sign.
- **Planes** own one colour each, by the plane's identity over the sequence
  (:mod:`hazviz.viz.plane_identity`), so a board keeps its colour from frame to frame. A plane's
  points, outline and normal, its virtual camera, the border of its rectified view, its tiles and
  their footprints on the original image all carry it, in rerun and viser alike, so the eye
  follows one plane through every stage.
- **Methods** own one colour each in every plot, figure and export: :data:`BASELINE` grey,
  :data:`OURS` blue (:data:`BASELINE_TILED` violet). No plane hue comes near them.
- **Classes** are told by short labels, not colours: a placard class colour (red flammable,
  yellow oxidizer, green gas) would read as an outcome.
- Everything else (cloud points on no plane, planes not kept, the real camera, ground truth,
  detections without ground truth) is neutral grey or white. Grey on a plane means "not kept",
  whatever the reason (ground, blank, over budget): the plane's label says which.

Labels: short class names, never wrapped mid-word (boxes are drawn as line strips, whose labels
rerun does not wrap), shown on misses and false positives by default (``LABELS_ERRORS``) and on
everything on demand (``LABELS_ALL``). A miss is labelled with the diagnosed cause, e.g.
``"flammable missed: no plane"``. A plane is labelled with the budget's verdict
(:func:`plane_label`): ``"plane 3 kept: yield 812"``, ``"plane 0 not kept: blank"``.
"""

from __future__ import annotations

import colorsys
from typing import Any, Mapping, Sequence

from hazviz.data.frame import CLASS_NAMES
from hazviz.geometry.plane_budget import PlaneRejection

RGB = tuple[int, int, int]

# --- outcomes: reserved --------------------------------------------------------------------------
HIT: RGB = (40, 210, 90)
FALSE_POSITIVE: RGB = (240, 50, 50)
MISSED: RGB = (255, 215, 0)
OUTCOME_COLORS: tuple[RGB, ...] = (HIT, FALSE_POSITIVE, MISSED)

# --- neutral -------------------------------------------------------------------------------------
UNASSIGNED: RGB = (150, 150, 150)      # cloud points on no plane
REJECTED: RGB = (85, 85, 95)           # planes not kept, for any reason (ground, blank, budget)
CAMERA: RGB = (230, 230, 230)          # the real camera's frustum
GROUND_TRUTH: RGB = (255, 255, 255)    # thin outlines under the outcome colours
DETECTION: RGB = (235, 235, 235)       # a detection with no ground truth to judge it by
REGION: RGB = (170, 170, 180)          # the rectangles the dense detector ran on
# tiles the budget did not run, by the reason (thin, dim: they explain, they are not the method)
SKIPPED: dict[str, RGB] = {"magnified": (150, 120, 200), "blank": (100, 100, 105), "budget": (120, 140, 190),
                           "pixels": (120, 140, 190)}
TEXT: RGB = (245, 245, 245)
CAPTION_BACKGROUND: RGB = (24, 24, 28)
LABEL_BACKGROUND: RGB = (20, 20, 20)   # the dark box under a label drawn on an image
PREVIEW_BACKGROUND: RGB = (40, 40, 40)  # the panel's tile preview where no tile is

# Hue bands (degrees) that read as an outcome: red, yellow-orange-yellow, green. Planes and
# series take their hues outside these.
_RESERVED_HUES = ((0.0, 18.0), (40.0, 75.0), (85.0, 160.0), (335.0, 360.0))
# Plane colours: eight hues outside the reserved bands and away from the methods' blue (211°),
# ordered so neighbours differ most.
_PLANE_HUES = (290.0, 178.0, 320.0, 28.0, 250.0, 166.0, 305.0, 268.0)


def _hsv(hue_deg: float, saturation: float, value: float) -> RGB:
    r, g, b = colorsys.hsv_to_rgb((hue_deg % 360.0) / 360.0, saturation, value)
    return int(round(r * 255)), int(round(g * 255)), int(round(b * 255))


def hue_of(color: RGB) -> float:
    """The hue of an RGB colour in degrees [0, 360)."""
    h, _, _ = colorsys.rgb_to_hsv(*(c / 255.0 for c in color[:3]))
    return h * 360.0


def is_outcome_hue(color: RGB) -> bool:
    """True when a saturated ``color`` would read as hit, false positive or missed."""
    _, s, v = colorsys.rgb_to_hsv(*(c / 255.0 for c in color[:3]))
    if s < 0.35 or v < 0.35:  # greys and near-blacks read as neutral
        return False
    h = hue_of(color)
    return any(lo <= h < hi for lo, hi in _RESERVED_HUES)


def plane_color(plane: int) -> RGB:
    """The colour of the plane of identity ``plane`` (:class:`~hazviz.viz.plane_identity.PlaneTracker`;
    without one, its index in the frame's PlaneSet), and of everything derived from it."""
    k = int(plane)
    hue = _PLANE_HUES[k % len(_PLANE_HUES)]
    value = 1.0 if (k // len(_PLANE_HUES)) % 2 == 0 else 0.75
    return _hsv(hue, 0.8, value)


def series_color(i: int) -> RGB:
    """Colours for the i-th line of a time-series plot (stage times), outside the outcome hues."""
    hues = (200.0, 280.0, 30.0, 175.0, 310.0, 230.0, 255.0, 190.0, 325.0, 215.0, 170.0)
    value = (1.0, 0.8)[(i // len(hues)) % 2]
    return _hsv(hues[i % len(hues)], 0.65, value)


# The methods, in every plot, figure and export: a colour per method (a marker per metric).
OURS: RGB = (30, 136, 229)
BASELINE: RGB = (140, 140, 150)
BASELINE_TILED: RGB = (150, 110, 210)
METHOD_COLORS: dict[str, RGB] = {"ours": OURS, "baseline": BASELINE, "baseline_tiled": BASELINE_TILED}
METRIC_MARKERS = {"recall": "circle", "precision": "diamond"}
# the per-frame counts plotted beside them: neutral, so they never read as a method or an outcome
TILES_SERIES: RGB = (255, 255, 255)
PLANES_SERIES: RGB = (150, 150, 150)



def contrast_ratio(a: RGB, b: RGB) -> float:
    """WCAG's contrast ratio of two colours, 1 (same) to 21 (black on white); text reads at 4.5 and up."""
    def luminance(c: RGB) -> float:
        lin = [(v / 255.0) / 12.92 if v / 255.0 <= 0.04045 else ((v / 255.0 + 0.055) / 1.055) ** 2.4 for v in c[:3]]
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
    hi, lo = sorted((luminance(a), luminance(b)), reverse=True)
    return (hi + 0.05) / (lo + 0.05)


def hex_color(color: RGB) -> str:
    """``"#1e88e5"``: an RGB colour as matplotlib and HTML write it."""
    return "#" + "".join(f"{int(c):02x}" for c in color[:3])


# --- labels --------------------------------------------------------------------------------------
LABELS_ERRORS = "errors"   # misses and false positives only (the default)
LABELS_ALL = "all"         # every detection, tile and plane
LABELS_NONE = "none"
LABEL_MODES = (LABELS_ERRORS, LABELS_ALL, LABELS_NONE)

SHORT_CLASS_NAMES: dict[str, str] = {
    "explosive": "explosive",
    "flammable": "flammable",
    "non-flammable-gas": "gas",
    "inhalation-hazard": "inhalation",
    "flammable-solid": "flam. solid",
    "spontaneously-combustible": "spont. comb.",
    "dangerous-when-wet": "when wet",
    "oxidizer": "oxidizer",
    "organic-peroxide": "peroxide",
    "poison": "poison",
    "infectious-substance": "infectious",
    "radioactive": "radioactive",
    "corrosive": "corrosive",
}


def short_class(name: str) -> str:
    """A placard class name short enough for a label (at most 12 characters)."""
    return SHORT_CLASS_NAMES.get(name, name if len(name) <= 12 else name[:11] + ".")


def class_names(categories: Mapping[int, Any] | None = None) -> dict[int, str]:
    """Category id -> name, from ``categories`` whose values are names or ``(name, artwork)`` pairs
    (as in ``dataset.CATEGORIES``); None gives the dataset's classes."""
    if categories is None:
        categories = CLASS_NAMES
    return {int(c): (v if isinstance(v, str) else v[0]) for c, v in categories.items()}


def class_label(names: Mapping[int, str], cid: int) -> str:
    return short_class(names.get(int(cid), str(int(cid))))


def detection_label(names: Mapping[int, str], cid: int, score: float) -> str:
    """``"flammable .87"``: the short class and the score."""
    return f"{class_label(names, cid)} {score:.2f}".replace(" 0.", " .")


def missed_label(names: Mapping[int, str], cid: int, cause: str | None) -> str:
    """``"flammable missed: no plane"``; ``cause`` from :mod:`hazviz.detect.diagnose`."""
    base = f"{class_label(names, cid)} missed"
    # "found" means a detection overlaps it by IoU >= 0.5 but the matcher gave that detection to
    # another sign: the cross-tile merge left too few boxes
    if cause == "found":
        cause = "merge"
    return f"{base}: {cause}" if cause else base


# what a plane's label says for each reason it is not kept
PLANE_REJECTION_WORDS: dict[PlaneRejection, str] = {
    PlaneRejection.GROUND: "ground",
    PlaneRejection.BLANK: "blank",
    PlaneRejection.BUDGET: "over budget",
}


def not_kept_reason(rejection: PlaneRejection) -> str:
    """The words for why a plane is not kept: ``"ground"``, ``"blank"``, ``"over budget"``."""
    return PLANE_REJECTION_WORDS.get(rejection, str(rejection))


def plane_verdict(plane: Any) -> str:
    """Whether a :class:`~hazviz.geometry.planes.Plane` is kept, and why: ``"kept: yield 812"``
    (``"kept: within the budget"`` when its yield was not measured, ``"kept"`` without an image to
    judge it by), ``"not kept: blank"``, ``"not kept: over budget"``, ``"not kept: ground"``."""
    if plane.rejected is not None:
        return f"not kept: {not_kept_reason(plane.rejected)}"
    expected = plane.expected_yield
    if expected is None:
        return "kept"
    if expected.structure is None:
        return "kept: within the budget"
    return f"kept: yield {expected.score:.0f}"


def plane_label(plane: Any, k: int) -> str:
    """``"plane 3 kept: yield 812"``: plane ``k`` of its PlaneSet (the index of its
    :meth:`~hazviz.geometry.planes.PlaneSet.selection` line) and its verdict."""
    return f"plane {k} {plane_verdict(plane)}"


def selection_markdown(planes: Any) -> str:
    """A PlaneSet's :meth:`~hazviz.geometry.planes.PlaneSet.selection` as a markdown list, one
    candidate per item (kept, or why not); the frame's reason when it has no plane at all."""
    lines = planes.selection()
    if not lines:
        return f"- no plane: {planes.reason or 'none found'}\n"
    return "".join(f"- {line}\n" for line in lines)


def show_label(is_error: bool, mode: str) -> bool:
    """Whether a label is drawn under label ``mode``: errors (misses, FPs) by default, all on demand."""
    if mode not in LABEL_MODES:
        raise ValueError(f"labels: {mode!r} is not one of {', '.join(LABEL_MODES)}")
    return mode == LABELS_ALL or (mode == LABELS_ERRORS and is_error)


# --- per-frame colours ---------------------------------------------------------------------------
def plane_identity(plane: int, ids: Sequence[int] | None = None) -> int:
    """Plane index ``plane``'s identity: ``ids[plane]`` (one per plane of the frame), else the index."""
    return int(ids[plane]) if ids is not None and plane < len(ids) else int(plane)


def view_color(result: Any, view: int, ids: Sequence[int] | None = None) -> RGB:
    """The colour of virtual view ``view`` of a FrameResult: its plane's (``ids``: the frame's plane identities)."""
    return plane_color(plane_identity(result.views[view].plane, ids))


def tile_colors(result: Any, tiles: Any | None = None, ids: Sequence[int] | None = None) -> list[RGB]:
    """One colour per tile (default: every tile of the result): its view's plane's."""
    tiles = result.tiles.tiles if tiles is None else tiles
    return [view_color(result, t.view, ids) for t in tiles]


def cloud_plane_color(plane: Any, k: int, ids: Sequence[int] | None = None) -> RGB:
    """Plane k's colour in the cloud: its own when kept, else the neutral grey of a plane not kept."""
    return REJECTED if plane.rejected else plane_color(plane_identity(k, ids))
