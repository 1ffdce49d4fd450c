"""ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 or mcap) as frame sources, read with ``rosbags``.

Opening a bag reads its index only: the record time of every message on the chosen topics,
without their payloads (ROS 1: the bag's own index records; sqlite3: the timestamp column; mcap:
the chunks' message indexes). Frame ``i`` then reads exactly its colour and depth messages by
record time, so stepping backwards or jumping never replays the bag.

Colour and depth pair by header stamp (the sensor's time) where each message's header can be
read from its first bytes without its payload (uncompressed ROS 1 chunks, sqlite3, uncompressed
mcap chunks), else by record time: the nearest depth within a tolerance, see
:mod:`hazviz.data.sources.association`. A frame's stem is the colour stamp it was paired by.
"""

from __future__ import annotations

import functools
import re
import struct
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from hazviz.data.sources.folder import read_intrinsics
from hazviz.errors import DatasetError
from hazviz.data.sources.association import DEFAULT_TOLERANCE_S, associate
from hazviz.data.sources.base import RecordedSource, stamp_stem
from hazviz.data.sources.camera import CameraModel
from hazviz.data.sources.encodings import COMPRESSED, IMAGE, IMAGE_TYPES, decode_color, decode_depth

CAMERA_INFO = "sensor_msgs/msg/CameraInfo"


def reindex_hint(ros2: bool) -> str:
    return f"truncated or damaged? `{'ros2 bag reindex' if ros2 else 'rosbag reindex'}` repairs an unfinished recording"


def is_ros2_bag(path: Path) -> bool:
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (path.is_file() and path.suffix in (".db3", ".mcap"))


