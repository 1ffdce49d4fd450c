"""The interface every frame source offers, and the parts recorded sources share.

A source is what every command reads frames from: ``len(source)``, ``source[i] -> Frame`` (``i`` a
position or a frame stem),
``source.intrinsics``, ``source.categories``, ``source.coco`` (None without ground truth),
``source.image_meta(i)``, ``source.image_id(i)``, ``source.stems``, ``source.name``, ``source.root``
(the file or folder read), ``source.describe()`` (the lines ``hazviz info`` prints before its
depth statistics) and ``source.close()``. Every format read from disk (the folder layout's
:class:`~hazviz.data.sources.folder.Dataset` and the recordings) derives from :class:`RecordedSource`.
"""

from __future__ import annotations

import operator
from pathlib import Path
from typing import Any, Iterator, Protocol, Sequence, runtime_checkable

import numpy as np

from hazviz.data.frame import Frame, GroundTruth, Intrinsics
from hazviz.errors import DatasetError
from hazviz.data.sources.association import Association
from hazviz.data.sources.camera import CameraModel, Undistorter, undistortion_supported


@runtime_checkable
class FrameSource(Protocol):
    root: Path
    intrinsics: Intrinsics
    stems: list[str]
    categories: dict[int, str]
    coco: dict[str, Any] | None

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> Frame: ...

    def image_meta(self, i: int) -> dict[str, Any]: ...

    def image_id(self, i: int) -> int | None: ...

    def describe(self) -> list[str]: ...

    @property
    def name(self) -> str: ...

    def close(self) -> None: ...


def stamp_stem(stamp_ns: int) -> str:
    """A frame stem naming its colour stamp: seconds with nine decimals, ``1700000000.033333333``."""
    return f"{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d}"


def sidecar_annotations(path: Path) -> Path:
    """Where a recording's optional ground truth lives: ``annotations.json`` inside a folder
    recording, ``NAME.annotations.json`` beside a file recording ``NAME.bag``/``NAME.mcap``/..."""
    return path / "annotations.json" if path.is_dir() else path.with_name(path.stem + ".annotations.json")


def frame_position(source: Any, key: Any, stems: Sequence[str]) -> int:
    """The position ``source[key]`` reads: an int in range, or the position of the stem ``key``.

    Raises:
        IndexError: an int out of range; KeyError: a str that is no frame's stem;
        TypeError: any other key. Each names the source and what it holds.
    """
    if isinstance(key, str):
        try:
            return stems.index(key)
        except ValueError:
            held = f"{stems[0]} .. {stems[-1]}" if stems else "none"
            raise KeyError(f"{source.root}: no frame {key!r} (its {len(stems)} frames are {held}; "
                           f"an int picks one by position)") from None
    try:
        i = operator.index(key)
    except TypeError:
        raise TypeError(f"{source.root}: a frame is picked by position (an int) or by stem (a str), "
                        f"not by {type(key).__name__} {key!r}") from None
    if not -len(stems) <= i < len(stems):
        raise IndexError(f"frame {i} out of range: {source.root} has {len(stems)} frames")
    return i


