"""Writers of small recordings for the tests: ROS 1 and ROS 2 (sqlite3, mcap) bags through rosbags'
own writers, RealSense-layout bags with unaligned depth, and TUM RGB-D folders.

Frames come from the tests' renderer (:mod:`scenes`); each writer takes plain arrays so a test can
compare what a source reads back against exactly what went in.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Iterable

import cv2
import numpy as np

import scenes

PERIOD_NS = 33_333_333  # 30 fps
START_NS = 1_700_000_000_000_000_000
COLOR = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
INFO = "/camera/color/camera_info"


def board_scene(yaw: float) -> list[scenes.PlaneSpec]:
    """A board at ``yaw`` 1.4 m away in front of a wall, above a floor: three planes to find."""
    return scenes.board_wall_floor(yaw, 1.4, 0.6, gap=0.3, camera_height=0.7)


def render_frames(n: int, K: np.ndarray, size: tuple[int, int], yaws: Iterable[float] | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """(rgb, depth metres) of ``n`` frames, the board yawing through ``yaws`` (default -30..30)."""
    yaws = list(yaws) if yaws is not None else list(np.linspace(-30, 30, n))
    out = []
    for i in range(n):
        rgb, depth, _ = scenes.render(board_scene(yaws[i % len(yaws)]), K, size)
        out.append((rgb, depth))
    return out


@functools.lru_cache(maxsize=None)
def typestore(ros2: bool):
    """One typestore per ROS version, so types registered once are known to every writer."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)


def header(ts, stamp_ns: int, frame_id: str = "camera_color_optical_frame"):
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__:
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def image(ts, stamp_ns: int, array: np.ndarray, encoding: str):
    """sensor_msgs/Image of ``array`` (uint8 (H, W[, C]), uint16 or float32 (H, W)), little-endian."""
    a = np.ascontiguousarray(array)
    h, w = a.shape[:2]
    step = a.strides[0]
    return ts.types["sensor_msgs/msg/Image"](header=header(ts, stamp_ns), height=h, width=w, encoding=encoding,
                                             is_bigendian=0, step=step, data=np.frombuffer(a.tobytes(), np.uint8))


def color_image(ts, stamp_ns: int, rgb: np.ndarray, encoding: str = "rgb8"):
    conv = {"rgb8": None, "bgr8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGB2RGBA, "bgra8": cv2.COLOR_RGB2BGRA,
            "mono8": cv2.COLOR_RGB2GRAY}[encoding]
    return image(ts, stamp_ns, rgb if conv is None else cv2.cvtColor(rgb, conv), encoding)


def depth_image(ts, stamp_ns: int, depth_m: np.ndarray, encoding: str = "16UC1"):
    if encoding in ("16UC1", "mono16"):
        return image(ts, stamp_ns, np.round(depth_m * 1000).astype(np.uint16), encoding)
    if encoding == "32FC1":
        return image(ts, stamp_ns, np.where(depth_m > 0, depth_m, np.nan).astype(np.float32), encoding)
    return image(ts, stamp_ns, depth_m.astype(np.float64), encoding)  # an unsupported one, for the error tests


def compressed_image(ts, stamp_ns: int, rgb: np.ndarray, fmt: str = "jpeg"):
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, 95] if fmt == "jpeg" else [])
    assert ok
    return ts.types["sensor_msgs/msg/CompressedImage"](header=header(ts, stamp_ns), format=f"rgb8; {fmt} compressed bgr8",
                                                       data=buf.reshape(-1))


def compressed_depth(ts, stamp_ns: int, depth_m: np.ndarray):
    """image_transport's compressedDepth of 16UC1: a 12-byte config header, then a 16-bit PNG."""
    ok, buf = cv2.imencode(".png", np.round(depth_m * 1000).astype(np.uint16))
    assert ok
    head = np.zeros(12, np.uint8)
    return ts.types["sensor_msgs/msg/CompressedImage"](header=header(ts, stamp_ns), format="16UC1; compressedDepth png",
                                                       data=np.concatenate([head, buf.reshape(-1)]))


