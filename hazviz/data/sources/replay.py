"""A recorded source played back as a live camera (``--source replay:PATH``), in real time.

The stand-in for ``--source realsense`` where there is no camera: frame ``k`` of the recording
is "captured" ``k / fps`` seconds after the first grab, as a camera's frames arrive whether or
not anyone reads them. A grab returns the newest frame that has arrived (waiting for the next one
when the reader is ahead, as ``wait_for_frames`` does); the frames that arrived since the last
grab and were never read are dropped, and counted. At the recording's end it starts again from
its first frame: a camera has no last frame.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Callable

import numpy as np

from hazviz.data.sources.base import FrameSource
from hazviz.data.sources.live import DEFAULT_KEEP, LiveSource
from hazviz.errors import DatasetError, ParamError

REPLAY_PREFIX = "replay:"
DEFAULT_REPLAY_FPS = 30.0


class ReplayCamera:
    """Plays ``source`` at ``fps`` frames per second of ``clock`` (seconds), counting what it drops.

    Attributes:
        kept: frames grabbed.
        dropped: frames that arrived and were replaced by a newer one before a grab.
    """

    def __init__(self, source: FrameSource, fps: float = DEFAULT_REPLAY_FPS, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        if not fps > 0 or not math.isfinite(fps):
            raise ParamError(f"--replay-fps {fps:g}: must be a positive number of frames per second")
        if len(source) == 0:
            raise DatasetError(f"{source.root}: no frames to replay")
        self.source, self.fps, self._clock, self._sleep = source, float(fps), clock, sleep
        self._start: float | None = None
        self._last = -1  # the arrival number of the last frame grabbed
        self.kept = 0
        self.dropped = 0
        self._lock = threading.Lock()

    def arrived(self) -> int:
        """The arrival number of the newest frame that has arrived (-1 before the first grab)."""
        if self._start is None:
            return -1
        return int(math.floor((self._clock() - self._start) * self.fps + 1e-9))

    def grab(self) -> tuple[np.ndarray, np.ndarray]:
        """The newest frame that has arrived, after waiting for one newer than the last grab:
        (rgb (H, W, 3) uint8, depth (H, W) float32 m)."""
        with self._lock:
            if self._start is None:
                self._start = self._clock()
            newest = self.arrived()
            if newest <= self._last:  # the reader is ahead of the camera: wait for the next frame
                self._sleep(max(0.0, self._start + (self._last + 1) / self.fps - self._clock()))
                newest = max(self._last + 1, self.arrived())
            self.dropped += newest - self._last - 1
            self.kept += 1
            self._last = newest
        frame = self.source[newest % len(self.source)]
        return frame.rgb, frame.depth


def replay_source(source: FrameSource, fps: float = DEFAULT_REPLAY_FPS, keep: int = DEFAULT_KEEP, *,
                  clock: Callable[[], float] = time.monotonic,
                  sleep: Callable[[float], None] = time.sleep) -> LiveSource:
    """``source`` as a live camera at ``fps``: a :class:`LiveSource` whose ``dropped`` counts the
    frames it never showed."""
    camera = ReplayCamera(source, fps, clock=clock, sleep=sleep)
    return LiveSource(source.intrinsics, camera.grab, source.close, keep=keep, name=f"{source.name}-replay",
                      dropped=lambda: camera.dropped,
                      about=f"replay      {source.root} at {fps:g} frames/s in real time (frames a slow reader misses are dropped)")
