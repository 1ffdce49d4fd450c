"""Planning the output frames, compositing each, and writing the dataset and its summary."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hazviz.data.frame import Frame
from hazviz.data.import_source import depth_units
from hazviz.data.sources import SourceRef, as_source
from hazviz.data.sources.folder import write_intrinsics
from hazviz.errors import DatasetError
from hazviz.synth.composite.appearance import paste_signs
from hazviz.synth.composite.placement import PLACARD_SIZE_M, place_signs
from hazviz.synth.composite.surfaces import SURFACES, FrameSurfaces, frame_surfaces, valid_depth
from hazviz.synth.protocols import CATEGORY_IDS, frame_seed
from hazviz.synth.scene import sign_annotation
from hazviz.synth.writer import coco_categories, encode_depth_png, parallel_map

PROTOCOL = "composite"
VARIANTS_PER_SOURCE_FRAME = 5  # the default frame count is this many per source frame
# The slot of frame i of source frame s is (i // n + s) % 5: each source frame gets two wall
# frames, two floor/table frames and one sign-free frame in every five variants.
SLOTS = ("vertical", "horizontal", "vertical", "horizontal", "none")
SIGNS_PER_FRAME = (1, 3)
ANGLE_BIN_DEG = 15
DISTANCE_BIN_M = 0.5


@dataclass(frozen=True)
class FramePlan:
    """One output frame: ``index`` (its stem and id - 1), the source frame it starts from, its slot."""

    index: int
    source_index: int
    slot: str
    seed: int


def frame_plans(count: int, sources: int, seed: int) -> list[FramePlan]:
    """The output frames: source frames round robin (evenly spread when ``count`` < ``sources``),
    each frame's :data:`SLOTS` entry shifted by its source frame, so every source frame gets every
    slot."""
    if count < 1:
        raise DatasetError(f"--count must be at least 1, got {count}")
    plans = []
    for i in range(count):
        s = i % sources if count >= sources else i * sources // count
        variant = i // sources if count >= sources else 0
        plans.append(FramePlan(i, s, SLOTS[(variant + s) % len(SLOTS)], frame_seed(seed, i)))
    return plans


@dataclass(frozen=True)
class SourceJob:
    """The output frames of one source frame (planes are found once per source frame)."""

    source: SourceRef
    source_index: int
    plans: tuple[FramePlan, ...]
    root: str


@dataclass(frozen=True)
class FrameResult:
    """What a worker wrote for one planned frame: its record and annotations, or why it was skipped."""

    plan: FramePlan
    record: dict[str, Any] | None
    annotations: list[dict[str, Any]]
    skipped: str | None = None
    depth_dropped: int = 0


def _bin(value: float, step: float) -> float:
    return round(round(value / step) * step, 3)


def carried_annotations(frame: Frame) -> list[dict[str, Any]]:
    """The source frame's own ground truth (COCO, ids filled later): it stays true after pasting."""
    W, H = frame.size
    out = []
    for box, cid, poly in zip(frame.gt_boxes, frame.gt_classes, frame.gt_polygons or [np.zeros((0, 2))] * len(frame.gt_boxes)):
        if len(poly) >= 3:
            out.append(sign_annotation(int(cid), np.asarray(poly, np.float64), W, H))
        else:
            x0, y0, x1, y1 = (float(c) for c in box)
            out.append({"category_id": int(cid), "bbox": [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)],
                        "area": round((x1 - x0) * (y1 - y0), 2), "iscrowd": 0})
    return out


def composite_frame(frame: Frame, surfaces: FrameSurfaces, plan: FramePlan) -> tuple[np.ndarray, dict[str, Any], list[dict[str, Any]]] | str:
    """Paste the signs of ``plan`` on ``frame``: (rgb (H, W, 3) uint8, record metadata, annotations),
    or the reason no sign fits."""
    rng = np.random.default_rng(plan.seed)
    carried = carried_annotations(frame)
    meta: dict[str, Any] = {"surface": "none", "source_frame": frame.stem, "seed": plan.seed}
    gravity = frame.gravity
    if gravity is not None:
        meta["gravity"] = [round(float(g), 6) for g in gravity]
    if plan.slot == "none":
        meta["signs"] = []
        return frame.rgb, meta, carried
    H, W = frame.depth.shape
    occupied = np.zeros((H, W), bool)
    for box in frame.gt_boxes:  # the source's own signs stay visible
        x0, y0, x1, y1 = np.round(box).astype(int)
        occupied[max(y0, 0):max(y1 + 1, 0), max(x0, 0):max(x1 + 1, 0)] = True
    count = int(rng.integers(SIGNS_PER_FRAME[0], SIGNS_PER_FRAME[1] + 1))
    first_class = (plan.index * 3) % len(CATEGORY_IDS)
    signs, kind = [], plan.slot
    for kind in (plan.slot, SURFACES[1 - SURFACES.index(plan.slot)]):
        signs = place_signs(frame, surfaces, kind, count, first_class, rng, occupied)
        if signs:
            break
    if not signs:
        found = ", ".join(f"{len(surfaces.of_kind(k))} {k}" for k in SURFACES)
        return f"no flat, fully measured spot for a {PLACARD_SIZE_M:g} m sign ({found} surfaces)"
    rgb = paste_signs(frame, signs, rng)
    first = signs[0]
    meta.update({"surface": kind, "angle_deg": _bin(first.angle_deg, ANGLE_BIN_DEG),
                 "distance_m": _bin(first.distance_m, DISTANCE_BIN_M), "signs": [s.record(kind) for s in signs]})
    meta["angle_deg"] = int(meta["angle_deg"])
    anns = [sign_annotation(s.category_id, s.tips, W, H) for s in signs]
    return rgb, meta, carried + anns


