"""Labels made in another tool: a COCO file exported by CVAT or Label Studio, matched to a source.

Exports name, number and size things their own way; each rule below is how one of them differs
from the dataset format, and anything that still does not match is one line naming it:

- **file names**: an image is the source's frame whose ``file_name`` it equals (``color/000007.png``),
  or whose stem its own stem equals once a folder (``images/``) and Label Studio's upload prefix
  (eight hex digits and a dash, ``1a2b3c4d-000007.png``) are dropped;
- **sizes**: ``width`` and ``height``, where given, must be the source's frame size (a resized
  export would put every box in the wrong place);
- **categories**: matched by name to the 13 classes, ignoring case, spaces, dashes and
  underscores (``Flammable``, ``non_flammable_gas``), whatever ids the export gave them (Label
  Studio counts from 0);
- **boxes**: ``segmentation`` polygons are kept as the outline, a bare ``bbox`` as a box.

Every image of the export becomes a labelled frame: the exporter listed it, so a frame with no
box in it was seen and holds no sign.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Sequence

from hazviz.data.frame import CATEGORIES
from hazviz.detect.yolo import normalise_name
from hazviz.errors import DatasetError
from hazviz.labelling.store import FrameLabels, label_of_record

_UPLOAD_PREFIX = re.compile(r"^[0-9a-f]{8}-")


def _stem_of(file_name: str) -> str:
    """The frame stem an exported ``file_name`` names: no folder, no Label Studio upload prefix."""
    name = Path(str(file_name).replace("\\", "/")).name
    name = _UPLOAD_PREFIX.sub("", name)
    return Path(name).stem


def _load(path: Path) -> dict[str, Any]:
    try:
        coco = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(coco, dict) or not isinstance(coco.get("images"), list):
        raise DatasetError(f"{path}: not a COCO detection file (needs an images list)")
    return coco


def _categories(path: Path, coco: dict[str, Any]) -> dict[int, int]:
    """The export's category id -> the dataset format's, by name."""
    ours = {normalise_name(name): cid for cid, (name, _) in CATEGORIES.items()}
    categories: dict[int, int] = {}
    for cat in coco.get("categories") or []:
        try:
            cid, name = int(cat["id"]), str(cat["name"])
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{path}: category record {cat!r} lacks an id or a name") from None
        if normalise_name(name) not in ours:
            raise DatasetError(f"{path}: category {name!r} (id {cid}) is none of the 13 hazmat classes "
                               f"({', '.join(n for n, _ in CATEGORIES.values())})")
        categories[cid] = ours[normalise_name(name)]
    return categories


def _frames_of_images(path: Path, coco: dict[str, Any], stems: Sequence[str], file_names: Sequence[str],
                      size: tuple[int, int]) -> dict[int, int]:
    """The export's image id -> the source's frame index, every image checked for its name and size."""
    by_name = {n: i for i, n in enumerate(file_names)}
    by_stem = {s: i for i, s in enumerate(stems)}
    frame_of_image: dict[int, int] = {}
    for img in coco["images"]:
        try:
            image_id, file_name = int(img["id"]), str(img["file_name"])
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{path}: image record {img!r} lacks an id or a file_name") from None
        index = by_name.get(file_name, by_stem.get(_stem_of(file_name)))
        if index is None:
            first, last = stems[0] if stems else "", stems[-1] if stems else ""
            raise DatasetError(f"{path}: image {file_name!r} names no frame of the source "
                               f"(its {len(stems)} frames are {first} .. {last})")
        given = (img.get("width"), img.get("height"))
        if None not in given and (int(given[0]), int(given[1])) != tuple(size):
            raise DatasetError(f"{path}: image {file_name!r} is {given[0]}x{given[1]}, but the source's frames are "
                               f"{size[0]}x{size[1]}")
        if index in frame_of_image.values():
            raise DatasetError(f"{path}: two images name frame {stems[index]} ({file_name!r})")
        if image_id in frame_of_image:
            raise DatasetError(f"{path}: image id {image_id} appears twice")
        frame_of_image[image_id] = index
    return frame_of_image


def read_export(path: str | Path, stems: Sequence[str], file_names: Sequence[str],
                size: tuple[int, int]) -> dict[int, FrameLabels]:
    """The labels of a foreign COCO file, by frame index.

    Args:
        path: the exported COCO file.
        stems: the source's frame stems, in frame order.
        file_names: the ``file_name`` of each frame in the dataset format.
        size: (width, height) of the source's frames.

    Raises:
        DatasetError: one line naming the file and the first image, size or category that does
            not match, or what makes it no COCO detection file.
    """
    path = Path(path)
    coco = _load(path)
    categories = _categories(path, coco)
    frame_of_image = _frames_of_images(path, coco, stems, file_names, size)
    labels: dict[int, list[Any]] = {i: [] for i in frame_of_image.values()}
    for ann in coco.get("annotations") or []:
        try:
            image_id, cid = int(ann["image_id"]), int(ann["category_id"])
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{path}: annotation {ann.get('id') if isinstance(ann, dict) else ann!r} lacks an "
                               f"image_id or a category_id") from None
        if image_id not in frame_of_image:
            raise DatasetError(f"{path}: annotation {ann.get('id')} points at image id {image_id}, which is not in images")
        if cid not in categories:
            raise DatasetError(f"{path}: annotation {ann.get('id')} has category_id {cid}, which is not in categories")
        try:
            label = label_of_record({**ann, "category_id": categories[cid]})
        except (KeyError, TypeError, ValueError):
            raise DatasetError(f"{path}: annotation {ann.get('id')} has a malformed bbox or segmentation") from None
        labels[frame_of_image[image_id]].append(label)
    return {i: FrameLabels(True, tuple(labs)) for i, labs in labels.items()}
