"""Write the two genuine librealsense recordings the tests read, through pyrealsense2's software
device and recorder: the frames of ``bags.rs_frames()`` (colour 320x240, depth 256x192 in its own
camera, the known extrinsic ``bags.rs_depth_from_color()``).

librealsense up to 2.56 records ROS 1 ``.bag`` files, 2.57 and later ROS 2 ``.db3`` files, so run
it once with each (from the repository root; pyrealsense2 is not a test dependency):

    pip install --target /tmp/rs256 pyrealsense2==2.56.5.9235
    PYTHONPATH=.:tests:/tmp/rs256 python tests/data/realsense/make_recordings.py tests/data/realsense/librealsense-2.56.bag
    pip install --target /tmp/rs259 pyrealsense2==2.59.1.11053
    PYTHONPATH=.:tests:/tmp/rs259 python tests/data/realsense/make_recordings.py tests/data/realsense/librealsense-2.59.db3
"""

import gc
import sys
import time
from pathlib import Path

import numpy as np
import pyrealsense2 as rs

import bags


def intrinsics(K: np.ndarray, size: tuple[int, int]):
    i = rs.intrinsics()
    i.width, i.height = size
    i.fx, i.fy, i.ppx, i.ppy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    i.model, i.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    return i


def stream(kind, uid: int, size: tuple[int, int], bpp: int, fmt, K: np.ndarray):
    v = rs.video_stream()
    v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, size[0], size[1], 30, bpp, fmt
    v.intrinsics = intrinsics(K, size)
    return v


def write(path: str, depth_unit: float = 0.001, yaws=bags.RS_YAWS) -> None:
    dev = rs.software_device()
    for key, value in ((rs.camera_info.name, "Intel RealSense D435"), (rs.camera_info.serial_number, "012345678901"),
                       (rs.camera_info.product_line, "D400"), (rs.camera_info.firmware_version, "5.13.0.50")):
        dev.register_info(key, value)  # Open3D's RSBagReader refuses a recording without them
    depth_sensor, color_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
    dp = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, bags.RS_DEPTH_SIZE, 2, rs.format.z16, bags.RS_K_DEPTH))
    cp = color_sensor.add_video_stream(stream(rs.stream.color, 1, bags.RS_SIZE, 3, rs.format.rgb8, bags.RS_K_COLOR))
    depth_sensor.add_read_only_option(rs.option.depth_units, depth_unit)
    T = np.linalg.inv(bags.rs_depth_from_color())  # depth -> colour
    e = rs.extrinsics()
    e.rotation = [float(v) for v in T[:3, :3].T.reshape(-1)]  # column-major
    e.translation = [float(v) for v in T[:3, 3]]
    dp.register_extrinsics_to(cp, e)
    recorder = rs.recorder(path, dev)
    depth_sensor.open(dp), color_sensor.open(cp)
    queue = rs.frame_queue(100)
    depth_sensor.start(queue), color_sensor.start(queue)
    alive = []  # the software frames point into these buffers until the recorder has written them
    for i, (rgb, depth, _, _) in enumerate(bags.rs_frames(yaws)):
        for sensor, profile, pixels, bpp in ((depth_sensor, dp, np.round(depth / depth_unit).astype(np.uint16), 2),
                                             (color_sensor, cp, np.ascontiguousarray(rgb), 3)):
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = pixels, pixels.shape[1] * bpp, bpp
            f.timestamp, f.domain, f.frame_number = 1000.0 * i / 30, rs.timestamp_domain.hardware_clock, i
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
            alive.append(pixels)
        time.sleep(0.033)
    time.sleep(0.2)
    depth_sensor.stop(), color_sensor.stop(), depth_sensor.close(), color_sensor.close()
    del recorder
    gc.collect()


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.unlink(missing_ok=True)
    write(str(out))
    print(f"{out}: {out.stat().st_size} bytes, pyrealsense2 {getattr(rs, '__version__', '< 2.57')}")