_SOURCES: dict[tuple, Any] = {}


def _open(ref: SourceRef):
    """The source of ``ref``, opened once per process."""
    key = (ref.spec, tuple(sorted((k, repr(v)) for k, v in ref.options.items())))
    if key not in _SOURCES:
        _SOURCES[key] = as_source(ref)
    return _SOURCES[key]


def write_source_frame(job: SourceJob) -> list[FrameResult]:
    """Composite and write the planned frames of one source frame."""
    source = _open(job.source)
    frame = source[job.source_index]
    if not valid_depth(frame.depth).any():
        why = f"source frame {frame.stem} has no valid depth"
        return [FrameResult(p, None, [], why) for p in job.plans]
    surfaces = frame_surfaces(frame)
    scale = float(source.intrinsics.depth_scale)
    units, dropped = depth_units(frame.depth, scale)
    depth_png = encode_depth_png(units)
    root = Path(job.root)
    results = []
    for plan in job.plans:
        made = composite_frame(frame, surfaces, plan)
        if isinstance(made, str):
            results.append(FrameResult(plan, None, [], f"source frame {frame.stem}: {made}"))
            continue
        rgb, meta, anns = made
        stem = f"{plan.index:06d}"
        ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
        if not ok:
            raise RuntimeError("PNG encoding failed")
        (root / "color" / f"{stem}.png").write_bytes(png.tobytes())
        (root / "depth" / f"{stem}.png").write_bytes(depth_png)
        record = {"id": plan.index + 1, "file_name": f"color/{stem}.png", "width": frame.size[0], "height": frame.size[1],
                  **meta}
        if not np.allclose(frame.K, source.intrinsics.K):
            record["intrinsic_matrix"] = [float(v) for v in np.asarray(frame.K).T.reshape(-1)]
        results.append(FrameResult(plan, record, anns, None, dropped))
    return results


@dataclass(frozen=True)
class CompositeSummary:
    """What :func:`write_composite` wrote and skipped."""

    frames: int
    signs: int
    by_surface: dict[str, int]
    skipped: tuple[str, ...]
    depth_dropped: int

    def lines(self) -> list[str]:
        parts = ", ".join(f"{n} {k}" for k, n in self.by_surface.items())
        out = [f"{self.frames} frames ({parts}), {self.signs} signs"]
        if self.depth_dropped:
            out.append(f"{self.depth_dropped} depth pixels beyond the 16-bit range written as 0")
        if self.skipped:
            reasons: dict[str, int] = {}
            for why in self.skipped:
                reasons[why] = reasons.get(why, 0) + 1
            out.append(f"skipped {len(self.skipped)} planned frames:")
            out += [f"  {n} x {why}" for why, n in sorted(reasons.items())]
        return out


def write_composite(root: Path, source: SourceRef, count: int | None, seed: int, workers: int,
                    name: str | None = None) -> tuple[dict[str, Any], CompositeSummary]:
    """Write the composite benchmark of ``source`` into the folder ``root`` (the caller stages it)
    and return its COCO dict and a summary. ``count`` None: :data:`VARIANTS_PER_SOURCE_FRAME` per
    source frame. Raises DatasetError naming the source when it has no frames or no frame could
    take a sign."""
    try:
        opened = _open(source)
    except DatasetError as exc:
        raise DatasetError(f"--onto: {exc}") from None
    n_frames = len(opened)
    where = opened.root
    if n_frames == 0:
        raise DatasetError(f"--onto {where}: the source has no frames")
    plans = frame_plans(VARIANTS_PER_SOURCE_FRAME * n_frames if count is None else count, n_frames, seed)
    root = Path(root)
    for sub in ("color", "depth"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    intr = opened.intrinsics
    write_intrinsics(root / "camera_intrinsic.json", intr.width, intr.height, intr.K, intr.depth_scale)
    by_source: dict[int, list[FramePlan]] = {}
    for p in plans:
        by_source.setdefault(p.source_index, []).append(p)
    jobs = [SourceJob(source, s, tuple(ps), str(root)) for s, ps in sorted(by_source.items())]
    results = sorted((r for rs in parallel_map(write_source_frame, jobs, workers, len(jobs), f"synth {name or root.name}")
                      for r in rs), key=lambda r: r.plan.index)
    images, annotations, skipped = [], [], []
    by_surface = {"vertical": 0, "horizontal": 0, "none": 0}
    for r in results:
        if r.record is None:
            skipped.append(r.skipped or "")
            continue
        images.append(r.record)
        by_surface[r.record["surface"]] += 1
        for a in r.annotations:
            annotations.append({"id": len(annotations) + 1, "image_id": r.record["id"], **a})
    signed = by_surface["vertical"] + by_surface["horizontal"]
    if not signed:
        reasons = "; ".join(sorted(set(skipped))) or "no frame"
        raise DatasetError(f"--onto {where}: no frame could take a sign ({reasons})")
    summary = CompositeSummary(len(images), sum(len(i["signs"]) for i in images), by_surface, tuple(skipped),
                               sum(r.depth_dropped for r in results if r.record is not None))
    coco = {"info": {"description": "hazviz composite benchmark: placards pasted onto the planes of a recording",
                     "protocol": PROTOCOL, "source": str(where), "placard_size_m": PLACARD_SIZE_M, "seed": seed,
                     "skipped": list(skipped)},
            "images": images, "annotations": annotations, "categories": coco_categories()}
    (root / "annotations.json").write_text(json.dumps(coco, indent=1) + "\n", encoding="utf-8")
    return coco, summary
