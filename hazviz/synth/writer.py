"""Writing frames in the layout of docs/dataset-format.md: colour JPEG, uint16 depth PNG, COCO.

Frames are rendered in worker processes; each worker writes its own image files, and the parent
assembles ``annotations.json`` in frame order, so the output is byte-identical for a seed whatever
the number of workers.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, TypeVar

import cv2
import numpy as np

from hazviz.data.frame import CATEGORIES
from hazviz.data.sources.folder import write_intrinsics
from hazviz.synth.depth import DepthModel, sensor_depth
from hazviz.synth.protocols import FrameSpec, build_scene, ground_truth
from hazviz.synth.render import render
from hazviz.synth.scene import Scene, d435
from hazviz.synth.wild import WildScene, build_wild_scene, render_wild

T = TypeVar("T")
R = TypeVar("R")


def coco_categories() -> list[dict]:
    return [{"id": cid, "name": name, "supercategory": "hazmat"} for cid, (name, _) in CATEGORIES.items()]


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def encode_depth_png(depth: np.ndarray) -> bytes:
    # level 3: noisy depth barely compresses further (-2.5 % at level 9) but level 9 costs 7x the time
    ok, buf = cv2.imencode(".png", depth, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


@dataclass(frozen=True)
class FrameJob:
    spec: FrameSpec
    root: str
    floor_wall_share: float | None = None


def render_frame(spec: FrameSpec, floor_wall_share: float | None = None):
    """Render one frame from its spec: returns (rgb uint8 (H, W, 3), depth uint16 (H, W), annotations,
    jpeg quality, scene, rendered)."""
    rng = np.random.default_rng(spec.seed)
    if spec.protocol == "wild":
        scene = build_wild_scene(spec.condition, spec.layout, spec.background, rng)
        rendered, anns = render_wild(scene, rng)
    else:
        scene = build_scene(spec, rng, floor_wall_share)
        rendered = render(scene, rng)
        anns = ground_truth(scene)
    depth = sensor_depth(rendered, float(scene.camera.K[0, 0]), rng)
    quality = int(rng.integers(88, 96))  # mild compression, as a USB colour stream
    return rendered.rgb, depth, anns, quality, scene, rendered


def image_record(spec: FrameSpec, scene: Scene | WildScene) -> dict:
    """The COCO image record of a frame: its file, size and metadata.

    A wild frame also carries its camera pose (``pose``), the true gravity direction in the camera
    frame (``gravity``, as an IMU reports it) and, when its camera is not the dataset's, its own
    ``intrinsic_matrix`` (column-major, like camera_intrinsic.json).
    """
    stem = f"{spec.index:06d}"
    record = {"id": spec.index + 1, "file_name": f"color/{stem}.jpg", "width": scene.camera.width,
              "height": scene.camera.height, **spec.meta()}
    if isinstance(scene, WildScene):
        main = scene.layers[0]
        record.update({"floor": main.floor is not None, "wall": main.wall is not None, "pose": scene.meta["pose"],
                       "gravity": [round(float(g), 6) for g in scene.gravity]})
        if scene.meta.get("layout") != spec.layout:
            record["layout"] = scene.meta["layout"]
        if not np.array_equal(scene.camera.K, d435().K):
            record["intrinsic_matrix"] = [float(v) for v in scene.camera.K.T.reshape(-1)]
    else:
        record.update({"floor": scene.floor is not None, "wall": scene.wall is not None})
    return record


def write_frame(job: FrameJob) -> tuple[dict, list[dict]]:
    """Render and write one frame; return its COCO image record and annotations (ids filled later)."""
    spec = job.spec
    rgb, depth, anns, quality, scene, _ = render_frame(spec, job.floor_wall_share)
    stem = f"{spec.index:06d}"
    root = Path(job.root)
    (root / "color" / f"{stem}.jpg").write_bytes(encode_jpeg(rgb, quality))
    (root / "depth" / f"{stem}.png").write_bytes(encode_depth_png(depth))
    return image_record(spec, scene), anns


def _init_worker() -> None:
    cv2.setNumThreads(1)  # one process per core instead


def parallel_map(fn: Callable[[T], R], items: Iterable[T], workers: int, total: int, desc: str) -> list[R]:
    """Ordered ``map`` over ``workers`` processes (1 = in-process) with a tqdm progress bar."""
    from tqdm import tqdm

    items = list(items)
    quiet = not logging.getLogger("hazviz").isEnabledFor(logging.INFO)  # `hazviz -q`: no bar
    if workers <= 1:
        return [fn(x) for x in tqdm(items, total=total, desc=desc, unit="frame", disable=quiet)]
    ctx = mp.get_context("spawn")  # no fork of a parent that may hold threads (OpenCV, torch)
    with ctx.Pool(workers, initializer=_init_worker) as pool:
        return list(tqdm(pool.imap(fn, items, chunksize=1), total=total, desc=desc, unit="frame", disable=quiet))


def write_dataset(root: Path, specs: list[FrameSpec], workers: int, floor_wall_share: float | None = None,
                  name: str | None = None) -> dict:
    """Write a whole dataset (intrinsics, colour, depth, annotations) into the folder ``root`` and
    return the COCO dict. ``name`` labels the progress bar (default: the folder's name).

    The caller picks the folder: :func:`hazviz.safe_io.staged_folder` makes the whole write atomic.
    """
    root = Path(root)
    for sub in ("color", "depth"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    cam = d435()
    write_intrinsics(root / "camera_intrinsic.json", cam.width, cam.height, cam.K, DepthModel().depth_scale)
    jobs = [FrameJob(s, str(root), floor_wall_share) for s in specs]
    results = parallel_map(write_frame, jobs, workers, len(jobs), f"synth {name or root.name}")
    images, annotations = [], []
    for image, anns in results:
        images.append(image)
        for a in anns:
            annotations.append({"id": len(annotations) + 1, "image_id": image["id"], **a})
    coco = {"info": {"description": "hazviz synthetic RGB-D hazmat signs", "protocol": specs[0].protocol if specs else ""},
            "images": images, "annotations": annotations, "categories": coco_categories()}
    (root / "annotations.json").write_text(json.dumps(coco, indent=1) + "\n", encoding="utf-8")
    return coco

