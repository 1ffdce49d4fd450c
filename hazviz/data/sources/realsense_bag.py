"""RealSense ``.bag`` files (RealSense Viewer, ``rs-record``): ROS 1 bags in librealsense's layout.

Each stream lives under ``/device_0/sensor_S/<Stream>_<i>/``: ``image/data`` (sensor_msgs/Image),
``info/camera_info`` (its CameraInfo) and ``tf/<ref>`` (geometry_msgs/Transform, the extrinsic
from the stream to the reference stream ``ref``). The depth unit is the depth sensor's
``Depth Units`` option (``property`` KeyValue in file version 2, ``option/Depth Units/value`` in
later ones). Depth is recorded in the depth camera, so each frame is registered into the colour
camera with both intrinsics and the depth->colour extrinsic (:func:`camera.register_depth`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from hazviz.data.dataset import DatasetError
from hazviz.data.sources.association import DEFAULT_TOLERANCE_S
from hazviz.data.sources.bag import BagIndex, BagSource, camera_model
from hazviz.data.sources.base import RecordedSource
from hazviz.data.sources.camera import CameraModel, Undistorter, quaternion_matrix, register_depth, rigid, undistortion_supported

STREAM_TOPIC = re.compile(r"^/device_(\d+)/sensor_(\d+)/(Depth|Color)_(\d+)/image/data$")
DEFAULT_DEPTH_UNIT = 0.001


def is_realsense_bag(index: BagIndex) -> bool:
    return not index.ros2 and any(t.startswith("/device_0/") for t in index.connections)


class RealSenseBagSource(BagSource):
    """A RealSense ``.bag``: colour plus depth registered into the colour camera."""

    kind = "realsense bag"

    def __init__(self, path: str | Path, *, tolerance_s: float = DEFAULT_TOLERANCE_S,
                 annotations: str | Path | None = None, bag: BagIndex | None = None,
                 color_topic: str | None = None, depth_topic: str | None = None, **_ignored: Any):
        self.root = Path(path)
        self.bag = bag if bag is not None else BagIndex(self.root)
        try:
            streams = {m.group(3): t for t in self.bag.connections if (m := STREAM_TOPIC.match(t))}
            self.color_topic = color_topic or streams.get("Color")
            self.depth_topic = depth_topic or streams.get("Depth")
            if self.color_topic is None or self.depth_topic is None:
                missing = " and ".join(k for k in ("Color", "Depth") if k not in streams)
                raise DatasetError(f"{self.root}: a RealSense bag without a {missing} stream "
                                   f"(image topics: {', '.join(self.bag.topics_of('sensor_msgs/msg/Image')) or 'none'})")
            color_prefix, depth_prefix = (t.rsplit("/image/data", 1)[0] for t in (self.color_topic, self.depth_topic))
            self.info_topic = f"{color_prefix}/info/camera_info"
            self.camera = self._camera(self.info_topic)
            self.depth_camera = self._camera(f"{depth_prefix}/info/camera_info")
            if self.depth_camera.distorted and not undistortion_supported(self.depth_camera):
                raise DatasetError(f"{self.root}: the depth camera's distortion model {self.depth_camera.model!r} is not supported")
            self._undistort_depth = Undistorter(self.depth_camera) if self.depth_camera.distorted else None
            self.T_color_depth = np.linalg.inv(self._extrinsic(color_prefix)) @ self._extrinsic(depth_prefix)
            self.depth_unit = self._depth_unit(depth_prefix)
            self._pair(tolerance_s)
            RecordedSource._finish_open(self, Path(annotations) if annotations is not None else None)
            self[0]
        except BaseException:
            self.bag.close()
            raise

    def _camera(self, topic: str) -> CameraModel:
        if topic not in self.bag.connections:
            raise DatasetError(f"{self.root}: RealSense bag has no {topic} (the stream's CameraInfo)")
        return camera_model(self.bag.first(topic), f"{self.root}: {topic}")

    def _extrinsic(self, prefix: str) -> np.ndarray:
        """(4, 4) stream -> reference transform of the stream under ``prefix``."""
        tfs = sorted(t for t in self.bag.connections if t.startswith(prefix + "/tf/"))
        if not tfs:
            raise DatasetError(f"{self.root}: RealSense bag has no {prefix}/tf/<ref> extrinsic, so depth cannot be registered to colour")
        msg = self.bag.first(tfs[0])
        q, t = msg.rotation, msg.translation
        try:
            R = quaternion_matrix(q.x, q.y, q.z, q.w)
        except ValueError:
            raise DatasetError(f"{self.root}: {tfs[0]}: the extrinsic's rotation is a zero quaternion") from None
        return rigid(R, [t.x, t.y, t.z])

    def _depth_unit(self, depth_prefix: str) -> float:
        sensor = depth_prefix.rsplit("/", 1)[0]
        option = f"{sensor}/option/Depth Units/value"
        if option in self.bag.connections:
            return float(self.bag.first(option).data)
        prop = f"{sensor}/property"
        if prop in self.bag.connections:
            for stamp in self.bag.stamps(prop):
                msg = self.bag.read(prop, int(stamp))
                if str(msg.key) == "Depth Units":
                    return float(msg.value)
        return DEFAULT_DEPTH_UNIT

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        depth = self._depth_raw(i)
        d = self.depth_camera
        if depth.shape != (d.height, d.width):
            raise DatasetError(f"{self.root}: {self.depth_topic} frame is {depth.shape[1]}x{depth.shape[0]}, "
                               f"its CameraInfo says {d.width}x{d.height}")
        if self._undistort_depth is not None:
            depth = self._undistort_depth.depth(depth)
        registered = register_depth(depth, d.K, self.camera.K, self.T_color_depth, (self.camera.width, self.camera.height))
        return self._color(i), registered

    def describe(self) -> list[str]:
        t = self.T_color_depth[:3, 3] * 1e3
        angle = np.degrees(np.arccos(np.clip((np.trace(self.T_color_depth[:3, :3]) - 1) / 2, -1, 1)))
        d = self.depth_camera
        return [f"{self.kind:<11} {self.root}",
                f"topics      colour {self.color_topic}, depth {self.depth_topic} ({self.depth_unit:g} m per unit)",
                f"registration depth {d.width}x{d.height} fx={d.K[0, 0]:.2f} registered into colour "
                f"(depth->colour t=[{t[0]:.1f}, {t[1]:.1f}, {t[2]:.1f}] mm, rotation {angle:.2f} deg)",
                *self._common_lines()]
