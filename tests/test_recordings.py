"""The shipped recordings (recordings/*.rrd): written by a rerun minor of the range pyproject.toml
allows, and read back by the installed rerun's own reader, whichever minor of that range it is."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hazviz.compat import tomllib

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = sorted((ROOT / "recordings").glob("*.rrd"))


def rerun_range() -> tuple[tuple[int, int], tuple[int, int]]:
    """(lowest, first excluded) (major, minor) of pyproject.toml's rerun-sdk requirement."""
    core = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["dependencies"]
    spec = next(r for r in core if r.startswith("rerun-sdk"))
    low = re.search(r">=\s*(\d+)\.(\d+)", spec)
    high = re.search(r"<\s*(\d+)\.(\d+)", spec)
    assert low and high, spec
    return (int(low[1]), int(low[2])), (int(high[1]), int(high[2]))


def writer_version(path: Path) -> tuple[int, int, int]:
    """The rerun version an .rrd file's header names (``RRF2``, then major, minor, patch bytes)."""
    head = path.read_bytes()[:8]
    assert head[:4] == b"RRF2", f"{path.name}: not an .rrd file ({head[:4]!r})"
    return head[4], head[5], head[6]


def test_the_shipped_talk_recording_is_there():
    assert ROOT / "recordings" / "talk.rrd" in RECORDINGS


@pytest.mark.parametrize("path", RECORDINGS, ids=[p.name for p in RECORDINGS])
def test_a_shipped_recording_was_written_by_a_supported_rerun(path):
    low, high = rerun_range()
    major, minor, patch = writer_version(path)
    assert low <= (major, minor) < high, (f"{path.name} was written by rerun {major}.{minor}.{patch}, outside "
                                         f"{low[0]}.{low[1]} to {high[0]}.{high[1] - 1}: regenerate it (recordings/README.md)")


@pytest.mark.parametrize("path", RECORDINGS, ids=[p.name for p in RECORDINGS])
def test_a_shipped_recording_reads_back_with_the_installed_rerun(path, read_recording):
    rows, archetypes = read_recording(path)
    frames = {frame for entity_rows in rows.values() for frame, _ in entity_rows if frame is not None}
    assert len(rows) > 10 and any("Image" in kinds or "EncodedImage" in kinds for kinds in archetypes.values())
    if path.name == "talk.rrd":
        assert len(frames) == 4, sorted(frames)  # --frames 7:17:3