def camera_info(ts, stamp_ns: int, K: np.ndarray, size: tuple[int, int], D=(0, 0, 0, 0, 0), model: str = "plumb_bob"):
    T = ts.types
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    P = np.hstack([K, np.zeros((3, 1))]).reshape(-1)
    arrays = dict(D=np.asarray(D, np.float64), K=np.asarray(K, np.float64).reshape(-1), R=np.eye(3).reshape(-1), P=P)
    if "k" in T["sensor_msgs/msg/CameraInfo"].__dataclass_fields__:
        arrays = {k.lower(): v for k, v in arrays.items()}
    return T["sensor_msgs/msg/CameraInfo"](header=header(ts, stamp_ns), height=size[1], width=size[0],
                                           distortion_model=model, binning_x=0, binning_y=0, roi=roi, **arrays)


def write_bag(path: Path, storage: str, messages: list[tuple[str, str, int, Any]]) -> Path:
    """Write (topic, msgtype, record time ns, message) in time order. ``storage``: ros1, sqlite3 or mcap."""
    ros2 = storage != "ros1"
    ts = typestore(ros2)
    messages = sorted(messages, key=lambda m: m[2])
    if ros2:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
    else:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
    with writer as w:
        conns: dict[str, Any] = {}
        for topic, msgtype, _, _ in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
        for topic, msgtype, stamp, msg in messages:
            raw = ts.serialize_cdr(msg, msgtype) if ros2 else ts.serialize_ros1(msg, msgtype)
            w.write(conns[topic], stamp, raw)
    return path


def rgbd_messages(frames, K: np.ndarray, ros2: bool, *, color_encoding: str = "rgb8", depth_encoding: str = "16UC1",
                  compressed: str | None = None, depth_offsets_ns=None, D=(0, 0, 0, 0, 0), with_info: bool = True,
                  color_topic: str = COLOR, depth_topic: str = DEPTH, info_topic: str = INFO,
                  color_latency_ns: int = 0) -> list[tuple]:
    """The messages of a RealSense-wrapper-like recording of ``frames`` (aligned depth). Header
    stamps are the sensor times; colour is recorded ``color_latency_ns`` after its stamp (a big
    image arrives late), depth at its stamp."""
    ts = typestore(ros2)
    h, w = frames[0][0].shape[:2]
    msgs = []
    if with_info:
        msgs.append((info_topic, "sensor_msgs/msg/CameraInfo", START_NS - 1, camera_info(ts, START_NS, K, (w, h), D)))
    for i, (rgb, depth) in enumerate(frames):
        t = START_NS + i * PERIOD_NS
        tr = t + color_latency_ns
        if compressed:
            msgs.append((color_topic, "sensor_msgs/msg/CompressedImage", tr, compressed_image(ts, t, rgb, compressed)))
        else:
            msgs.append((color_topic, "sensor_msgs/msg/Image", tr, color_image(ts, t, rgb, color_encoding)))
        td = t + (int(depth_offsets_ns[i % len(depth_offsets_ns)]) if depth_offsets_ns is not None else 0)
        if depth_encoding == "compressedDepth":
            msgs.append((depth_topic, "sensor_msgs/msg/CompressedImage", td, compressed_depth(ts, td, depth)))
        else:
            msgs.append((depth_topic, "sensor_msgs/msg/Image", td, depth_image(ts, td, depth, depth_encoding)))
    return msgs


def write_rgbd_bag(path: Path, storage: str, frames, K: np.ndarray, **kw: Any) -> Path:
    return write_bag(path, storage, rgbd_messages(frames, K, storage != "ros1", **kw))


# ------------------------------------------------------------------------- RealSense layout
STREAM_INFO_MSG = "uint32 fps\nstring encoding\nbool is_recommended\n"


