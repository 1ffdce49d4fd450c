"""The two capture protocols and the per-frame ground truth.

* ``paper``: the test protocol of Cai, Hou et al. (SSRR 2020): yaw in +-75, +-60, +-45, +-30, 0 degrees
  x distance 1.25, 1.50, 1.75 m, small pitch/roll jitter and a lateral offset; 130 single-sign and 230
  13-sign frames in the full 360-frame set; floor and back wall in a good share of frames.
* ``canonical``: fronto-parallel boards at 0.8-1.5 m (the paper's training distances), small jitter.
* ``wild``: the scenes the paper's protocol leaves out (walls, corners, far planes, a pitched or
  rolled camera, occluders, bad light, a wide-angle camera), one ``condition`` per frame
  (:mod:`hazviz.synth.wild`).

A frame is fully determined by its :class:`FrameSpec` (the design cell) and its seed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hazviz.synth.scene import (POSITIONS, Scene, board_plane, d435, floor_plane, layout_signs,
                                rotation, sign_annotation, sign_tips_image, visible_fraction, wall_plane,
                                MIN_VISIBLE)
from hazviz.synth.textures import BACKGROUNDS

PROTOCOLS = ("paper", "canonical", "wild", "composite")  # composite: placards pasted onto a recording (the composite package)
PAPER_ANGLES = (-75, -60, -45, -30, 0, 30, 45, 60, 75)
PAPER_DISTANCES = (1.25, 1.50, 1.75)
PAPER_SINGLE_SHARE = 130 / 360
PAPER_BACKGROUNDS = ("plain", "plywood")
DEFAULT_FRAMES = {"paper": 360, "canonical": 100, "wild": 200}
CATEGORY_IDS = list(range(1, 14))


@dataclass(frozen=True)
class FrameSpec:
    index: int
    seed: int
    protocol: str
    angle_deg: int
    distance_m: float
    background: str
    layout: str
    category_id: int  # the sign of a single-sign layout (0 for all13)
    condition: str = ""  # the wild protocol's scene condition (see hazviz.synth.wild.CONDITIONS)

    def meta(self) -> dict:
        d = asdict(self)
        if self.protocol == "wild":  # its angles and distances are drawn per frame, not design cells
            return {k: d[k] for k in ("condition", "background", "layout", "seed")}
        return {k: d[k] for k in ("angle_deg", "distance_m", "background", "layout", "seed")}


def frame_seed(seed: int, index: int) -> int:
    """The seed of frame ``index`` of a dataset generated with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def frame_specs(protocol: str, frames: int, seed: int, backgrounds: tuple[str, ...] | None = None) -> list[FrameSpec]:
    """The balanced design of a dataset.

    ``paper``: single-sign frames first (share 130/360), then 13-sign frames; the angle varies
    fastest and the distance shifts by one per sweep of the nine angles, so 27 consecutive cells
    cover every (angle, distance) pair and even 18 frames see all three distances; backgrounds
    alternate per sweep of the nine angles, so 54 cells cross angle, distance and background; positions and
    classes cycle. ``canonical``: half single-sign, half 13-sign, distances drawn per frame.
    """
    if protocol not in PROTOCOLS or protocol == "composite":
        raise ValueError(f"unknown protocol {protocol!r} for rendered frames; choose from {PROTOCOLS[:3]}")
    if frames < 1:
        raise ValueError(f"--count must be at least 1, got {frames}")
    bgs = tuple(backgrounds or (PAPER_BACKGROUNDS if protocol in ("paper", "wild") else BACKGROUNDS))
    unknown = [b for b in bgs if b not in BACKGROUNDS]
    if unknown:
        raise ValueError(f"unknown background {unknown[0]!r}; choose from {BACKGROUNDS}")
    specs = []
    if protocol == "paper":
        n_single = int(round(frames * PAPER_SINGLE_SHARE)) if frames > 1 else 1
        for i in range(frames):
            single = i < n_single
            j = i if single else i - n_single
            cell = j if single else j + n_single  # the 13-sign block continues the sweep of the single block
            angle = PAPER_ANGLES[cell % 9]
            dist = PAPER_DISTANCES[(cell + cell // 9) % 3]  # a sweep of 9 angles visits all distances
            bg = bgs[(cell // 9) % len(bgs)]  # one background per sweep: (angle, distance, bg) all cross
            layout = f"single-{POSITIONS[j % 5]}" if single else "all13"
            cid = CATEGORY_IDS[(j * 7) % 13] if single else 0  # stride 7 is coprime to 13 and to 5 positions
            specs.append(FrameSpec(i, frame_seed(seed, i), protocol, angle, dist, bg, layout, cid))
    elif protocol == "wild":
        from hazviz.synth.wild import CONDITIONS

        for i in range(frames):
            sweep = i // len(CONDITIONS)
            layout = "all13" if sweep % 2 else f"single-{POSITIONS[(sweep // 2) % 5]}"
            specs.append(FrameSpec(i, frame_seed(seed, i), protocol, 0, 0.0, bgs[sweep % len(bgs)], layout, 0,
                                   CONDITIONS[i % len(CONDITIONS)]))
    else:
        for i in range(frames):
            rng = np.random.default_rng(frame_seed(seed, i))
            single = i % 2 == 0
            layout = f"single-{POSITIONS[(i // 2) % 5]}" if single else "all13"
            cid = CATEGORY_IDS[(i // 2) % 13] if single else 0
            dist = round(float(rng.uniform(0.8, 1.5)), 2)
            specs.append(FrameSpec(i, frame_seed(seed, i), protocol, 0, dist, bgs[i % len(bgs)], layout, cid))
    return specs


def build_scene(spec: FrameSpec, rng: np.random.Generator, floor_wall_share: float | None = None) -> Scene:
    """The 3D scene of one frame: board pose from the protocol cell plus jitter, optional floor and wall."""
    ids = [spec.category_id] if spec.layout != "all13" else list(rng.permutation(CATEGORY_IDS))
    size, signs = layout_signs(spec.layout, ids, rng)
    if spec.protocol == "paper":
        yaw = spec.angle_deg + rng.uniform(-1.0, 1.0)
        R = rotation(yaw, rng.uniform(-5, 5), rng.uniform(-3, 3))
        center = np.array([rng.uniform(-0.10, 0.10), rng.uniform(-0.06, 0.06), spec.distance_m + rng.uniform(-0.02, 0.02)])
        share = 0.6 if floor_wall_share is None else floor_wall_share
    else:
        R = rotation(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-2, 2))
        center = np.array([rng.uniform(-0.06, 0.06), rng.uniform(-0.04, 0.04), spec.distance_m])
        share = 0.3 if floor_wall_share is None else floor_wall_share
    board = board_plane(size, center, R, spec.background)
    tilt = rotation(0, rng.uniform(-4, 4), rng.uniform(-2, 2))
    floor = floor_plane(board, rng, tilt) if rng.random() < share else None
    wall = wall_plane(board, rng) if rng.random() < share else None
    return Scene(d435(), board, signs, floor, wall, spec.meta())


def ground_truth(scene: Scene) -> list[dict]:
    """COCO-style annotations (without ids) of the signs at least half inside the image.

    Each: ``category_id``, ``bbox`` [x, y, w, h] = the axis-aligned box of the projected diamond tips
    clipped to the image, ``area`` (the clipped diamond's area) and ``segmentation`` [[tips clockwise
    from the top]].
    """
    W, H = scene.camera.width, scene.camera.height
    out = []
    for sign in scene.signs:
        tips = sign_tips_image(scene, sign)
        if visible_fraction(tips, W, H) < MIN_VISIBLE:
            continue
        out.append(sign_annotation(sign.category_id, tips, W, H))
    return out
