"""Which frames of a dataset a command processes, and how many processes share the work."""

from __future__ import annotations

import os

from hazviz.errors import ParamError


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


def default_workers(limit: int | None = None) -> int:
    """Processes to run in parallel: the cores this process may use, at most ``limit``."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores if limit is None else min(cores, limit))
