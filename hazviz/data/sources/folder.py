"""The dataset folder layout of ``docs/dataset-format.md``: its files, and the source that reads it.

Opening a :class:`Dataset` validates the structure (intrinsics, colour/depth pairing,
annotations) at once; pixels are read only when frame ``i`` is asked for, because users step
through hundreds of frames. Every problem raises :class:`~hazviz.errors.DatasetError` naming the
file. The file readers here (``camera_intrinsic.json``, colour and 16-bit depth images) serve the
other formats that store the same files.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from hazviz.data.depth_values import raw_depth_metres
from hazviz.data.image_header import check_size, checked_image
from hazviz.data.frame import Intrinsics
from hazviz.data.sources.base import RecordedSource
from hazviz.data.sources.camera import CameraModel
from hazviz.errors import DatasetError
from hazviz.safe_io import INCOMPLETE_MARKER, read_bytes_limited, read_text_limited, write_text

COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
OTHER_IMAGE_SUFFIXES = (".bmp", ".tif", ".tiff", ".webp", ".gif")  # refused by name, never skipped silently
MAX_INTRINSICS_BYTES = 1 << 20
SAMPLE_DIR = Path(__file__).resolve().parents[2] / "samples" / "hazmat_sample"


def read_intrinsics(path: Path, default_depth_scale: float = 1000.0) -> Intrinsics:
    """Read an Open3D ``PinholeCameraIntrinsic`` JSON (column-major matrix) plus ``depth_scale``
    (``default_depth_scale`` when the file has none)."""
    if not path.is_file():
        raise DatasetError(f"{path}: missing intrinsics file (expected Open3D camera_intrinsic.json)")
    try:
        data = json.loads(read_text_limited(path, MAX_INTRINSICS_BYTES, "intrinsics file"))
        width, height = int(data["width"]), int(data["height"])
        m = np.asarray(data["intrinsic_matrix"], dtype=np.float64)
        depth_scale = float(data.get("depth_scale", default_depth_scale))
    except DatasetError:
        raise
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    except KeyError as exc:
        raise DatasetError(f"{path}: missing key {exc.args[0]!r} (needs width, height, intrinsic_matrix)") from None
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{path}: malformed value ({exc})") from None
    if m.shape != (9,):
        raise DatasetError(f"{path}: intrinsic_matrix must hold 9 numbers, got shape {m.shape}")
    K = m.reshape(3, 3).T  # Open3D writes column-major
    # NaN compares False with everything, so "not > 0" rather than "<= 0"
    if (not np.all(np.isfinite(K)) or not math.isfinite(depth_scale) or not (width > 0 and height > 0)
            or not (K[0, 0] > 0 and K[1, 1] > 0 and depth_scale > 0) or K[2, 2] != 1):
        raise DatasetError(f"{path}: implausible intrinsics (width={width}, height={height}, K={K.tolist()}, depth_scale={depth_scale})")
    check_size(width, height, str(path))
    return Intrinsics(width, height, K, depth_scale)


MAX_IMAGE_FILE_BYTES = 1 << 30  # an encoded frame; a 16k x 16k RGB PNG fits


def read_image_bytes(path: Path) -> bytes:
    """The encoded bytes of an image file, checked before decoding (:func:`checked_image`: size from
    the header, a whole PNG or JPEG); DatasetError naming the file otherwise."""
    data = read_bytes_limited(path, MAX_IMAGE_FILE_BYTES, "image")
    checked_image(data, str(path))
    return data


def read_color_file(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit colour image file (grey and alpha converted)."""
    data = read_image_bytes(path)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if img is None:
        raise DatasetError(f"{path}: cannot decode the colour image (corrupt or not an image)")
    if img.dtype != np.uint8:
        raise DatasetError(f"{path}: colour must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_file(path: Path, depth_scale: float) -> np.ndarray:
    """(H, W) float32 metres of a single-channel 16-bit depth PNG holding ``depth_scale`` units per
    metre; 0 where it holds no measurement (0, or the 65535 marker: :mod:`hazviz.data.depth_values`)."""
    data = read_image_bytes(path)
    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED) if data else None
    if raw is None:
        raise DatasetError(f"{path}: cannot decode the depth PNG (corrupt or not an image)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(f"{path}: depth must be a single-channel uint16 PNG, got {raw.dtype} with shape {raw.shape}")
    return raw_depth_metres(raw, depth_scale)


def write_intrinsics(path: Path, width: int, height: int, K: np.ndarray, depth_scale: float = 1000.0) -> None:
    """Write ``camera_intrinsic.json`` in the Open3D layout (column-major)."""
    data = {"width": int(width), "height": int(height),
            "intrinsic_matrix": [float(v) for v in np.asarray(K, np.float64).T.reshape(-1)],
            "depth_scale": float(depth_scale)}
    write_text(path, json.dumps(data, indent=2) + "\n")


class Dataset(RecordedSource):
    """A dataset folder, validated on open and loaded lazily per frame.

    ``dataset[i]`` returns a :class:`~hazviz.data.frame.Frame`; ``len(dataset)`` is the frame
    count. Ground truth is ``annotations.json`` in the folder, or the COCO file ``annotations`` names.
    """

    kind = "dataset"

    def __init__(self, root: str | Path | None = None, annotations: str | Path | None = None):
        self.root = Path(root) if root is not None else SAMPLE_DIR
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: dataset folder does not exist")
        if (self.root / INCOMPLETE_MARKER).exists():
            raise DatasetError(f"{self.root}: incomplete dataset (its writer was interrupted; "
                               f"{INCOMPLETE_MARKER} is still there): write it again")
        intrinsics = read_intrinsics(self.root / "camera_intrinsic.json")
        self.camera = CameraModel(intrinsics.width, intrinsics.height, intrinsics.K)
        self.depth_scale = intrinsics.depth_scale
        self.stems, self._color_paths = self._pair_frames()
        self._finish_open(Path(annotations) if annotations is not None else None)

    def _frame_of_file_name(self, rel: str) -> str | None:
        stem = Path(rel).stem
        return stem if stem in self._color_paths and (self.root / rel).is_file() else None

    def _pair_frames(self) -> tuple[list[str], dict[str, Path]]:
        color_dir, depth_dir = self.root / "color", self.root / "depth"
        for d in (color_dir, depth_dir):
            if not d.is_dir():
                raise DatasetError(f"{d}: missing folder (a dataset needs color/ and depth/)")
        colors: dict[str, Path] = {}
        for p in sorted(color_dir.iterdir()):
            if p.suffix.lower() in OTHER_IMAGE_SUFFIXES:
                raise DatasetError(f"{p}: colour frames must be .png or .jpg (convert this {p.suffix} file)")
            if p.suffix.lower() in COLOR_SUFFIXES:
                if p.stem in colors:
                    raise DatasetError(f"{p}: two colour files share the stem {p.stem!r} ({colors[p.stem].name})")
                colors[p.stem] = p
        if not colors:
            raise DatasetError(f"{color_dir}: no colour frames (.png/.jpg)")
        missing = [p for s, p in colors.items() if not (depth_dir / f"{s}.png").is_file()]
        if missing:
            more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
            raise DatasetError(f"{missing[0]}: colour frame has no depth {depth_dir / (missing[0].stem + '.png')}{more}")
        orphans = sorted(p for p in depth_dir.glob("*.png") if p.stem not in colors)
        if orphans:
            more = f" and {len(orphans) - 1} more" if len(orphans) > 1 else ""
            raise DatasetError(f"{orphans[0]}: depth frame has no colour frame in {color_dir}{more}")
        stems = sorted(colors)
        return stems, colors

    def color_path(self, i: int) -> Path:
        return self._color_paths[self.stems[i]]

    def image_file_name(self, i: int) -> str:
        return self.color_path(i).relative_to(self.root).as_posix()

    def depth_path(self, i: int) -> Path:
        return self.root / "depth" / f"{self.stems[i]}.png"

    def describe(self) -> list[str]:
        *lines, intrinsics = self._frame_lines()
        return [f"{self.kind:<11} {self.root}", *lines, f"{intrinsics}  depth_scale={self.depth_scale:g} units/m"]

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb = self._read_color(self.color_path(i))
        return rgb, self._read_depth(self.depth_path(i), rgb.shape[:2])

    def _read_color(self, path: Path) -> np.ndarray:
        img = read_color_file(path)
        w, h = self.camera.width, self.camera.height
        if img.shape[:2] != (h, w):
            raise DatasetError(f"{path}: colour is {img.shape[1]}x{img.shape[0]}, but camera_intrinsic.json says {w}x{h}")
        return img

    def _read_depth(self, path: Path, shape: tuple[int, int]) -> np.ndarray:
        depth = read_depth_file(path, self.depth_scale)
        if depth.shape != shape:
            raise DatasetError(f"{path}: depth is {depth.shape[1]}x{depth.shape[0]}, but its colour frame is {shape[1]}x{shape[0]}")
        return depth
