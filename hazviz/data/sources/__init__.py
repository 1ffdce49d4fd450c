"""Frame sources: every format hazviz reads frames from, behind one interface (:mod:`.base`).

:func:`open_source` is the one place that tells formats apart, by the path's shape:

| path | source |
|---|---|
| ``realsense`` (``--source realsense``) | a live RealSense camera (:mod:`.live`) |
| ``replay:PATH`` | any source below played back as a live camera, in real time (:mod:`.replay`) |
| folder with ``camera_intrinsic.json`` and ``color/`` | the folder layout (:mod:`.folder`) |
| folder with ``rgb.txt`` and ``depth.txt`` | a TUM RGB-D sequence (:mod:`.tum`) |
| folder with ``metadata.yaml``, or a ``.db3``/``.mcap`` file | a ROS 2 bag (:mod:`.bag`) |
| a bag (either kind) with ``/device_0/.../image/data`` topics | a RealSense recording (:mod:`.realsense_bag`) |
| any other ``.bag`` file | a ROS 1 bag (:mod:`.bag`) |
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hazviz.data.sources.association import DEFAULT_TOLERANCE_S
from hazviz.data.sources.base import FrameSource
from hazviz.data.sources.folder import SAMPLE_DIR, Dataset
from hazviz.errors import DatasetError, ParamError

__all__ = ["FrameSource", "SourceRef", "as_source", "open_source", "SOURCE_OPTIONS", "DEFAULT_TOLERANCE_S"]

# The options a source takes, with their defaults; the CLI adds one flag per key.
SOURCE_OPTIONS: dict[str, Any] = {"color_topic": None, "depth_topic": None, "info_topic": None,
                                  "intrinsics": None, "annotations": None, "tolerance_s": DEFAULT_TOLERANCE_S,
                                  "keep": None, "replay_fps": None}


def open_source(spec: str | Path | None = None, **options: Any) -> FrameSource:
    """Open the frame source ``spec`` names (None: the bundled sample). ``options``: the keys of
    :data:`SOURCE_OPTIONS` (None = not given); one that does not apply to the kind of source
    found is an error naming its flag, never silently ignored."""
    unknown = set(options) - set(SOURCE_OPTIONS)
    if unknown:
        raise ParamError(f"unknown source options {sorted(unknown)}; choose from {', '.join(SOURCE_OPTIONS)}")
    opts = {k: v for k, v in options.items() if v is not None}
    if spec is None:
        spec = SAMPLE_DIR
    if str(spec) == "realsense":
        from hazviz.data.sources.live import DEFAULT_KEEP, LiveSource

        _only(opts, "--source realsense", "a live camera", "keep")
        return LiveSource.realsense(keep=opts.get("keep", DEFAULT_KEEP))
    if str(spec).startswith("replay:"):
        from hazviz.data.sources.live import DEFAULT_KEEP
        from hazviz.data.sources.replay import DEFAULT_REPLAY_FPS, replay_source

        keep, fps = opts.pop("keep", DEFAULT_KEEP), opts.pop("replay_fps", DEFAULT_REPLAY_FPS)
        return replay_source(open_source(str(spec)[len("replay:"):] or None, **opts), fps, keep)
    path = Path(spec)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder (a dataset folder, TUM sequence, ROS bag, or 'realsense')")
    if path.is_dir() and (path / "camera_intrinsic.json").exists() and (path / "color").is_dir():
        return Dataset(path, **_only(opts, path, "a dataset folder", "annotations"))
    from hazviz.data.sources.tum import TumSource, is_tum

    if is_tum(path):
        return TumSource(path, **_only(opts, path, "a TUM sequence", "intrinsics", "tolerance_s", "annotations"))
    from hazviz.data.sources.bag import BagIndex, BagSource, is_ros2_bag

    if is_ros2_bag(path) or (path.is_file() and path.suffix == ".bag"):
        from hazviz.data.sources.realsense_bag import RealSenseBagSource, is_realsense_bag

        index = BagIndex(path)
        try:
            if is_realsense_bag(index):
                kw = _only(opts, path, "a RealSense recording", "color_topic", "depth_topic", "tolerance_s", "annotations")
                return RealSenseBagSource(path, bag=index, **kw)
            kw = _only(opts, path, "a ROS bag", "color_topic", "depth_topic", "info_topic", "intrinsics", "tolerance_s",
                       "annotations")
        except DatasetError:
            index.close()
            raise
        return BagSource(path, bag=index, **kw)
    if path.is_dir():
        bag_files = sorted(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
        if bag_files and not (path / "camera_intrinsic.json").exists():
            raise DatasetError(f"{path}: holds a ROS 2 bag ({bag_files[0].name}) but no metadata.yaml; open the bag "
                               f"file itself ({bag_files[0]}) or put its metadata.yaml back")
        return Dataset(path, **_only(opts, path, "a dataset folder", "annotations"))  # its errors name what it lacks
    raise DatasetError(f"{path}: not a source hazviz reads (a dataset folder, a TUM sequence folder, a ROS 1 .bag, "
                       f"a ROS 2 bag folder or .db3/.mcap, or 'realsense')")


@dataclass(frozen=True)
class SourceRef:
    """What opens a source again, in another process: its spec (None: the bundled sample) and options."""

    spec: str | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def open(self) -> FrameSource:
        return open_source(self.spec, **self.options)

    @classmethod
    def of(cls, source: SourceRef | str | Path | None) -> SourceRef:
        """``source`` itself when it is a SourceRef, else the ref of that spec with no options."""
        return source if isinstance(source, SourceRef) else cls(None if source is None else str(source))


def as_source(source: FrameSource | SourceRef | str | Path | None) -> FrameSource:
    """A source from whatever a caller holds: an open source, a :class:`SourceRef`, or a spec."""
    if isinstance(source, SourceRef):
        return source.open()
    if source is None or isinstance(source, (str, Path)):
        return open_source(source)
    return source


FLAGS = {"color_topic": "--color-topic", "depth_topic": "--depth-topic", "info_topic": "--info-topic",
         "intrinsics": "--intrinsics", "annotations": "--annotations", "tolerance_s": "--tolerance-ms", "keep": "--keep",
         "replay_fps": "--replay-fps"}


def _only(opts: dict[str, Any], where: Any, kind: str, *keys: str) -> dict[str, Any]:
    """The options ``keys`` of ``opts``; ParamError naming the flag of any other one given."""
    extra = [k for k in opts if k not in keys]
    if extra:
        raise ParamError(f"{where}: {', '.join(FLAGS[k] for k in extra)} does not apply to {kind}")
    return dict(opts)