class RecordedSource:
    """Shared machinery of the formats read from disk: stems, ground truth, undistortion and the frame.

    A subclass sets ``root``, ``kind``, ``camera`` (the colour camera), ``stems``, ``depth_scale``
    and ``association`` and implements ``_read(i) -> (rgb, depth)`` with depth already in the
    colour camera; then calls :meth:`_finish_open`. It may override :meth:`_frame_of_file_name`
    (which image records of the ground truth name which frame).
    """

    kind = "recording"
    root: Path
    camera: CameraModel
    stems: list[str]
    association: Association | None = None
    pairing_basis = "their stamps"  # what the association compares, for `hazviz info`
    depth_scale: float = 1000.0  # units per metre the import writes

    def _finish_open(self, annotations: Path | None) -> None:
        if self.camera.distorted and not undistortion_supported(self.camera):
            raise DatasetError(f"{self.root}: the colour camera's distortion model {self.camera.model!r} is not supported "
                               f"(plumb_bob, rational_polynomial, equidistant, and librealsense's Brown Conrady, "
                               f"Modified and Inverse Brown Conrady, Kannala Brandt4)")
        self._undistort = Undistorter(self.camera) if self.camera.distorted else None
        self._resolved_root = str(self.root.resolve())  # every frame's source
        self.intrinsics = Intrinsics(self.camera.width, self.camera.height, np.asarray(self.camera.K, np.float64), self.depth_scale)
        self._stem_set = set(self.stems)
        path = annotations if annotations is not None else sidecar_annotations(self.root)
        self.ground_truth = GroundTruth.read(path, self._frame_of_file_name, (self.intrinsics.width, self.intrinsics.height),
                                             required=annotations is not None, source=self.root)
        self.annotations_path = path if self.ground_truth.coco is not None else None
        self.coco = self.ground_truth.coco
        self.categories = self.ground_truth.categories

    def _frame_of_file_name(self, rel: str) -> str | None:
        """The stem of the frame an image record's ``file_name`` names: its own stem; None when no frame has it."""
        stem = Path(rel).stem
        return stem if stem in self._stem_set else None

    def image_file_name(self, i: int) -> str:
        """The ``file_name`` of frame ``i``'s image record: its stem with ``.png``, which names it."""
        return f"{self.stems[i]}.png"

    def read_ground_truth(self, path: Path) -> GroundTruth:
        """The COCO file ``path`` read against these frames, with the checks and clipping of opening."""
        return GroundTruth.read(path, self._frame_of_file_name, (self.intrinsics.width, self.intrinsics.height),
                                required=True)

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def __len__(self) -> int:
        return len(self.stems)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    @property
    def name(self) -> str:
        return self.root.stem if self.root.is_file() else self.root.name

    def image_meta(self, i: int) -> dict[str, Any]:
        return self.ground_truth.image_meta(self.stems[i])

    def image_id(self, i: int) -> int | None:
        return self.ground_truth.image_id(self.stems[i])

    def __repr__(self) -> str:
        """``Dataset('hazmat_sample', 18 frames, 1280×720)``."""
        return f"{type(self).__name__}({self.name!r}, {len(self)} frames, {self.camera.width}×{self.camera.height})"

    def __getitem__(self, i: int | str) -> Frame:
        """Frame ``i``: by position (an int, negative from the end) or by its stem (a str)."""
        i = frame_position(self, i, self.stems)
        i %= len(self)
        rgb, depth = self._read(i)
        w, h = self.camera.width, self.camera.height
        if rgb.shape[:2] != (h, w):
            raise DatasetError(f"{self.root}: frame {self.stems[i]}: colour is {rgb.shape[1]}x{rgb.shape[0]}, "
                               f"but the camera info says {w}x{h}")
        if depth.shape != (h, w):
            raise DatasetError(f"{self.root}: frame {self.stems[i]}: depth is {depth.shape[1]}x{depth.shape[0]}, "
                               f"colour {w}x{h}: the depth is not registered to colour")
        if self._undistort is not None:
            rgb, depth = self._undistort.color(rgb), self._undistort.depth(depth)
        return self.ground_truth.frame(i, self.stems[i], rgb, depth, self.intrinsics.K, self._resolved_root)

    def _frame_lines(self) -> list[str]:
        """What ``hazviz info`` says of every source: the frames, the image size and the intrinsics."""
        K = self.intrinsics.K
        return [f"frames      {len(self)} ({self.stems[0]} .. {self.stems[-1]})" if self.stems else "frames      0",
                f"image       {self.camera.width} x {self.camera.height}",
                f"intrinsics  fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}"]

    def _common_lines(self) -> list[str]:
        """The frame lines, then how the recording was undistorted and paired."""
        lines = self._frame_lines()
        if self.camera.distorted:
            lines.append(f"distortion  {self.camera.describe()}: colour undistorted bilinearly, depth by nearest neighbour")
        else:
            lines.append("distortion  none")
        if self.association is not None:
            lines.append(f"pairing     by {self.pairing_basis}: {self.association.describe()}")
        return lines

    def describe(self) -> list[str]:
        return [f"{self.kind:<11} {self.root}", *self._common_lines()]

    def close(self) -> None:
        pass