def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method, w >= 0 branch suffices for small rotations)."""
    w = np.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    return ((R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w)


def write_realsense_bag(path: Path, color_frames: list[np.ndarray], depth_frames: list[np.ndarray], K_color: np.ndarray,
                        K_depth: np.ndarray, T_color_depth: np.ndarray, *, depth_unit: float = 0.001,
                        depth_offsets_ns=None, file_version: int = 2, color_D=(0, 0, 0, 0, 0)) -> Path:
    """A ROS 1 bag in librealsense's layout: depth (sensor_0, the extrinsic reference) and colour
    (sensor_1) with their StreamInfo and CameraInfo. ``T_color_depth`` maps depth-camera points into
    the colour camera: librealsense's ``tf/<ref>`` of a stream is the transform from the reference
    stream (here depth) into that stream."""
    ts = typestore(False)
    if "realsense_msgs/msg/StreamInfo" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg(STREAM_INFO_MSG, "realsense_msgs/msg/StreamInfo"))
    T = ts.types
    static = 1  # librealsense's static-information time; ROS 1 times must be > 0
    d_pre, c_pre = "/device_0/sensor_0/Depth_0", "/device_0/sensor_1/Color_0"
    hc, wc = color_frames[0].shape[:2]
    hd, wd = depth_frames[0].shape[:2]

    def tf(M: np.ndarray):
        x, y, z, w = _quaternion(M[:3, :3])
        return T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=float(M[0, 3]), y=float(M[1, 3]), z=float(M[2, 3])),
            rotation=T["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)))

    kv = T["diagnostic_msgs/msg/KeyValue"]
    msgs: list[tuple] = [
        ("/file_version", "std_msgs/msg/UInt32", static, T["std_msgs/msg/UInt32"](data=file_version)),
        ("/device_0/info", "diagnostic_msgs/msg/KeyValue", static, kv(key="Name", value="Intel RealSense D435")),
        ("/device_0/sensor_0/info", "diagnostic_msgs/msg/KeyValue", static, kv(key="Name", value="Stereo Module")),
        ("/device_0/sensor_1/info", "diagnostic_msgs/msg/KeyValue", static, kv(key="Name", value="RGB Camera")),
        (f"{d_pre}/info/camera_info", "sensor_msgs/msg/CameraInfo", static,
         camera_info(ts, 0, K_depth, (wd, hd), model="Brown Conrady")),
        (f"{c_pre}/info/camera_info", "sensor_msgs/msg/CameraInfo", static,
         camera_info(ts, 0, K_color, (wc, hc), D=color_D, model="Inverse Brown Conrady")),
        (f"{d_pre}/info", "realsense_msgs/msg/StreamInfo", static,
         T["realsense_msgs/msg/StreamInfo"](fps=30, encoding="mono16", is_recommended=True)),
        (f"{c_pre}/info", "realsense_msgs/msg/StreamInfo", static,
         T["realsense_msgs/msg/StreamInfo"](fps=30, encoding="rgb8", is_recommended=True)),
        (f"{d_pre}/tf/0", "geometry_msgs/msg/Transform", static, tf(np.eye(4))),
        (f"{c_pre}/tf/0", "geometry_msgs/msg/Transform", static, tf(T_color_depth)),
    ]
    if file_version >= 3:
        msgs.append(("/device_0/sensor_0/option/Depth_Units/value", "std_msgs/msg/Float32", static,
                     T["std_msgs/msg/Float32"](data=depth_unit)))
    else:
        msgs.append(("/device_0/sensor_0/property", "diagnostic_msgs/msg/KeyValue", static,
                     kv(key="Depth Units", value=f"{depth_unit:.6f}")))
    for i, (rgb, depth) in enumerate(zip(color_frames, depth_frames)):
        t = 10**9 + i * PERIOD_NS  # librealsense records time since the recording started
        td = t + (int(depth_offsets_ns[i % len(depth_offsets_ns)]) if depth_offsets_ns is not None else 0)
        msgs.append((f"{c_pre}/image/data", "sensor_msgs/msg/Image", t, color_image(ts, t, rgb, "rgb8")))
        msgs.append((f"{d_pre}/image/data", "sensor_msgs/msg/Image", td,
                     image(ts, td, np.round(depth / depth_unit).astype(np.uint16), "mono16")))
        msgs.append((f"{c_pre}/image/metadata", "diagnostic_msgs/msg/KeyValue", t, kv(key="frame_timestamp", value=str(t))))
    return write_bag(path, "ros1", msgs)


def planes_in(planes: list[scenes.PlaneSpec], T: np.ndarray) -> list[scenes.PlaneSpec]:
    """The same planes seen from a camera whose points are ``T @ p`` of the original camera's."""
    R, t = T[:3, :3], T[:3, 3]
    return [scenes.PlaneSpec(center=R @ p.center + t, axes=R @ p.axes, half=p.half, texture=p.texture) for p in planes]


