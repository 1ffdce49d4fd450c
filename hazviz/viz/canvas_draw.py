"""Drawing on images in the visual language of :mod:`hazviz.viz.style`, for every viewer: labels
on dark chips placed without overlap, count badges, outcome outlines in their draw order.

The rerun recording draws its labels and badges with these onto a transparent overlay of the
image (rerun's own labels are small and sit on a pale chip); ``hazviz export`` and the panel's
tile preview draw onto the frame itself. Text is set in DejaVu Sans Bold (shipped with
matplotlib), which has the arrows and dots the labels use.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from hazviz.detect.boxes import box_corners
from hazviz.pipeline import FrameResult
from hazviz.viz import style
from hazviz.viz.outcomes import Judged, Outcomes, SignLabel, detection_outlines, sign_labels

CHIP_ALPHA = 235  # a chip's opacity on a transparent overlay: dark enough for any board behind it
Rect = tuple[int, int, int, int]  # x0, y0, x1, y1 in image px


def rgb(color) -> tuple[int, int, int]:
    """A colour as the int triple OpenCV draws with."""
    return int(color[0]), int(color[1]), int(color[2])


@lru_cache(maxsize=32)
def _font(px: int):
    # DejaVu Sans Bold from matplotlib where the plots extra is installed; else Pillow's own
    # scalable font (Pillow comes with rerun), so a core install draws the same labels
    from PIL import ImageFont

    try:
        import matplotlib
    except ImportError:
        return ImageFont.load_default(size=px)
    return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans-Bold.ttf"), px)


def _pad(px: int) -> int:
    return max(2, px // 4)


def text_size(text: str, px: int) -> tuple[int, int]:
    """(width, height) of the chip :func:`draw_text` draws for ``text`` at a cap height of about ``px``."""
    left, _, right, _ = _font(px).getbbox(text)
    pad = _pad(px)
    return int(right - left) + 2 * pad, int(round(px * 1.25)) + 2 * pad


def draw_text(img: np.ndarray, text: str, xy: tuple[float, float], color, px: int = 14,
              bar: style.RGB | None = None) -> Rect:
    """Draw ``text`` on one line in ``color`` on a dark chip with its top-left at ``xy``, in place.

    ``img`` is (H, W, 3) RGB or (H, W, 4) RGBA (a transparent overlay: the chip is nearly opaque).
    ``bar`` adds a stripe of that colour on the chip's left (a method's colour on its badge).
    Returns the chip's rectangle, clipped to the image."""
    chip = _chip(text, rgb(color), int(px), None if bar is None else rgb(bar), img.shape[2])
    h, w = chip.shape[:2]
    H, W = img.shape[:2]
    x, y = int(xy[0]), int(xy[1])
    x0, y0, x1, y1 = max(0, x), max(0, y), min(W, x + w), min(H, y + h)
    if x1 <= x0 or y1 <= y0:
        return (x0, y0, x0, y0)
    img[y0:y1, x0:x1] = chip[y0 - y:y1 - y, x0 - x:x1 - x]
    return (x0, y0, x1, y1)


