"""TUM RGB-D sequences: ``rgb.txt``, ``depth.txt``, ``rgb/`` and ``depth/`` (16-bit PNG, 5000 units per metre).

Intrinsics come, in this order, from ``--intrinsics`` (an Open3D ``camera_intrinsic.json`` or a
preset name ``fr1``/``fr2``/``fr3``), from ``camera_intrinsic.json`` in the sequence folder, or
from the published preset that the folder name (``rgbd_dataset_freiburgN_...``) names. The
presets carry TUM's published distortion, which is removed before the pipeline (colour
bilinear, depth nearest: TUM's depth is registered to the distorted colour image).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from hazviz.data.sources.folder import read_color_file, read_depth_file, read_intrinsics
from hazviz.errors import DatasetError
from hazviz.safe_io import read_text_limited
from hazviz.data.sources.association import DEFAULT_TOLERANCE_S, associate
from hazviz.data.sources.base import RecordedSource
from hazviz.data.sources.camera import CameraModel

log = logging.getLogger(__name__)

MAX_LIST_BYTES = 1 << 26  # rgb.txt of a day-long sequence is a few MB
TUM_DEPTH_FACTOR = 5000.0  # depth units per metre
TUM_SIZE = (640, 480)
# The calibrated colour cameras of the three Freiburg sensors as TUM publishes them:
# fx, fy, cx, cy and plumb_bob d0..d4.
TUM_PRESETS: dict[str, tuple[tuple[float, float, float, float], tuple[float, ...]]] = {
    "fr1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "fr2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "fr3": ((535.4, 539.2, 320.1, 247.6), (0.0, 0.0, 0.0, 0.0, 0.0)),
}


def is_tum(path: Path) -> bool:
    return path.is_dir() and (path / "rgb.txt").is_file() and (path / "depth.txt").is_file()


def read_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """(stamps (N,) float64 s, file names) of a TUM ``rgb.txt``/``depth.txt`` (``#`` comments)."""
    stamps, names = [], []
    try:
        lines = read_text_limited(path, MAX_LIST_BYTES, "frame list").splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not a text file") from None
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            stamps.append(float(parts[0]))
            names.append(parts[1])
        except (ValueError, IndexError):
            raise DatasetError(f"{path}:{n}: expected 'timestamp filename', got {line!r}") from None
    return np.asarray(stamps, np.float64), names


def preset_camera(name: str) -> CameraModel:
    (fx, fy, cx, cy), d = TUM_PRESETS[name]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)
    return CameraModel(*TUM_SIZE, K, np.asarray(d, np.float64), "plumb_bob")


class TumSource(RecordedSource):
    """A TUM RGB-D sequence folder."""

    kind = "tum"
    pairing_basis = "the rgb.txt and depth.txt stamps"

    def __init__(self, path: str | Path, *, intrinsics: str | Path | None = None,
                 tolerance_s: float = DEFAULT_TOLERANCE_S, annotations: str | Path | None = None):
        self.root = Path(path)
        if not is_tum(self.root):
            raise DatasetError(f"{self.root}: not a TUM RGB-D sequence (needs rgb.txt and depth.txt)")
        c_stamps, c_names = read_list(self.root / "rgb.txt")
        d_stamps, d_names = read_list(self.root / "depth.txt")
        if not len(c_stamps):
            raise DatasetError(f"{self.root / 'rgb.txt'}: lists no colour frame")
        if not len(d_stamps):
            raise DatasetError(f"{self.root / 'depth.txt'}: lists no depth frame")
        (c_stamps, c_names), c_missing = self._on_disk(c_stamps, c_names, "rgb.txt")
        (d_stamps, d_names), d_missing = self._on_disk(d_stamps, d_names, "depth.txt")
        self.missing = len(c_missing) + len(d_missing)
        if self.missing:  # a partial download: the frames that arrived are still a sequence
            first = (c_missing or d_missing)[0]
            log.warning("%s: %d colour and %d depth frames listed in rgb.txt and depth.txt are not on disk "
                        "(first: %s); skipping them", self.root, len(c_missing), len(d_missing), first)
        self.camera, self.intrinsics_from, self.depth_scale = self._camera(intrinsics)
        self.association = associate(c_stamps, d_stamps, tolerance_s)
        if not len(self.association.color):
            gap = float(np.min(np.abs(d_stamps[None, :200] - c_stamps[:200, None]))) * 1e3
            raise DatasetError(f"{self.root}: colour (rgb.txt) and depth (depth.txt) never come within "
                               f"{tolerance_s * 1e3:g} ms of each other (closest {gap:.1f} ms); raise --tolerance-ms")
        self._color_files = [self.root / c_names[i] for i in self.association.color]
        self._depth_files = [self.root / d_names[i] for i in self.association.depth]
        self.stems = [Path(c_names[i]).stem for i in self.association.color]
        self._finish_open(Path(annotations) if annotations is not None else None)

    def _on_disk(self, stamps: np.ndarray, names: list[str], listing: str) -> tuple[tuple[np.ndarray, list[str]], list[Path]]:
        """((stamps, names) of the listed files that exist, the listed files that do not); an error
        naming the list when none of them exists."""
        present = [(self.root / name).is_file() for name in names]
        missing = [self.root / name for name, ok in zip(names, present) if not ok]
        if not any(present):
            raise DatasetError(f"{self.root / listing}: none of its {len(names)} files is on disk "
                               f"(first: {missing[0]})")
        keep = np.flatnonzero(present)
        return (stamps[keep], [names[i] for i in keep]), missing

    def _camera(self, intrinsics: str | Path | None) -> tuple[CameraModel, str, float]:
        if intrinsics is not None and str(intrinsics) in TUM_PRESETS:
            return preset_camera(str(intrinsics)), f"preset {intrinsics}", TUM_DEPTH_FACTOR
        path = Path(intrinsics) if intrinsics is not None else self.root / "camera_intrinsic.json"
        if intrinsics is not None or path.is_file():
            data = read_intrinsics(path, default_depth_scale=TUM_DEPTH_FACTOR)
            return CameraModel(data.width, data.height, data.K), str(path), data.depth_scale
        m = re.search(r"freiburg([123])", self.root.resolve().name)
        if m is None:
            raise DatasetError(f"{self.root}: no camera_intrinsic.json and the folder name names no Freiburg sensor; "
                               f"pass --intrinsics FILE or --intrinsics fr1|fr2|fr3")
        name = f"fr{m.group(1)}"
        return preset_camera(name), f"preset {name} (from the folder name)", TUM_DEPTH_FACTOR

    def image_file_name(self, i: int) -> str:
        return self._color_files[i].relative_to(self.root).as_posix()

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        return read_color_file(self._color_files[i]), read_depth_file(self._depth_files[i], self.depth_scale)

    def describe(self) -> list[str]:
        missing = [f"missing     {self.missing} listed frames not on disk, skipped"] if self.missing else []
        return [f"{self.kind:<11} {self.root}",
                f"camera      intrinsics from {self.intrinsics_from}; depth {self.depth_scale:g} units per metre",
                *self._common_lines(), *missing]
