"""What a recording says in words: the method description and the talk layout's step texts,
built from each frame's own facts, and the talk's hits-per-angle plot.

A number in these texts that is a parameter's default is written as a placeholder, ``{tiles.tile_size}``
(or ``{tiles.overlap:%}`` for a fraction said as a percentage), and filled in from the parameter's
declaration (:func:`hazviz.params.spec_for`), so the text never goes stale when a default changes.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from importlib.resources import files
from typing import Any

import cv2
import numpy as np
import rerun as rr

from hazviz.params import spec_for
from hazviz.viz import style
from hazviz.viz.canvas_draw import draw_text
from hazviz.viz.outcomes import caption
from hazviz.viz.recording.paths import talk_step_path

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


# The talk layout's steps: (tab title, the step's text when a frame has no facts to tell).
TALK_STEPS: tuple[tuple[str, str], ...] = tuple((title, with_defaults(text)) for title, text in (
    ("1 · RGB-D in", "One RGB-D frame: a colour image and a metric depth image from the same camera."),
    ("2 · cloud and planes", "The depth becomes a point cloud; RANSAC peels off candidate planes and keeps "
                             "up to {planes.max_planes}, one colour each. Grey: not kept (ground, blank or over budget)."),
    ("3 · virtual camera", "For each plane a virtual camera looks straight at it from {view.virtual_distance}, in "
                           "the plane's colour."),
    ("4 · rectified view + tiles", "The plane rectified and covered with {tiles.tile_size} tiles at "
                                   "{tiles.overlap:%} overlap."),
    ("5 · detections on the tiles", "The canonical-view detector runs on every tile, exactly as it was trained."),
    ("6 · result vs baseline", "The tile boxes are warped back and merged. Green: hit, red: false positive, "
                               "yellow: missed."),
    ("7 · hits vs angle", "Found signs per board angle, the baseline against ours."),
))

TALK_PLOT_SIZE = (960, 540)  # px of the hits-per-angle plot the talk's last step shows without an eval plot


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def step_texts(result: Any, outcomes: Any) -> list[str]:
    """The texts of the talk's steps but the last for one frame, each built from the frame's own
    facts (its angle, its planes, its tiles, its counts), so a text never says what its picture
    does not show. The last step's is its plot's (:meth:`AngleTally.summary`)."""
    frame, params = result.frame, result.params
    angle = frame.meta.get("angle_deg")
    at = f" of a board at {float(angle):g}°" if angle is not None else ""
    w, h = frame.size
    planes = result.planes.planes
    kept = [p for p in planes if not p.rejected]
    not_kept = [style.not_kept_reason(p.rejected) for p in planes if p.rejected]
    why = f"; grey: {len(not_kept)} not kept ({', '.join(dict.fromkeys(not_kept))})" if not_kept else ""
    tiles = result.tiles.tiles
    first = [t for t in tiles if outcomes.view_order and t.view == outcomes.view_order[0]]
    with_dets = sum(1 for t in tiles if result.tile_detections is not None and len(result.tile_detections[t.id]))
    views = len(result.views)
    texts = [
        f"One RGB-D frame ({w}×{h}){at}: a colour image and a metric depth image from the same camera. "
        "A detector trained on fronto-parallel signs sees this board foreshortened.",
        f"The depth becomes {len(result.cloud):,} 3D points. RANSAC finds {_plural(len(planes), 'candidate plane')} "
        f"and keeps {len(kept)}, one colour each{why}.",
        f"{_plural(views, 'virtual camera')} look{'s' if views == 1 else ''} straight at "
        f"{'its plane' if views == 1 else 'their planes'} from {params.view.virtual_distance:g} m, each in its "
        "plane's colour. The plane-induced homography maps the image into that camera. No tiles yet.",
        f"Left: the raw image of the plane. Right: the same plane rectified, signs at their canonical shape, "
        f"covered by {_plural(len(first), 'tile')} of {params.tiles.tile_size} px at {params.tiles.overlap * 100:g} % "
        "overlap. Bright: one tile and its neighbour, sharing half their width.",
        f"The detector runs on each tile exactly as it was trained: {with_dets} of {_plural(len(tiles), 'tile')} "
        "hold a detection, shown here.",
        f"The tile boxes are warped back and merged: {caption(result, outcomes)}. "
        "Green: hit, red: false positive, yellow: missed. Left the detector on the raw image, right ours.",
    ]
    return texts


def log_talk(rec: rr.RecordingStream, result: Any, outcomes: Any, shown: dict[int, str] | None = None) -> None:
    """The talk's step texts for this frame (:func:`step_texts`), at :func:`~.paths.talk_step_path`;
    the last step's text belongs to its plot, logged with it (:func:`log_step_text`). ``shown``:
    step -> the text on screen, updated; a text already there is not logged again."""
    shown = {} if shown is None else shown
    for i, ((title, _), text) in enumerate(zip(TALK_STEPS[:-1], step_texts(result, outcomes))):
        if shown.get(i) != text:
            rec.log(talk_step_path(i), rr.TextDocument(f"**{title}**: {text}", media_type=rr.MediaType.MARKDOWN))
            shown[i] = text


def log_step_text(rec: rr.RecordingStream, step: int, text: str) -> None:
    """Step ``step``'s (0-based) text for the whole recording (static: it describes a plot of the run)."""
    rec.log(talk_step_path(step), rr.TextDocument(f"**{TALK_STEPS[step][0]}**: {text}",
                                                  media_type=rr.MediaType.MARKDOWN), static=True)


