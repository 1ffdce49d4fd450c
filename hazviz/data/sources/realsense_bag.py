"""RealSense recordings (RealSense Viewer, ``rs-record``, librealsense's recorder): bags in its own layout.

librealsense up to 2.56 writes ROS 1 ``.bag`` files, 2.57 and later ROS 2 sqlite3 ``.db3`` files;
both keep each stream under ``/device_0/sensor_S/<Stream>_<i>/``:

- frames: ``image/data`` (sensor_msgs/Image; in ROS 2 files ``image/data/compressed`` and
  ``image/data/compressedDepth``, CompressedImage);
- intrinsics: ``info/camera_info`` (ROS 1 CameraInfo), ``image/camera_info`` (ROS 2 CameraInfo
  per frame) or ``camera_info`` (a ``width=..;fx=..;model=..;coeffs=..`` string);
- extrinsic: ``tf/<ref>``, the transform from the reference stream ``ref`` into this stream
  (geometry_msgs/Transform, or a ``rotation=<9, column-major>;translation=<3>`` string);
- depth unit: the depth sensor's ``option/Depth_Units/value`` (Float32 or string), or in file
  version 2 its ``property`` KeyValue ``Depth Units``.

Depth is recorded in the depth camera, so each frame is registered into the colour camera with
both intrinsics and the depth->colour extrinsic (:func:`camera.register_depth`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from hazviz.errors import DatasetError
from hazviz.data.sources.association import DEFAULT_TOLERANCE_S
from hazviz.data.sources.bag import BagIndex, BagSource, camera_model
from hazviz.data.sources.base import RecordedSource
from hazviz.data.sources.camera import CameraModel, Undistorter, quaternion_matrix, register_depth, rigid, undistortion_supported

STREAM_TOPIC = re.compile(r"^(/device_\d+/sensor_\d+/(Depth|Color)_\d+)/image/data(/compressed|/compressedDepth)?$")
DEFAULT_DEPTH_UNIT = 0.001
STRING = "std_msgs/msg/String"


def is_realsense_bag(index: BagIndex) -> bool:
    return any(STREAM_TOPIC.match(t) for t in index.connections)


def _fields(text: str) -> dict[str, str]:
    """``a=1;b=x,y`` -> {"a": "1", "b": "x,y"}."""
    return {k.strip(): v.strip() for k, _, v in (part.partition("=") for part in text.split(";")) if k.strip()}


class RealSenseBagSource(BagSource):
    """A librealsense recording: colour plus depth registered into the colour camera."""

    kind = "realsense bag"

    def __init__(self, path: str | Path, *, tolerance_s: float = DEFAULT_TOLERANCE_S,
                 annotations: str | Path | None = None, bag: BagIndex | None = None,
                 color_topic: str | None = None, depth_topic: str | None = None):
        self.root = Path(path)
        self.bag = bag if bag is not None else BagIndex(self.root)
        try:
            self.color_topic = color_topic or self._stream("Color", "--color-topic")
            self.depth_topic = depth_topic or self._stream("Depth", "--depth-topic")
            color_prefix, depth_prefix = (STREAM_TOPIC.match(t).group(1) if STREAM_TOPIC.match(t) else t.rsplit("/image", 1)[0]
                                          for t in (self.color_topic, self.depth_topic))
            self.camera = self._camera(color_prefix)
            self.depth_camera = self._camera(depth_prefix)
            if self.depth_camera.distorted and not undistortion_supported(self.depth_camera):
                raise DatasetError(f"{self.root}: the depth camera's distortion model {self.depth_camera.model!r} is not supported")
            self._undistort_depth = Undistorter(self.depth_camera) if self.depth_camera.distorted else None
            (ref_c, T_color_ref), (ref_d, T_depth_ref) = self._extrinsic(color_prefix), self._extrinsic(depth_prefix)
            if ref_c != ref_d:
                raise DatasetError(f"{self.root}: colour and depth extrinsics name different references ({ref_c}, {ref_d})")
            self.T_color_depth = T_color_ref @ np.linalg.inv(T_depth_ref)
            self.depth_unit = self._depth_unit(depth_prefix.rsplit("/", 1)[0])
            self._pair(tolerance_s)
            RecordedSource._finish_open(self, Path(annotations) if annotations is not None else None)
            self[0]
        except BaseException:
            self.bag.close()
            raise

    def _stream(self, kind: str, flag: str) -> str:
        found = sorted(t for t in self.bag.connections if (m := STREAM_TOPIC.match(t)) and m.group(2) == kind)
        if not found:
            raise DatasetError(f"{self.root}: a RealSense recording without a {kind} stream "
                               f"(image topics: {', '.join(self.bag.topics_of('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')) or 'none'})")
        if len(found) > 1:
            raise DatasetError(f"{self.root}: several {kind} streams: {', '.join(found)}; choose one with {flag}")
        return found[0]

    def _camera(self, prefix: str) -> CameraModel:
        for topic in (f"{prefix}/info/camera_info", f"{prefix}/image/camera_info"):
            if topic in self.bag.connections and self.bag.msgtype(topic) == "sensor_msgs/msg/CameraInfo":
                return camera_model(self.bag.first(topic), f"{self.root}: {topic}")
        topic = f"{prefix}/camera_info"
        if topic in self.bag.connections and self.bag.msgtype(topic) == STRING:
            f = _fields(self.bag.first(topic).data)
            try:
                K = np.array([[float(f["fx"]), 0, float(f["ppx"])], [0, float(f["fy"]), float(f["ppy"])], [0, 0, 1]])
                D = np.array([float(v) for v in f.get("coeffs", "").split(",") if v.strip()])
                return CameraModel(int(f["width"]), int(f["height"]), K, D, f.get("model", ""))
            except (KeyError, ValueError) as exc:
                raise DatasetError(f"{self.root}: {topic}: unreadable intrinsics ({exc})") from None
        raise DatasetError(f"{self.root}: RealSense recording has no intrinsics for {prefix} "
                           f"({prefix}/info/camera_info, image/camera_info or camera_info)")

    def _extrinsic(self, prefix: str) -> tuple[str, np.ndarray]:
        """(reference id, (4, 4) transform of reference-stream points into the stream under ``prefix``)."""
        tfs = sorted(t for t in self.bag.connections if t.startswith(prefix + "/tf/"))
        if not tfs:
            raise DatasetError(f"{self.root}: RealSense recording has no {prefix}/tf/<ref> extrinsic, "
                               f"so depth cannot be registered to colour")
        topic = tfs[0]
        ref = topic.rsplit("/", 1)[1].removeprefix("ref_")
        msg = self.bag.first(topic)
        try:
            if self.bag.msgtype(topic) == STRING:
                f = _fields(msg.data)
                r = [float(v) for v in f["rotation"].split(",")]
                t = [float(v) for v in f["translation"].split(",")]
                if len(r) != 9 or len(t) != 3:
                    raise ValueError(f"{len(r)} rotation and {len(t)} translation values")
                return ref, rigid(np.array(r).reshape(3, 3).T, t)  # librealsense stores rotations column-major
            q, t = msg.rotation, msg.translation
            return ref, rigid(quaternion_matrix(q.x, q.y, q.z, q.w), [t.x, t.y, t.z])
        except (KeyError, ValueError, AttributeError) as exc:
            raise DatasetError(f"{self.root}: {topic}: unreadable extrinsic ({exc})") from None

    def _depth_unit(self, sensor: str) -> float:
        for topic in (f"{sensor}/option/Depth_Units/value", f"{sensor}/option/Depth Units/value"):
            if topic in self.bag.connections:
                value = self.bag.first(topic).data
                try:
                    return float(value)
                except ValueError:
                    raise DatasetError(f"{self.root}: {topic}: depth unit {value!r} is not a number") from None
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
