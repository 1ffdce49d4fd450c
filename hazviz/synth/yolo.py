"""The detector's training set: canonical 320x320 crops in YOLO format.

Each crop is rendered directly by a virtual pinhole camera looking straight at a fronto-parallel
board, with the focal length chosen so that the crop's main sign is 60-200 px wide (log-uniform,
geometric mean ~110 px) and its principal point chosen to put that sign anywhere in the crop. A
fronto-parallel plane maps to the image by a similarity, so the crops carry **no perspective
distortion**: that is the method's premise (the rectifier removes it, the detector never learns it).
Augmentation is photometric and resolution-only: exposure, white balance, gamma, blur, anisotropic
resampling (what a rectifying warp does to an oblique sign's pixels), sensor noise, JPEG. The main
classes cycle through a shuffled order, so the classes are balanced.

A share of the crops (``photo_share``, 0 by default) gets a real photograph
(:mod:`hazviz.synth.photos`) behind the signs: half of them keep the rendered board and see the
photograph around it, half have the signs printed straight onto the photograph. The choice comes
from a random stream of its own, so the rest of every crop (scene, render, augmentation) is the
same with or without it, and so are its labels.

Layout::

    yolo/images/{train,val}/000000.jpg
    yolo/labels/{train,val}/000000.txt   # "class cx cy w h" normalised, class = category_id - 1
    yolo/data.yaml                       # names in category-id order
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hazviz.data.frame import CATEGORIES
from hazviz.synth.protocols import CATEGORY_IDS, ground_truth, frame_seed
from hazviz.synth.render import render
from hazviz.synth.photos import TRAIN_PHOTOS, cached_photo, photo_patch
from hazviz.synth.scene import (POSITIONS, SIGN_SIZE_M, Camera, Scene, board_plane, floor_plane, layout_signs,
                                rotation, wall_plane)
from hazviz.synth.textures import BACKGROUNDS
from hazviz.synth.writer import encode_jpeg, parallel_map

CROP = 320
BOX_RANGE = (60.0, 200.0)
NEGATIVE_SHARE = 0.04
SPLIT_SALT = {"train": 1, "val": 2}
PHOTO_SALT = 1  # the stream that picks the photo-background crops, apart from the scene's


@dataclass(frozen=True)
class CropJob:
    root: str
    split: str
    index: int
    seed: int
    category_id: int  # 0 = a negative crop (board or room, no sign placed in view)
    photo: str = ""  # a TRAIN_PHOTOS name: the crop's background is this photograph ("" = rendered only)


def crop_jobs(root: Path, split: str, count: int, seed: int, photo_share: float = 0.0) -> list[CropJob]:
    """Class-balanced jobs: every 13 consecutive positive crops hold each class once as main sign.

    ``photo_share``: the probability that a crop gets a real-photo background (:func:`photo_backdrop`).
    """
    if not 0 <= photo_share <= 1:
        raise ValueError(f"photo_share must be in [0, 1], got {photo_share}")
    order_rng = np.random.default_rng(np.random.SeedSequence([int(seed), SPLIT_SALT[split], 0]))
    photo_rng = np.random.default_rng(np.random.SeedSequence([int(seed), SPLIT_SALT[split], PHOTO_SALT]))
    jobs, cycle = [], []
    for i in range(count):
        s = frame_seed(seed * 1000 + SPLIT_SALT[split], i)
        with_photo, which = photo_rng.random() < photo_share, int(photo_rng.integers(len(TRAIN_PHOTOS)))
        photo = TRAIN_PHOTOS[which] if with_photo else ""
        if np.random.default_rng(s).random() < NEGATIVE_SHARE:
            jobs.append(CropJob(str(root), split, i, s, 0, photo))
            continue
        if not cycle:
            cycle = list(order_rng.permutation(CATEGORY_IDS))
        jobs.append(CropJob(str(root), split, i, s, int(cycle.pop()), photo))
    return jobs


def crop_scene(job: CropJob, rng: np.random.Generator) -> Scene:
    """A fronto-parallel board and a 320x320 camera framing the main sign at its sampled size."""
    rng.random()  # the draw that decided negative/positive in crop_jobs
    box = float(np.exp(rng.uniform(*np.log(BOX_RANGE))))
    z = rng.uniform(0.8, 1.5)
    main = job.category_id or int(rng.choice(CATEGORY_IDS))
    # small signs mostly alone: a 13-sign board at 60 px puts ~10 small boxes in one crop, which would
    # skew the per-box size distribution far below the main sign's log-uniform one
    share_all13 = float(np.clip(np.log(box / BOX_RANGE[0]) / np.log(BOX_RANGE[1] / BOX_RANGE[0]), 0.15, 0.85))
    if rng.random() < share_all13:
        others = [c for c in rng.permutation(CATEGORY_IDS) if c != main]
        slot = int(rng.integers(13))
        ids = others[:slot] + [main] + others[slot:]
        layout = "all13"
    else:
        slot, ids, layout = 0, [main], f"single-{POSITIONS[int(rng.integers(5))]}"
    size, signs = layout_signs(layout, ids, rng)
    roll = rng.uniform(-6, 6)
    R = rotation(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), roll)
    board = board_plane(size, np.array([0.0, 0.0, z]), R, str(rng.choice(BACKGROUNDS)))
    # a rolled diamond's box is wider than tip to tip by |cos| + |sin|
    spread = abs(np.cos(np.radians(roll))) + abs(np.sin(np.radians(roll)))
    f = box * z / (SIGN_SIZE_M * spread)
    target = board.points(np.array([signs[slot].center]))[0]
    if job.category_id == 0:  # aim at a board corner or beside the board: no sign in the middle
        corner = board.corners()[int(rng.integers(4))]
        target = corner + rng.uniform(-0.1, 0.1, 3) * np.array([1, 1, 0])
    half = box / 2 + 2
    px = rng.uniform(min(half, CROP / 2), max(CROP - half, CROP / 2), 2)
    K = np.array([[f, 0, px[0] - f * target[0] / target[2]], [0, f, px[1] - f * target[1] / target[2]], [0, 0, 1]])
    tilt = rotation(0, rng.uniform(-3, 3), 0)
    floor = floor_plane(board, rng, tilt) if rng.random() < 0.15 else None
    wall = wall_plane(board, rng) if rng.random() < 0.3 else None
    return Scene(Camera(CROP, CROP, K), board, signs, floor, wall, {"layout": layout})


def augment(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Photometric and resolution augmentation of a (320, 320, 3) uint8 crop; never geometric."""
    x = rgb.astype(np.float32) / 255.0
    x = np.clip(x, 0, 1) ** rng.uniform(0.8, 1.25)
    x = (x - 0.5) * rng.uniform(0.8, 1.2) + 0.5 + rng.uniform(-0.08, 0.08)
    if rng.random() < 0.25:  # resolution loss along one axis, as an oblique sign has after rectification
        factor = rng.uniform(1.3, 2.6)
        h, w = x.shape[:2]
        size = (int(w / factor), h) if rng.random() < 0.5 else (w, int(h / factor))
        x = cv2.resize(cv2.resize(x, size, interpolation=cv2.INTER_AREA), (w, h), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.1))
    if rng.random() < 0.5:
        x = x + rng.uniform(0.005, 0.025) * rng.standard_normal(x.shape, dtype=np.float32)
    return np.clip(x * 255 + 0.5, 0, 255).astype(np.uint8)