def angle_plot(angles: AngleTally, size: tuple[int, int] = TALK_PLOT_SIZE) -> np.ndarray:
    """(h, w, 3) RGB the share of signs found per board angle, baseline against ours, over the
    frames logged, in the methods' colours (drawn with OpenCV: no plotting library at record time)."""
    w, h = size
    img = np.full((h, w, 3), style.CAPTION_BACKGROUND, np.uint8)
    px = max(12, h // 30)
    left, right, top, bottom = 70, w - 30, 12 + 5 * px, h - 60
    draw_text(img, f"signs found per board angle: {_plural(angles.frames, 'frame')} of this recording",
              (left, 12), style.TEXT, px)
    xs = sorted(angles.angles)
    lo, hi = (min(xs), max(xs)) if xs else (-60.0, 60.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 10, hi + 10

    def to_px(a: float, v: float) -> tuple[int, int]:
        return (int(round(left + (a - lo) / (hi - lo) * (right - left))), int(round(bottom - v * (bottom - top))))

    for v in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = to_px(lo, v)[1]
        cv2.line(img, (left, y), (right, y), (70, 70, 78), 1)
        draw_text(img, f"{v:.0%}", (8, y - px), style.TEXT, px)
    for a in xs:
        x = to_px(a, 0)[0]
        draw_text(img, f"{a:g}°", (x - px, bottom + 8), style.TEXT, px)
    for method, color in (("baseline", style.BASELINE), ("ours", style.OURS)):
        pts = [to_px(a, angles.rate(method, a)) for a in xs if angles.rate(method, a) is not None]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, color, 3, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 7, color, -1, cv2.LINE_AA)
    y = 12 + 2 * px
    x = right - 300
    for method, color in (("baseline", style.BASELINE), ("ours", style.OURS)):
        cv2.circle(img, (x, y + px), 7, color, -1, cv2.LINE_AA)
        draw_text(img, method, (x + 14, y), style.TEXT, px)
        x += 150
    return img


@dataclass
class AngleTally:
    """Signs and hits per board angle (``frame.meta["angle_deg"]``) over the frames logged, per method."""

    signs: dict[float, int] = field(default_factory=dict)
    hits: dict[str, dict[float, int]] = field(default_factory=lambda: {"baseline": {}, "ours": {}})
    frames: int = 0

    @property
    def angles(self) -> list[float]:
        return sorted(self.signs)

    def add(self, result: Any, outcomes: Any) -> None:
        angle = result.frame.meta.get("angle_deg")
        if angle is None or not outcomes.has_gt or not outcomes.signs:
            return
        a = float(angle)
        self.frames += 1
        self.signs[a] = self.signs.get(a, 0) + outcomes.signs
        for method, judged in (("baseline", outcomes.baseline), ("ours", outcomes.ours)):
            if judged.ran:
                self.hits[method][a] = self.hits[method].get(a, 0) + judged.hits

    def rate(self, method: str, angle: float) -> float | None:
        """The share of signs ``method`` found at ``angle``; None where it did not run."""
        if angle not in self.hits[method]:
            return None
        return self.hits[method][angle] / self.signs[angle]

    def summary(self) -> str:
        """``"Over this recording's 4 frames: at 0° the baseline finds 100 % and ours 100 %; at 60° …"``."""
        parts = []
        for a in self.angles:
            b, o = self.rate("baseline", a), self.rate("ours", a)
            said = [f"the baseline {b:.0%}" if b is not None else "", f"ours {o:.0%}" if o is not None else ""]
            parts.append(f"at {a:g}° " + " and ".join(p for p in said if p))
        return (f"Signs found over this recording's {_plural(self.frames, 'frame')}: " + "; ".join(parts) +
                ". (hazviz eval measures AP50 over a benchmark; run --plot shows its plot here.)")
