"""What a recording says in words: the method description and the talk layout's step texts.

A number in these texts that is a parameter's default is written as a placeholder, ``{tiles.tile_size}``
(or ``{tiles.overlap:%}`` for a fraction said as a percentage), and filled in from the parameter's
declaration (:func:`hazviz.params.spec_for`), so the text never goes stale when a default changes.
"""

from __future__ import annotations

import re
from importlib.resources import files

from hazviz.params import spec_for

_PLACEHOLDER = re.compile(r"\{(?P<key>[a-z_]+\.[a-z_]+)(?P<percent>:%)?\}")


def _default_text(match: re.Match) -> str:
    spec = spec_for(match["key"])
    if match["percent"]:
        return f"{spec.default * 100:g} %"
    return f"{spec.default:g} {spec.unit}" if spec.unit else f"{spec.default:g}"


def with_defaults(text: str) -> str:
    """``text`` with every ``{stage.name}`` placeholder replaced by that parameter's declared default
    and unit (``2 m``, ``256 px``); ``{stage.name:%}`` says a fraction as a percentage (``25 %``).

    Raises:
        ParamError: a placeholder names no declared parameter.
    """
    return _PLACEHOLDER.sub(_default_text, text)


def description() -> str:
    """The method description shipped as ``hazviz/viz/recording/description.md``, defaults filled in."""
    return with_defaults(files("hazviz.viz.recording").joinpath("description.md").read_text(encoding="utf-8"))


# The talk layout's steps: (tab title, two lines for the audience).
TALK_STEPS: tuple[tuple[str, str], ...] = tuple((title, with_defaults(text)) for title, text in (
    ("1 · RGB-D in", "One RGB-D frame: a colour image and a metric depth image from the same camera. "
                     "A detector trained on fronto-parallel signs sees the boards at a steep angle."),
    ("2 · cloud and planes", "The depth becomes a point cloud; RANSAC peels off candidate planes and keeps "
                             "up to {planes.max_planes} that promise the most signs, one colour each. "
                             "Grey: not kept (ground, blank or over budget)."),
    ("3 · virtual camera", "For each plane a virtual camera looks straight at it from {view.virtual_distance}, in "
                           "the plane's colour. The plane-induced homography maps the image into that camera."),
    ("4 · rectified view + tiles", "Left: the raw image of the plane. Right: the same plane rectified, signs at "
                                   "their canonical shape, covered with {tiles.tile_size} tiles at {tiles.overlap:%} "
                                   "overlap."),
    ("5 · detections on the tiles", "The canonical-view detector runs on every tile (white boxes), "
                                    "exactly as it was trained."),
    ("6 · result vs baseline", "The tile boxes are warped back and merged. Green: hit, red: false positive, "
                               "yellow: missed. Left the detector on the raw image, right ours."),
    ("7 · AP50 vs angle", "Over the benchmark: the baseline collapses beyond ±45°, the rectified pipeline "
                          "stays flat."),
))