def photo_backdrop(job: CropJob) -> tuple[np.ndarray, bool]:
    """The photograph behind a photo-background crop: a (CROP, CROP, 3) float32 sRGB patch of
    ``job.photo``, and whether the signs are printed straight onto it (True) or the rendered board
    stays, with the photograph around it (False). Its own random stream: the crop's other draws
    do not change."""
    rng = np.random.default_rng(np.random.SeedSequence([job.seed, PHOTO_SALT]))
    onto_photo = bool(rng.random() < 0.5)
    return photo_patch(cached_photo(job.photo), rng, CROP), onto_photo


def with_photo_background(rendered, backdrop: np.ndarray, onto_photo: bool) -> np.ndarray:
    """The rendered crop's colour with ``backdrop`` ((H, W, 3) float32 in [0, 1]) in place of
    everything but its signs (``onto_photo``) or of everything off the board.

    Args:
        rendered: a :class:`hazviz.synth.render.Rendered` made ``with_labels``.
    Returns:
        (H, W, 3) uint8.
    """
    if onto_photo:  # the label mask is aliased: soften its edge as the print's own anti-aliasing would be
        keep = cv2.GaussianBlur((rendered.labels > 0).astype(np.float32), (0, 0), 0.6)
    else:
        keep = rendered.board_alpha
    keep = keep[..., None]
    out = keep * (rendered.rgb.astype(np.float32) / 255) + (1 - keep) * backdrop
    return np.clip(out * 255 + 0.5, 0, 255).astype(np.uint8)