@lru_cache(maxsize=512)
def _chip(text: str, color: tuple[int, int, int], px: int, bar: tuple[int, int, int] | None,
          channels: int) -> np.ndarray:
    """(h, w, channels) uint8, read-only: the chip :func:`draw_text` draws, which covers whatever
    lies under it, so it is drawn once per text, colour and size (labels and badges repeat from
    frame to frame)."""
    from PIL import Image, ImageDraw

    w, h = text_size(text, px)
    stripe = max(3, px // 3) if bar is not None else 0
    w += stripe
    chip = np.zeros((h, w, channels), np.uint8)
    chip[..., :3] = style.LABEL_BACKGROUND
    if channels == 4:
        chip[..., 3] = CHIP_ALPHA
    if bar is not None:
        chip[:, :stripe, :3] = bar
    pil = Image.fromarray(chip)
    font = _font(px)
    left, top, _, _ = font.getbbox(text)
    pad = _pad(px)
    fill = (*color, 255) if channels == 4 else color
    # centre the text's ink between the chip's top and bottom
    _, ink_top, _, ink_bottom = font.getbbox("Hg")
    dy = (h - (ink_bottom - ink_top)) / 2 - ink_top
    ImageDraw.Draw(pil).text((stripe + pad - left, dy), text, font=font, fill=fill)
    out = np.asarray(pil).copy()
    out.flags.writeable = False
    return out


def rects_overlap(a: Rect, b: Rect) -> bool:
    return not (a[2] <= b[0] or a[0] >= b[2] or a[3] <= b[1] or a[1] >= b[3])


class Labels:
    """Single-line labels placed without overlap, each beside its own box: above, below, right or
    left of it (then a little further out), left out when every place is taken or would cover
    another label."""

    def __init__(self, img: np.ndarray, px: int, blocked: Sequence[Rect] = (), within: Sequence[float] | None = None):
        self.img, self.px = img, int(px)
        self.placed: list[Rect] = list(blocked)
        H, W = img.shape[:2]
        # the part of the image on screen: a label is kept inside it
        self.within = (0, 0, W, H) if within is None else tuple(int(round(v)) for v in within)

    def _free(self, r: Rect) -> bool:
        return all(not rects_overlap(r, p) for p in self.placed)

    def place(self, text: str, box: np.ndarray) -> Rect | None:
        """Where ``text`` goes beside ``box`` (x0, y0, x1, y1 in ``img`` px), taken from now on; None when no room."""
        w, h = text_size(text, self.px)
        x0, y0, x1, y1 = (float(v) for v in box)
        lx, ly, ux, uy = self.within
        gap = 2
        for shift in (0, h, 2 * h):
            for x, y in ((x0, y0 - h - gap - shift), (x0, y1 + gap + shift), (x1 + gap, y0 + shift),
                         (x0 - w - gap, y0 + shift)):
                x, y = int(np.clip(x, lx, max(lx, ux - w))), int(np.clip(y, ly, max(ly, uy - h)))
                r = (x, y, x + w, y + h)
                if self._free(r):
                    self.placed.append(r)
                    return r
        return None

    def add(self, text: str, box: np.ndarray, color) -> Rect | None:
        """Place ``text`` next to ``box`` and draw it in ``color``; None when there is no room."""
        r = self.place(text, box)
        if r is not None:
            draw_text(self.img, text, r[:2], color, self.px)
        return r


def polyline(img: np.ndarray, pts: np.ndarray, color, thickness: int) -> None:
    """Draw the closed (P, 2) polygon ``pts`` on ``img``; nothing when a point is not finite."""
    pts = np.asarray(pts, np.float64).reshape(-1, 2)
    if len(pts) and np.isfinite(pts).all():
        cv2.polylines(img, [np.round(pts).astype(np.int32)], True, rgb(color), thickness, cv2.LINE_AA)


def box_outline(box) -> np.ndarray:
    """(4,) ``x0, y0, x1, y1`` -> (4, 2) float64 corners TL, TR, BR, BL."""
    return box_corners(np.asarray(box, np.float64).reshape(1, 4), np.float64)[0]


def grow(outline: np.ndarray, by: float) -> np.ndarray:
    """(P, 2) a convex outline pushed ``by`` px outward from its centre (a false positive drawn
    just outside the hit on the same sign, so neither hides the other)."""
    o = np.asarray(outline, np.float64).reshape(-1, 2)
    c = o.mean(0)
    v = o - c
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return o + v / np.maximum(n, 1e-9) * by * np.sqrt(2)


def label_px(height: float, fraction: float = 0.04, least: int = 11) -> int:
    """The text size for labels on a picture ``height`` px high (``fraction`` of it, at least ``least``)."""
    return max(least, int(round(height * fraction)))


BADGE_FRACTION = 0.065  # a count badge's text height, of the height shown: readable from the back of a room


def draw_badge(img: np.ndarray, text: str, region: np.ndarray, color: style.RGB) -> Rect:
    """The count badge (``"ours 12 / 13 · 1 FP"``) at the top-left of ``region`` (x0, y0, x1, y1,
    the part of ``img`` on screen), its text :data:`BADGE_FRACTION` of the region's height."""
    x0, y0, x1, y1 = (float(v) for v in region)
    px = label_px(y1 - y0, BADGE_FRACTION, 14)
    margin = max(4, px // 3)
    return draw_text(img, text, (x0 + margin, y0 + margin), style.TEXT, px, bar=color)


def false_positive_outlines(judged: Judged, outlines: np.ndarray, by: float) -> np.ndarray:
    """(D, P, 2) ``outlines`` with each false positive on a sign that also has a hit grown by ``by`` px."""
    out = np.asarray(outlines, np.float64).copy()
    hit_signs = {int(g) for g, tp in zip(judged.match.gt_of, judged.match.tp) if tp}
    for i in np.flatnonzero(~judged.match.tp):
        if int(judged.classified.gt_of[i]) in hit_signs:
            out[i] = grow(out[i], by)
    return out


def draw_judged(img: np.ndarray, judged: Judged, outcomes: Outcomes, result: FrameResult,
                names: Mapping[int, str], to_img: np.ndarray, labels: str = style.LABELS_ERRORS,
                quads: bool = False, causes: Mapping[int, str] | None = None, px: int | None = None,
                outlines: bool = True, blocked: Sequence[Rect] = (),
                within: Sequence[float] | None = None) -> list[tuple[SignLabel, Rect]]:
    """Draw one method's outcomes on ``img``: hits (green), then false positives (red) above them,
    then misses (yellow) above both, then their labels (:func:`~hazviz.viz.outcomes.sign_labels`),
    which no outline covers.

    Args:
        to_img: (3, 3) affine original px -> ``img`` px.
        causes: the rectified pipeline's miss diagnosis: a miss is labelled only where it is known.
        px: label text size (default from ``img``'s height).
        outlines: False draws the labels only (an overlay over outlines drawn by the viewer).
        blocked: rectangles no label may cover (a badge).
        within: (x0, y0, x1, y1) in ``img`` px that every label stays inside (default the image).

    Returns:
        each label drawn with its chip's rectangle in ``img`` px.
    """
    frame = result.frame
    s = float(to_img[0, 0])
    t = max(2, int(round(2.5 * s)))

    def mapped(pts: np.ndarray) -> np.ndarray:
        return np.asarray(pts, np.float64) * s + to_img[:2, 2]

    if outlines:
        shapes = detection_outlines(judged, quads)
        if outcomes.has_gt and len(shapes):
            shapes = false_positive_outlines(judged, shapes, 2.0 * t / max(s, 1e-9))
            for i in np.argsort(~judged.match.tp, kind="stable"):  # hits first: false positives on top
                polyline(img, mapped(shapes[i]), style.HIT if judged.match.tp[i] else style.FALSE_POSITIVE, t)
        else:
            for shape in shapes:
                polyline(img, mapped(shape), style.DETECTION, t)
        if outcomes.has_gt:
            for k in np.flatnonzero(judged.missed):
                polyline(img, mapped(box_outline(frame.gt_boxes[k])), style.MISSED, t)
    placer = Labels(img, px or label_px(img.shape[0], 0.035), blocked, within)
    drawn = []
    for label in sign_labels(judged, outcomes, result, names, labels, causes, quads):
        box = np.concatenate([mapped(label.box[:2]), mapped(label.box[2:])])
        r = placer.add(label.text, box, label.color)
        if r is not None:
            drawn.append((label, r))
    return drawn