# ------------------------------------------------------------------------------------ TUM
def write_tum(root: Path, frames, *, depth_offsets_s=(0.0,), K: np.ndarray | None = None, start_s: float = 1305031102.0,
              period_s: float = 1 / 30) -> Path:
    """A TUM RGB-D folder: rgb.txt, depth.txt, rgb/*.png, depth/*.png (5000 per metre);
    ``camera_intrinsic.json`` when ``K`` is given."""
    from hazviz.data.sources.folder import write_intrinsics

    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    rgb_lines, depth_lines = ["# color images", "# file: 'synthetic'", "# timestamp filename"], ["# depth maps", "# timestamp filename"]
    for i, (rgb, depth) in enumerate(frames):
        tc = start_s + i * period_s
        td = tc + depth_offsets_s[i % len(depth_offsets_s)]
        cname, dname = f"rgb/{tc:.6f}.png", f"depth/{td:.6f}.png"
        cv2.imwrite(str(root / cname), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / dname), np.round(depth * 5000).astype(np.uint16))
        rgb_lines.append(f"{tc:.6f} {cname}")
        depth_lines.append(f"{td:.6f} {dname}")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n", encoding="utf-8")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n", encoding="utf-8")
    if K is not None:
        h, w = frames[0][0].shape[:2]
        write_intrinsics(root / "camera_intrinsic.json", w, h, K, 5000.0)
    return root


# ----------------------------------------------------------- the RealSense test rig, one place
RS_SIZE, RS_DEPTH_SIZE = (320, 240), (256, 192)
RS_K_COLOR = scenes.intrinsics(*RS_SIZE, f=300.0)
RS_K_DEPTH = np.array([[230.0, 0, 127.3], [0, 231.0, 95.8], [0, 0, 1]])
RS_YAWS = (-30.0, 0.0, 30.0)


def rs_depth_from_color() -> np.ndarray:
    """(4, 4) colour-camera points -> depth-camera points: a 50 mm baseline and a 2.6 deg turn."""
    from hazviz.data.sources.camera import quaternion_matrix, rigid

    return rigid(quaternion_matrix(0.01, -0.02, 0.005, 1.0), [-0.05, 0.004, 0.006])


def rs_frames(yaws=RS_YAWS) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per yaw: (colour (H, W, 3), depth-camera depth (h, w) m, exact colour-camera depth (H, W) m,
    plane label (H, W) of the colour camera: 0 board, 1 wall, 2 floor, -1 none)."""
    T = rs_depth_from_color()
    out = []
    for yaw in yaws:
        planes = board_scene(yaw)
        rgb, exact, label = scenes.render(planes, RS_K_COLOR, RS_SIZE)
        _, depth, _ = scenes.render(planes_in(planes, T), RS_K_DEPTH, RS_DEPTH_SIZE)
        out.append((rgb, depth, exact, label))
    return out