@functools.lru_cache(maxsize=None)
def typestore(ros2: bool) -> Any:
    """One typestore per ROS version and process: rosbags compiles a deserialiser per message type
    on first use (about 80 ms for the types a recording needs), so every bag after the first reuses them."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)


class BagIndex:
    """One opened ROS 1 or ROS 2 bag: its topics, and messages fetched by topic and record time."""

    def __init__(self, path: Path):
        self.path = path
        self.ros2 = is_ros2_bag(path)
        if self.ros2:  # outside the try: without rosbags, hazviz.cli names the bags extra
            from rosbags.rosbag2 import Reader
        else:
            from rosbags.rosbag1 import Reader
        try:
            self.reader = Reader(path)
            self.reader.open()
        except DatasetError:
            raise
        except Exception as exc:  # rosbags raises ReaderError, but a cut file can fail anywhere in parsing
            raise DatasetError(f"{path}: cannot read the bag ({_reason(exc)}); {reindex_hint(self.ros2)}") from None
        self.typestore = typestore(self.ros2)
        self.connections: dict[str, list[Any]] = {}
        for c in self.reader.connections:
            self.connections.setdefault(c.topic, []).append(c)
        self._stamps: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._lock = threading.Lock()

    def msgtype(self, topic: str) -> str:
        return self.connections[topic][0].msgtype

    def topics_of(self, *msgtypes: str) -> list[str]:
        return sorted(t for t, cs in self.connections.items() if cs[0].msgtype in msgtypes)

    def stamps(self, topic: str) -> np.ndarray:
        """(N,) int64 sorted record times (ns) of every message on ``topic``, payloads unread."""
        return self._indexed(topic)[0]

    def header_stamps(self, topic: str) -> np.ndarray | None:
        """(N,) int64 header stamps (ns) of the messages of :meth:`stamps`, in that order, read from
        each message's first bytes; None where that would mean decompressing chunks (the payloads)."""
        headers = self._indexed(topic)[1]
        return None if (headers < 0).any() else headers

    def _indexed(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        if topic not in self._stamps:
            try:
                pairs = np.asarray(self._index(topic), np.int64).reshape(-1, 2)
            except DatasetError:
                raise
            except Exception as exc:
                raise DatasetError(f"{self.path}: cannot read the index of {topic} ({_reason(exc)}); {reindex_hint(self.ros2)}") from None
            pairs = pairs[np.argsort(pairs[:, 0], kind="stable")]
            self._stamps[topic] = (pairs[:, 0].copy(), pairs[:, 1].copy())
        return self._stamps[topic]

    def _index(self, topic: str) -> list[tuple[int, int]]:
        """(record time, header stamp or -1) of each message on ``topic``; both in ns."""
        conns = self.connections[topic]
        if not self.ros2:
            from rosbags.rosbag1.reader import decompressors

            plain = decompressors["none"]
            with open(self.path, "rb") as f:
                return [(e.time, _ros1_header_stamp(f, chunk.datapos + e.offset) if chunk.decompressor is plain else -1)
                        for c in conns for e in self.reader.indexes[c.id] if (chunk := self.reader.chunks[e.chunk_pos])]
        storage = self.reader.storage
        out: list[tuple[int, int]] = []
        for part in getattr(storage, "storages", [storage]):
            if hasattr(part, "dbconn"):  # sqlite3: the timestamp column and each blob's first bytes
                db = part.dbconn
                rows = list(db.execute("SELECT m.rowid, m.timestamp FROM messages m JOIN topics t ON m.topic_id = t.id "
                                       "WHERE t.name = ?", (topic,)))
                # Incremental blob reads: SQL's substr() would load each whole image to cut 12 bytes.
                for rowid, t in rows:
                    with db.blob_open("main", "messages", "data", rowid, False) as blob:
                        out.append((int(t), _cdr_stamp(blob.read(12))))
            elif getattr(part, "chunks", None):  # mcap: the message index after each chunk
                out.extend(_mcap_index(part, topic))
            else:  # an unchunked mcap has no index: read through it once
                ids = {c.id for c in part.connections if c.topic == topic}
                out.extend((t, _cdr_stamp(raw[:12])) for c, t, raw in part.messages([c for c in part.connections if c.id in ids]))
        return out

    def read(self, topic: str, stamp: int) -> Any:
        """The deserialised message on ``topic`` recorded at ``stamp`` ns. Thread-safe: the reader
        keeps one file position and a decompressed-chunk cache."""
        try:
            with self._lock:
                found = next(self.reader.messages(connections=self.connections[topic], start=int(stamp),
                                                  stop=int(stamp) + 1), None)
            if found is not None:
                return self._deserialize(found[2], found[0].msgtype)
        except DatasetError:
            raise
        except Exception as exc:
            raise DatasetError(f"{self.path}: cannot read {topic} at {stamp_stem(int(stamp))} ({_reason(exc)}); {reindex_hint(self.ros2)}") from None
        raise DatasetError(f"{self.path}: no message on {topic} at {stamp_stem(int(stamp))}; {reindex_hint(self.ros2)}")

    def first(self, topic: str) -> Any:
        stamps = self.stamps(topic)
        if not len(stamps):
            raise DatasetError(f"{self.path}: topic {topic} holds no message")
        return self.read(topic, int(stamps[0]))

    def _deserialize(self, raw: bytes, msgtype: str) -> Any:
        if self.ros2:
            return self.typestore.deserialize_cdr(raw, msgtype)
        if msgtype == IMAGE:
            # librealsense appends bytes after a standard Image, which rosbags' strict size check refuses.
            return ros1_image(raw)
        return self.typestore.deserialize_ros1(raw, msgtype)

    def close(self) -> None:
        try:
            self.reader.close()
        except Exception:
            pass


def ros1_image(raw: bytes) -> SimpleNamespace:
    """A ROS 1 sensor_msgs/Image from its wire bytes; bytes after ``data`` are ignored."""
    buf = memoryview(raw)
    seq, sec, nsec, n = struct.unpack_from("<IIII", buf, 0)
    o = 16 + n
    frame_id = bytes(buf[16:o]).decode("utf-8", "replace")
    height, width, n = struct.unpack_from("<III", buf, o)
    encoding = bytes(buf[o + 12:o + 12 + n]).decode("ascii", "replace")
    o += 12 + n
    is_bigendian, step, n = struct.unpack_from("<BII", buf, o)
    o += 9
    if o + n > len(raw):
        raise ValueError(f"Image data of {n} bytes runs past the message's {len(raw)}")
    stamp = SimpleNamespace(sec=sec, nanosec=nsec)
    return SimpleNamespace(header=SimpleNamespace(seq=seq, stamp=stamp, frame_id=frame_id), height=height, width=width,
                           encoding=encoding, is_bigendian=is_bigendian, step=step,
                           data=np.frombuffer(raw, np.uint8, count=n, offset=o))


def _reason(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


def _ros1_header_stamp(f: Any, pos: int) -> int:
    """The header stamp of the ROS 1 message record at file offset ``pos`` of an uncompressed chunk
    (connection records may come first), from its first 12 data bytes (seq, sec, nsec); -1 if none."""
    f.seek(pos)
    for _ in range(8):
        head = f.read(4)
        if len(head) < 4:
            return -1
        fields = f.read(struct.unpack("<I", head)[0])
        op, i = None, 0
        while i + 4 <= len(fields):
            n = struct.unpack_from("<I", fields, i)[0]
            name, _, value = fields[i + 4:i + 4 + n].partition(b"=")
            if name == b"op" and value:
                op = value[0]
            i += 4 + n
        size = struct.unpack("<I", f.read(4))[0]
        if op == 0x02:  # message data
            data = f.read(min(size, 12))
            if len(data) < 12:
                return -1
            _, sec, nsec = struct.unpack("<III", data)
            return sec * 1_000_000_000 + nsec
        f.seek(size, 1)  # a connection record: skip it
    return -1


def _cdr_stamp(head: bytes) -> int:
    """The header stamp of a CDR-serialised message with a std_msgs/Header first; -1 if too short."""
    if len(head) < 12:
        return -1
    sec, nsec = struct.unpack_from("<iI" if head[1] == 1 else ">iI", head, 4)
    return sec * 1_000_000_000 + nsec


def _mcap_index(part: Any, topic: str) -> list[tuple[int, int]]:
    """(record time, header stamp or -1) of ``topic`` from an mcap's MessageIndex records (op 0x07:
    uint64 length, uint16 channel, uint32 byte length, then (uint64 log time, uint64 offset) pairs).
    The header stamp is read in place in uncompressed chunks (the records start after the chunk's
    op, length, three uint64, uint32 crc, compression string and uint64 size)."""
    ids = {cid for cid, ch in part.channels.items() if ch.topic == topic}
    bio = part.bio
    out: list[tuple[int, int]] = []
    for chunk in part.chunks:
        records = chunk.chunk_start_offset + 9 + 40 + len(chunk.compression)
        for cid, offset in chunk.message_index_offsets.items():
            if cid not in ids:
                continue
            bio.seek(offset)
            head = bio.read(15)
            if len(head) < 15 or head[0] != 0x07:
                raise DatasetError(f"{part.path}: message index of {topic} is damaged")
            count = struct.unpack_from("<I", head, 11)[0] // 16
            pairs = np.frombuffer(bio.read(count * 16), "<u8").reshape(-1, 2)
            if len(pairs) != count:
                raise DatasetError(f"{part.path}: message index of {topic} is cut short")
            for log_time, at in pairs:
                stamp = -1
                if not chunk.compression:
                    bio.seek(records + int(at))
                    record = bio.read(31 + 12)  # op, length, channel, sequence, log and publish time, data
                    stamp = _cdr_stamp(record[31:]) if len(record) == 43 and record[0] == 0x05 else -1
                out.append((int(log_time), stamp))
    return out


def camera_model(info: Any, where: str) -> CameraModel:
    """A :class:`CameraModel` from a ROS 1 (``K D``) or ROS 2 (``k d``) CameraInfo message."""
    K = np.asarray(getattr(info, "K", getattr(info, "k", None)), np.float64).reshape(-1)
    D = np.asarray(getattr(info, "D", getattr(info, "d", [])), np.float64).reshape(-1)
    if K.size != 9 or K[0] <= 0 or K[4] <= 0 or int(info.width) <= 0 or int(info.height) <= 0:
        raise DatasetError(f"{where}: CameraInfo has no usable intrinsics (K={K.tolist()}, {info.width}x{info.height})")
    return CameraModel(int(info.width), int(info.height), K.reshape(3, 3), D, str(info.distortion_model))


# ---------------------------------------------------------------------------------- topics
def _base(topic: str) -> str:
    """A topic without its image_transport suffix: ``/a/image_raw/compressed`` -> ``/a/image_raw``."""
    return re.sub(r"/(compressed|compressedDepth|theora)$", "", topic)


def _pick(kind: str, ranked: list[tuple[int, str]], path: Path, flag: str, everything: list[str]) -> str:
    if not ranked:
        raise DatasetError(f"{path}: no {kind} image topic (sensor_msgs/Image or CompressedImage); "
                           f"image topics: {', '.join(everything) or 'none'}")
    best = min(r for r, _ in ranked)
    top = [t for r, t in ranked if r == best]
    if len(top) > 1:
        raise DatasetError(f"{path}: several {kind} topics could be meant: {', '.join(top)}; choose one with {flag}")
    return top[0]


def choose_image_topics(index: BagIndex, color: str | None, depth: str | None) -> tuple[str, str]:
    """(colour topic, depth topic): the user's choice, else the unambiguous best by name.

    Depth topics have ``depth`` in their name; aligned-to-colour ones (the RealSense wrapper's
    ``aligned_depth_to_color``, openni's ``depth_registered``) rank first. Colour is every other
    image topic; names with ``color``/``rgb`` rank first, and a raw Image beats its own
    ``/compressed`` twin (the same stream, lossless).
    """
    images = index.topics_of(*IMAGE_TYPES)
    for topic, flag in ((color, "--color-topic"), (depth, "--depth-topic")):
        if topic is not None and topic not in images:
            raise DatasetError(f"{index.path}: {flag} {topic} is not an image topic of the bag; image topics: "
                               f"{', '.join(images) or 'none'}")
    if not images:
        raise DatasetError(f"{index.path}: no image topic (sensor_msgs/Image or CompressedImage) in the bag; "
                           f"topics: {', '.join(sorted(index.connections)) or 'none'}")
    if depth is None:
        ranked = [(0 if re.search(r"aligned|registered", t) else 1, t) for t in images if "depth" in t.lower()]
        # compressedDepth transports are depth too, and rank below the raw topic they copy.
        ranked = [(r * 2 + (1 if t != _base(t) else 0), t) for r, t in ranked]
        depth = _pick("depth", ranked, index.path, "--depth-topic", images)
    if color is None:
        ranked = []
        for t in images:
            if "depth" in t.lower() or t == depth:
                continue
            named = 0 if re.search(r"colou?r|rgb", t.lower()) else 2
            compressed = 1 if index.msgtype(t) == COMPRESSED and _base(t) in images else 0
            ranked.append((named + compressed, t))
        color = _pick("colour", ranked, index.path, "--color-topic", images)
    return color, depth


def choose_info_topic(index: BagIndex, color: str, info: str | None) -> str:
    """The CameraInfo of the colour stream: the user's choice, the only one, or the colour topic's sibling."""
    infos = index.topics_of(CAMERA_INFO)
    if info is not None:
        if info not in infos:
            raise DatasetError(f"{index.path}: --info-topic {info} is not a CameraInfo topic of the bag; "
                               f"CameraInfo topics: {', '.join(infos) or 'none'}")
        return info
    if not infos:
        raise DatasetError(f"{index.path}: no sensor_msgs/CameraInfo topic, so no intrinsics; "
                           f"pass --intrinsics camera_intrinsic.json (Open3D layout)")
    if len(infos) == 1:
        return infos[0]
    sibling = _base(color).rsplit("/", 1)[0] + "/camera_info"
    if sibling in infos:
        return sibling
    raise DatasetError(f"{index.path}: several CameraInfo topics could belong to {color}: {', '.join(infos)}; "
                       f"choose one with --info-topic")


class BagSource(RecordedSource):
    """A ROS 1 or ROS 2 bag with aligned colour and depth image topics and a CameraInfo."""

    pairing_basis = "record time"  # or "header stamps": see _pair
    depth_unit = 0.001  # metres per count of a 16-bit depth image

    def __init__(self, path: str | Path, *, color_topic: str | None = None, depth_topic: str | None = None,
                 info_topic: str | None = None, tolerance_s: float = DEFAULT_TOLERANCE_S,
                 intrinsics: str | Path | None = None, annotations: str | Path | None = None,
                 bag: BagIndex | None = None):
        self.root = Path(path)
        if not self.root.exists():
            raise DatasetError(f"{self.root}: no such bag")
        self.kind = "ros2 bag" if is_ros2_bag(self.root) else "ros1 bag"
        self.bag = bag if bag is not None else BagIndex(self.root)
        try:
            self.color_topic, self.depth_topic = choose_image_topics(self.bag, color_topic, depth_topic)
            if intrinsics is not None:
                intr = read_intrinsics(Path(intrinsics))
                self.info_topic = None
                self.camera = CameraModel(intr.width, intr.height, intr.K)
            else:
                self.info_topic = choose_info_topic(self.bag, self.color_topic, info_topic)
                self.camera = camera_model(self.bag.first(self.info_topic), f"{self.root}: {self.info_topic}")
            self._pair(tolerance_s)
            self._finish_open(Path(annotations) if annotations is not None else None)
            self[0]  # an unsupported encoding or unregistered depth fails here, on open, not deep in a run
        except BaseException:
            self.bag.close()
            raise

    def _pair(self, tolerance_s: float) -> None:
        """Pair colour with depth by header stamp (sensor time) where every message's header could
        be read cheaply and carries a stamp; else by record time (RealSense recordings, whose headers
        are empty, and compressed ROS 1 bags, whose headers sit in compressed chunks)."""
        self.color_stamps = self.bag.stamps(self.color_topic)
        self.depth_stamps = self.bag.stamps(self.depth_topic)
        for topic, stamps in ((self.color_topic, self.color_stamps), (self.depth_topic, self.depth_stamps)):
            if not len(stamps):
                raise DatasetError(f"{self.root}: topic {topic} holds no message")
        c, d = self.bag.header_stamps(self.color_topic), self.bag.header_stamps(self.depth_topic)
        if c is not None and d is not None and (c > 0).all() and (d > 0).all() and len(np.unique(c)) == len(c):
            self.pairing_basis = "header stamps"
        else:
            c, d = self.color_stamps, self.depth_stamps
            self.pairing_basis = "record time"
        self.association = associate(c / 1e9, d / 1e9, tolerance_s)
        if not len(self.association.color):
            gap = np.min(np.abs(d[None, :200] - c[:200, None])) / 1e6
            raise DatasetError(f"{self.root}: colour ({self.color_topic}) and depth ({self.depth_topic}) never come within "
                               f"{tolerance_s * 1e3:g} ms of each other by {self.pairing_basis} (closest {gap:.1f} ms); "
                               f"raise --tolerance-ms")
        self.stems = [stamp_stem(int(c[k])) for k in self.association.color]

    def _color(self, i: int) -> np.ndarray:
        stamp = int(self.color_stamps[self.association.color[i]])
        msg = self.bag.read(self.color_topic, stamp)
        return decode_color(msg, self.bag.msgtype(self.color_topic), f"{self.root}: {self.color_topic}")

    def _depth_raw(self, i: int) -> np.ndarray:
        stamp = int(self.depth_stamps[self.association.depth[i]])
        msg = self.bag.read(self.depth_topic, stamp)
        return decode_depth(msg, self.bag.msgtype(self.depth_topic), f"{self.root}: {self.depth_topic}", self.depth_unit)

    def _read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        return self._color(i), self._depth_raw(i)

    def describe(self) -> list[str]:
        info = self.info_topic or "(intrinsics from --intrinsics)"
        return [f"{self.kind:<11} {self.root}",
                f"topics      colour {self.color_topic} ({self.bag.msgtype(self.color_topic).rsplit('/', 1)[-1]}), "
                f"depth {self.depth_topic} ({self.bag.msgtype(self.depth_topic).rsplit('/', 1)[-1]}), info {info}",
                *self._common_lines()]

    def close(self) -> None:
        self.bag.close()
