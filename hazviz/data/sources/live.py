"""A live RealSense camera as a frame source (``--source realsense``), through pyrealsense2.

Depth is aligned to colour by librealsense's own ``rs.align``. Frames are numbered from 0 as
they are captured; asking for the frame after the newest captures one, and the last
``keep`` frames stay in a bounded ring buffer so the app can step back. A frame that has left
the buffer is an error naming how many are kept. ``pip install "hazviz[realsense]"`` installs
pyrealsense2; without it, or without a camera, opening fails with one line saying which.
"""

from __future__ import annotations

import operator
from collections import deque
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hazviz.data.depth_values import raw_depth_metres
from hazviz.data.frame import CLASS_NAMES, Frame, GroundTruth, Intrinsics
from hazviz.errors import DatasetError, ParamError
from hazviz.extras import require

LIVE_SPEC = "realsense"
DEFAULT_KEEP = 64
Grab = Callable[[], tuple[np.ndarray, np.ndarray]]  # -> (rgb (H, W, 3) uint8, depth (H, W) float32 m)


def open_realsense(width: int = 640, height: int = 480, fps: int = 30
                   ) -> tuple[Intrinsics, Grab, Callable[[], None], Callable[[], int]]:
    """Start the first RealSense camera: (colour intrinsics, grab, stop, dropped), where
    ``dropped()`` counts the colour frames the camera numbered but no grab returned."""
    rs = require("pyrealsense2", "--source realsense")
    if len(rs.context().query_devices()) == 0:
        raise DatasetError("--source realsense: no RealSense camera found (pyrealsense2 sees no device; check the USB cable and permissions)")
    pipe, config = rs.pipeline(), rs.config()
    config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
    config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    try:
        profile = pipe.start(config)
    except RuntimeError as exc:
        raise DatasetError(f"--source realsense: the camera refused {width}x{height} at {fps} fps ({exc})") from None
    unit = profile.get_device().first_depth_sensor().get_depth_scale()
    ci = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
    K = np.array([[ci.fx, 0, ci.ppx], [0, ci.fy, ci.ppy], [0, 0, 1]], np.float64)
    align = rs.align(rs.stream.color)

    numbers = {"last": -1, "dropped": 0}

    def grab() -> tuple[np.ndarray, np.ndarray]:
        frames = align.process(pipe.wait_for_frames())
        colour = frames.get_color_frame()
        number = colour.get_frame_number()
        if numbers["last"] >= 0 and number > numbers["last"] + 1:
            numbers["dropped"] += number - numbers["last"] - 1
        numbers["last"] = number
        rgb = np.asanyarray(colour.get_data()).copy()
        depth = raw_depth_metres(np.asanyarray(frames.get_depth_frame().get_data()), 1.0 / unit)
        return rgb, depth

    return Intrinsics(ci.width, ci.height, K, 1.0 / unit), grab, pipe.stop, lambda: numbers["dropped"]


class LiveSource:
    """Frames captured on demand, the last ``keep`` kept for stepping back."""

    kind = "live"

    def __init__(self, intrinsics: Intrinsics, grab: Grab, stop: Callable[[], None] = lambda: None,
                 keep: int = DEFAULT_KEEP, name: str = LIVE_SPEC, dropped: Callable[[], int] | None = None,
                 about: str | None = None):
        if keep < 1:
            raise ParamError(f"--keep {keep}: the ring buffer must keep at least one frame")
        self.intrinsics, self._grab, self._stop, self.keep = intrinsics, grab, stop, keep
        self.root = Path(name)
        self._name = name
        self._dropped = dropped
        self._about = about or f"live        {name} (depth aligned to colour by librealsense)"
        self._frames: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=keep)
        self._next = 0
        self.ground_truth = GroundTruth()
        self.coco: dict[str, Any] | None = None
        self.categories = dict(CLASS_NAMES)

    @classmethod
    def realsense(cls, keep: int = DEFAULT_KEEP, **camera: Any) -> LiveSource:
        intrinsics, grab, stop, dropped = open_realsense(**camera)
        return cls(intrinsics, grab, stop, keep=keep, dropped=dropped)

    @property
    def name(self) -> str:
        return self._name

    @property
    def dropped(self) -> int:
        """Frames the camera delivered that were never grabbed (0 where the camera cannot tell)."""
        return self._dropped() if self._dropped is not None else 0

    @property
    def stems(self) -> list[str]:
        return [f"{n:06d}" for n, _, _ in self._frames]

    def __len__(self) -> int:
        """Frames so far plus the next one, which ``source[len(source) - 1]`` captures."""
        return self._next + 1

    def oldest(self) -> int:
        """Index of the oldest frame still in the ring buffer (the next one when none is)."""
        return self._frames[0][0] if self._frames else self._next

    def __repr__(self) -> str:
        """``LiveSource('realsense', 12 frames so far, 640×480)``."""
        return (f"LiveSource({self._name!r}, {self._next} frames so far, "
                f"{self.intrinsics.width}×{self.intrinsics.height})")

    def __getitem__(self, i: int) -> Frame:
        try:
            i = operator.index(i)
        except TypeError:
            raise TypeError(f"frame {i!r}: the live source picks frames by position (an int), "
                            f"not by {type(i).__name__}") from None
        if i < 0:
            i += len(self)
        if i == self._next:
            rgb, depth = self._grab()
            self._frames.append((i, rgb, depth))
            self._next += 1
        elif not self.oldest() <= i < self._next:
            raise IndexError(f"frame {i}: the live source keeps the last {self.keep} frames "
                             f"({self.oldest()}..{self._next - 1}); the next is {self._next}")
        _, rgb, depth = self._frames[i - self.oldest()]
        return self.ground_truth.frame(i, f"{i:06d}", rgb, depth, self.intrinsics.K, self._name)

    def image_meta(self, i: int) -> dict[str, Any]:
        return {}

    def image_id(self, i: int) -> int | None:
        return None

    def describe(self) -> list[str]:
        K = self.intrinsics.K
        return [self._about,
                f"image       {self.intrinsics.width} x {self.intrinsics.height}",
                f"intrinsics  fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}",
                f"buffer      the last {self.keep} frames ({self._next} captured so far)"]

    def close(self) -> None:
        self._stop()
