"""Decoding of ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage`` into the pipeline's arrays.

Colour comes out as (H, W, 3) uint8 RGB, depth as (H, W) float32 metres with 0 = no measurement
(the 16-bit markers 0 and 65535 and float NaN or infinity: :mod:`hazviz.data.depth_values`).
Every unsupported encoding raises :class:`DatasetError` naming the topic and the encoding.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from hazviz.data.depth_values import clean_metres, raw_depth_metres
from hazviz.data.image_header import check_size, checked_image
from hazviz.errors import DatasetError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE, COMPRESSED)
COLOR_ENCODINGS = {"rgb8": (3, None), "bgr8": (3, cv2.COLOR_BGR2RGB), "rgba8": (4, cv2.COLOR_RGBA2RGB),
                   "bgra8": (4, cv2.COLOR_BGRA2RGB), "mono8": (1, cv2.COLOR_GRAY2RGB), "8uc1": (1, cv2.COLOR_GRAY2RGB),
                   "8uc3": (3, cv2.COLOR_BGR2RGB)}  # OpenCV's unnamed 3-channel images are BGR
COMPRESSED_DEPTH_HEADER = 12  # image_transport's compressedDepth: int32 format, float32 quant A, B


def _pixels(msg: Any, where: str, channels: int, dtype: np.dtype) -> np.ndarray:
    """The (H, W[, C]) array of a raw Image, honouring ``step`` padding and endianness."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    data = np.asarray(msg.data, np.uint8)
    row = w * channels * item
    check_size(w, h, where)
    if step < row or data.size < step * h:
        raise DatasetError(f"{where}: image data does not match its header ({w}x{h}, step {step}, {data.size} bytes)")
    rows = data[: step * h].reshape(h, step)[:, :row]
    order = ">" if int(msg.is_bigendian) else "<"
    arr = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order) if item > 1 else dtype)
    arr = arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)
    return arr.astype(np.dtype(dtype).newbyteorder("="), copy=False)


def decode_color(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an Image (rgb8, bgr8, rgba8, bgra8, mono8) or a jpeg/png CompressedImage."""
    if msgtype == COMPRESSED:
        data = np.asarray(msg.data, np.uint8)
        checked_image(data.tobytes(), where)
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint8:
            raise DatasetError(f"{where}: cannot decode the compressed colour image (format {msg.format!r}; jpeg and png are supported)")
        if img.ndim == 2:
            return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        # image_transport's format string names the original encoding; the codec always holds BGR(A).
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    enc = str(msg.encoding).lower()
    if enc not in COLOR_ENCODINGS:
        raise DatasetError(f"{where}: colour encoding {msg.encoding!r} is not supported "
                           f"(supported: rgb8, bgr8, rgba8, bgra8, mono8, or a jpeg/png CompressedImage)")
    channels, conversion = COLOR_ENCODINGS[enc]
    img = _pixels(msg, where, channels, np.uint8)
    return np.ascontiguousarray(img) if conversion is None else cv2.cvtColor(img, conversion)


def decode_depth(msg: Any, msgtype: str, where: str, depth_unit: float = 0.001) -> np.ndarray:
    """(H, W) float32 metres of a 16UC1/mono16 (``depth_unit`` metres per count, millimetres by default)
    or 32FC1 (metres) Image, or a compressedDepth / png CompressedImage."""
    if msgtype == COMPRESSED:
        return _decode_compressed_depth(msg, where, depth_unit)
    enc = str(msg.encoding)
    if enc.lower() in ("16uc1", "mono16"):
        return raw_depth_metres(_pixels(msg, where, 1, np.uint16), 1.0 / depth_unit)
    if enc.lower() == "32fc1":
        return clean_metres(_pixels(msg, where, 1, np.float32))
    raise DatasetError(f"{where}: depth encoding {enc!r} is not supported "
                       f"(supported: 16UC1 or mono16 in millimetres, 32FC1 in metres, compressedDepth)")


def _decode_compressed_depth(msg: Any, where: str, depth_unit: float) -> np.ndarray:
    fmt = str(msg.format)
    raw = np.asarray(msg.data, np.uint8)
    if "compresseddepth" in fmt.lower():
        header, payload = raw[:COMPRESSED_DEPTH_HEADER], raw[COMPRESSED_DEPTH_HEADER:]
        if raw.size <= COMPRESSED_DEPTH_HEADER:
            raise DatasetError(f"{where}: compressedDepth message is too short ({raw.size} bytes)")
        checked_image(payload.tobytes(), where)
        img = cv2.imdecode(payload, cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype != np.uint16 or img.ndim != 2:
            raise DatasetError(f"{where}: cannot decode the compressedDepth image (format {fmt!r}; only png is supported)")
        if fmt.split(";")[0].strip().upper() == "32FC1":
            # image_transport quantises inverse depth: q = A / z + B, so z = A / (q - B); q = 0 is no depth.
            quant_a, quant_b = np.frombuffer(header.tobytes()[4:12], "<f4")
            q = img.astype(np.float32)
            with np.errstate(divide="ignore"):
                z = np.float32(quant_a) / (q - np.float32(quant_b))
            return clean_metres(np.where(img > 0, z, 0))
        return raw_depth_metres(img, 1.0 / depth_unit)
    checked_image(raw.tobytes(), where)
    img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    if img is not None and img.dtype == np.uint16 and img.ndim == 2:
        return raw_depth_metres(img, 1.0 / depth_unit)
    raise DatasetError(f"{where}: compressed depth format {fmt!r} is not supported (a 16-bit png or compressedDepth png)")
