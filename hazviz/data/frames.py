"""Which frames of a dataset a command processes, and how many processes share the work."""

from __future__ import annotations

import logging
import os
from typing import Any

from hazviz.errors import DatasetError, ParamError

log = logging.getLogger(__name__)


def select_frames(spec: str | None, count: int) -> list[int]:
    """The frame indices that ``--frames SPEC`` selects out of ``count`` frames.

    ``SPEC`` is ``A:B`` or ``A:B:STEP`` with Python slice rules (parts optional, negatives count
    from the end, so ``-1:`` is the last frame), or one index ``N`` (negative from the end too).
    None or "" selects every frame. Raises ParamError, naming the spec, for bad syntax, an index
    out of range or a selection with no frame.
    """
    if not spec:
        return list(range(count))
    try:
        parts = [int(p) if p.strip() else None for p in spec.split(":")]
    except ValueError:
        parts = []
    if not 1 <= len(parts) <= 3 or parts[2:] == [0] or (len(parts) == 1 and parts[0] is None):
        raise ParamError(f"--frames {spec!r}: expected A:B, A:B:STEP or N (a Python slice of frame indices)")
    if len(parts) == 1:
        i = parts[0]
        if not -count <= i < count:
            raise ParamError(f"--frames {spec!r}: the dataset has {count} frames")
        frames = [i % count]
    else:
        frames = list(range(count)[slice(*parts)])
    if not frames:
        raise ParamError(f"--frames {spec!r} selects no frame of {count}")
    return frames


def labelled_frames(source: Any, frames: list[int], spec: str | None) -> list[int]:
    """The frames of ``frames`` a command scores against ``source``'s ground truth.

    With no ``--frames`` (``spec`` None or ""), only the frames the ground truth has an image
    record for: a file labelled frame by frame (``hazviz annotate``) holds just the frames already
    labelled, and an unseen frame's signs must not count as false positives. A frame named with
    ``--frames`` is scored as asked (and one without a record is an error there). Without ground
    truth, every frame.
    """
    if spec or getattr(source, "coco", None) is None:
        return frames
    kept = [i for i in frames if source.image_id(i) is not None]
    if len(kept) < len(frames):
        log.info("%s: scoring the %d labelled frames of %d (the others have no image record in the ground truth)",
                 source.root, len(kept), len(frames))
    if not kept:
        raise DatasetError(f"{source.root}: the ground truth labels none of its {len(frames)} frames")
    return kept


def default_workers(limit: int | None = None) -> int:
    """Processes to run in parallel: the cores this process may use, at most ``limit``."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores if limit is None else min(cores, limit))
