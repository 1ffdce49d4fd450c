"""A contact sheet of a dataset: colour with its ground truth next to the colourised depth.

    python -m hazviz.synth.contact hazviz/samples/hazmat_sample examples/assets/contact_sheet.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from hazviz.data.sources.folder import Dataset


def colourise_depth(depth_m: np.ndarray, near: float = 0.5, far: float = 4.0) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8 RGB, turbo from near (blue) to far (red), as the rerun
    recording's depth view; 0 (no data) is black."""
    t = np.clip((depth_m - near) / (far - near), 0, 1)
    bgr = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    bgr[depth_m <= 0] = 0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def pick_frames(ds: Dataset, angles: tuple[int, ...]) -> list[int]:
    """One frame per requested angle, preferring variety of layout, background and floor/wall."""
    chosen: list[int] = []
    seen: set[tuple] = set()
    for angle in angles:
        candidates = [i for i in range(len(ds)) if ds.image_meta(i).get("angle_deg") == angle and i not in chosen]
        if not candidates:
            continue
        def novelty(i: int) -> int:
            m = ds.image_meta(i)
            return -sum(k in seen for k in (("layout", m.get("layout") == "all13"), ("bg", m.get("background")),
                                            ("wall", m.get("wall")), ("floor", m.get("floor"))))
        best = max(candidates, key=novelty)
        m = ds.image_meta(best)
        seen |= {("layout", m.get("layout") == "all13"), ("bg", m.get("background")), ("wall", m.get("wall")), ("floor", m.get("floor"))}
        chosen.append(best)
    return chosen


def contact_sheet(root: Path, out: Path, angles: tuple[int, ...] = (-75, -45, 0, 30, 60), width: int = 560) -> Path:
    """Write a PNG with one row per frame: colour + GT outlines | colourised depth."""
    ds = Dataset(root)
    rows = []
    for i in pick_frames(ds, angles):
        f = ds[i]
        rgb = f.rgb.copy()
        for poly in f.gt_polygons:
            if len(poly):
                cv2.polylines(rgb, [np.round(poly).astype(np.int32)], True, (0, 255, 0), 1, cv2.LINE_AA)
        h = int(round(rgb.shape[0] * width / rgb.shape[1]))
        left = cv2.resize(rgb, (width, h), interpolation=cv2.INTER_AREA)
        right = cv2.resize(colourise_depth(f.depth), (width, h), interpolation=cv2.INTER_NEAREST)
        m = f.meta
        extras = "+".join(k for k in ("floor", "wall") if m.get(k)) or "board only"
        text = f"yaw {m.get('angle_deg')} deg, {m.get('distance_m')} m, {m.get('layout')}, {m.get('background')}, {extras}"
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        left[:th + 12, :tw + 12] //= 3  # a dark plate keeps the caption legible on any background
        cv2.putText(left, text, (6, th + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.hstack([left, np.full((h, 4, 3), 255, np.uint8), right]))
    sheet = np.vstack([np.vstack([r, np.full((4, r.shape[1], 3), 255, np.uint8)]) for r in rows])
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    p.add_argument("dataset", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--angles", type=int, nargs="+", default=[-75, -45, 0, 30, 60])
    a = p.parse_args()
    print(contact_sheet(a.dataset, a.out, tuple(a.angles)))