def write_crop(job: CropJob) -> list[tuple[int, float]]:
    """Render, augment and write one crop with its label file; returns (category_id, box width) pairs."""
    rng = np.random.default_rng(job.seed)
    scene = crop_scene(job, rng)
    rendered = render(scene, rng, with_labels=bool(job.photo))
    rgb = rendered.rgb
    if job.photo:
        rgb = with_photo_background(rendered, *photo_backdrop(job))
    rgb = augment(rgb, rng)
    anns = ground_truth(scene)
    root = Path(job.root)
    stem = f"{job.index:06d}"
    (root / "images" / job.split / f"{stem}.jpg").write_bytes(encode_jpeg(rgb, int(rng.integers(65, 96))))
    lines = []
    for a in anns:
        x, y, w, h = a["bbox"]
        lines.append(f"{a['category_id'] - 1} {(x + w / 2) / CROP:.6f} {(y + h / 2) / CROP:.6f} {w / CROP:.6f} {h / CROP:.6f}")
    (root / "labels" / job.split / f"{stem}.txt").write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return [(a["category_id"], a["bbox"][2]) for a in anns]


def data_yaml(root: Path) -> str:
    names = "".join(f"  {cid - 1}: {name}\n" for cid, (name, _) in CATEGORIES.items())
    return (f"# hazviz canonical crops ({CROP}x{CROP}); class index = category_id - 1\n"
            f"path: {root.resolve()}\ntrain: images/train\nval: images/val\nnc: {len(CATEGORIES)}\nnames:\n{names}")


def write_yolo(root: Path, train: int, val: int, seed: int, workers: int, final_root: Path | None = None,
               photo_share: float = 0.0) -> dict:
    """Write the YOLO export under ``root``; returns statistics (per-class counts, box widths).

    ``final_root``: where ``root`` will live once its dataset is complete (``data.yaml`` names it).
    ``photo_share``: the share of crops, in both splits, with a real-photo background.
    """
    root = Path(root)
    stats: dict = {"crop": CROP, "photo_share": photo_share}
    for split, count in (("train", train), ("val", val)):
        (root / "images" / split).mkdir(parents=True, exist_ok=True)
        (root / "labels" / split).mkdir(parents=True, exist_ok=True)
        jobs = crop_jobs(root, split, count, seed, photo_share)
        results = parallel_map(write_crop, jobs, workers, count, f"yolo {split}")
        boxes = [b for r in results for b in r]
        widths = np.array([w for _, w in boxes]) if boxes else np.zeros(0)
        stats[split] = {"crops": count, "boxes": len(boxes),
                        "negatives": sum(1 for r in results if not r),
                        "photo_backgrounds": sum(1 for j in jobs if j.photo),
                        "per_class": {CATEGORIES[c][0]: sum(1 for k, _ in boxes if k == c) for c in CATEGORIES},
                        "box_width_px": {q: round(float(np.quantile(widths, p)), 1) for q, p in
                                         (("p5", 0.05), ("median", 0.5), ("p95", 0.95))} if len(widths) else {}}
    (root / "data.yaml").write_text(data_yaml(final_root or root), encoding="utf-8")
    (root / "stats.json").write_text(json.dumps(stats, indent=1) + "\n", encoding="utf-8")
    return stats
