"""Every tunable value of the pipeline, declared once.

A parameter is a field of one stage block (a frozen dataclass) declared with :func:`param`:
its default, range, step, unit and one-line help live in that one line. From these
declarations come the viser panel (one folder per stage), the CLI flags (``--set``), the
TOML/JSON params files and the markdown document logged to rerun. Adding a parameter means
adding one line to a block below.

Keys are ``stage.name``, e.g. ``planes.distance_threshold``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from hazviz.compat import tomllib
from hazviz.errors import ParamError, did_you_mean  # noqa: F401  (did_you_mean: part of this module's API)
from hazviz.safe_io import read_text_limited, write_text

PRESET_DIR = Path(__file__).parent / "presets"
MAX_PARAMS_BYTES = 1 << 20  # a params file is a few kB


@dataclass(frozen=True)
class ParamSpec:
    """The declaration of one parameter."""

    stage: str
    name: str
    type: type
    default: Any
    min: float | None
    max: float | None
    step: float | None
    unit: str
    help: str
    choices: tuple[str, ...] | None = None
    choice_labels: tuple[str, ...] | None = None  # what a person reads for each choice, same order

    @property
    def key(self) -> str:
        return f"{self.stage}.{self.name}"

    def validate(self, value: Any) -> Any:
        """Coerce ``value`` to this parameter's type and check its range."""
        try:
            if self.type is bool:
                if isinstance(value, str):
                    if value.lower() not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
                        raise ValueError(value)
                    value = value.lower() in ("true", "1", "yes", "on")
                elif not isinstance(value, (bool, int)):
                    raise ValueError(value)
                value = bool(value)
            elif self.type is int:
                if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                    raise ValueError(value)
                value = int(value)
            elif self.type is float:
                if isinstance(value, bool):
                    raise ValueError(value)
                value = float(value)
                if not math.isfinite(value):
                    raise ValueError(value)
            else:
                value = str(value)
        except (TypeError, ValueError, OverflowError):  # OverflowError: an int too large for a float
            raise ParamError(
                f"parameter {self.key}: {shown_value(value)} is not a valid {self.type.__name__}"
            ) from None
        if self.choices is not None and value not in self.choices:
            raise ParamError(f"parameter {self.key}: {shown_value(value)} is not one of {', '.join(self.choices)}")
        if self.type in (int, float):
            if self.min is not None and value < self.min:
                raise ParamError(f"parameter {self.key}: {shown_value(value, repr_=False)} is below the minimum {self.min}")
            if self.max is not None and value > self.max:
                raise ParamError(f"parameter {self.key}: {shown_value(value, repr_=False)} is above the maximum {self.max}")
        return value


SHOWN_VALUE_CHARS = 60  # a value quoted in an error message: enough to recognise it, never a whole file


def shown_value(value: Any, *, repr_: bool = True) -> str:
    """``value`` as an error message quotes it: its repr (or str), cut to :data:`SHOWN_VALUE_CHARS`
    with the full length said; an int too long for Python to print says how many digits it has."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 3 * SHOWN_VALUE_CHARS:
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    text = repr(value) if repr_ else str(value)
    if len(text) <= SHOWN_VALUE_CHARS:
        return text
    return f"{text[:SHOWN_VALUE_CHARS - 1]}… ({len(text)} characters)"


def param(
    default: Any,
    help: str,
    *,
    min: float | None = None,
    max: float | None = None,
    step: float | None = None,
    unit: str = "",
    choices: tuple[str, ...] | None = None,
    choice_labels: tuple[str, ...] | None = None,
) -> Any:
    """Declare one parameter as a dataclass field (see the module docstring)."""
    return field(
        default=default,
        metadata={"min": min, "max": max, "step": step, "unit": unit, "help": help, "choices": choices,
                  "choice_labels": choice_labels},
    )


@dataclass(frozen=True)
class CloudParams:
    """Back-projection of depth to a point cloud."""

    stride: int = param(6, "pixel stride of the back-projected cloud (1 = full resolution)", min=1, max=16, step=1, unit="px")
    voxel_size: float = param(0.0, "voxel down-sampling size after the stride; 0 turns it off", min=0.0, max=0.1, step=0.005, unit="m")
    depth_min: float = param(0.2, "nearest depth kept", min=0.0, max=5.0, step=0.05, unit="m")
    depth_max: float = param(4.0, "farthest depth kept", min=0.1, max=10.0, step=0.1, unit="m")


@dataclass(frozen=True)
class PlaneParams:
    """Iterative RANSAC plane extraction."""

    distance_threshold: float = param(0.04, "RANSAC inlier distance, the least at any depth (the original code used 0.08)", min=0.002, max=0.2, step=0.002, unit="m")
    iterations: int = param(300, "RANSAC hypotheses per plane", min=10, max=5000, step=10)
    preserve_ratio: float = param(0.995, "keep peeling planes while more than (1 - ratio) of the points remain (paper: 0.9)", min=0.0, max=1.0, step=0.005)
    depth_step: float = param(0.0, "the depth sensor's step at 1 m (disparity quantisation, growing with z^2: q / (f b)); 0 = read from the frame's depth levels", min=0.0, max=0.05, step=0.0005, unit="m")
    step_tolerance: float = param(1.0, "RANSAC inlier distance in depth steps at each point's distance, where that exceeds distance_threshold; 0 = distance_threshold everywhere", min=0.0, max=5.0, step=0.25)
    max_planes: int = param(6, "most planes rectified per frame: the candidates of the highest expected yield (structure on the plane, sign size, valid depth, distance)", min=1, max=12, step=1)
    max_candidates: int = param(8, "most candidate planes peeled off the cloud before the budget chooses max_planes of them (bounds the frame's RANSAC cost)", min=1, max=24, step=1)
    min_inliers: int = param(90, "fewest points a plane region must have (90 at stride 6 is about 57 x 57 px)", min=3, max=100000, step=50, unit="pts")
    outlier_removal: bool = param(False, "statistical outlier removal on each plane's inliers (the original ran k=100, 3 sigma)")
    sor_neighbors: int = param(100, "neighbours of the statistical outlier removal", min=4, max=200, step=1)
    sor_sigma: float = param(3.0, "std-ratio of the statistical outlier removal", min=0.5, max=10.0, step=0.5)
    ground_threshold: float = param(0.8, "a plane is horizontal (floor, table top, ceiling) when |n . up| reaches this; 1 = none is", min=0.0, max=1.0, step=0.05)
    horizontal_prior: float = param(0.5, "weight of a horizontal plane's expected yield against a vertical one's; it is kept only where its region carries structure; 0 rejects horizontal planes as ground (paper)", min=0.0, max=2.0, step=0.05)
    min_structure: float = param(2.0, "image structure beyond the plane's own texture (grey levels per px at 1/4 size, as tiles.min_structure) that counts as a horizontal plane's content", min=0.0, max=50.0, step=0.1)
    up: str = param("floor", "where up comes from (the horizontal rule, upright views): the floor plane when seen, the frame's IMU gravity when it has one (else the floor), or the camera's -y", choices=("floor", "imu", "camera"))
    split_regions: bool = param(True, "split each plane's inliers into connected regions in the image")
    seed: int = param(0, "RANSAC random seed: the same frame and parameters give the same planes", min=0, max=2**31 - 1, step=1)


@dataclass(frozen=True)
class ViewParams:
    """The virtual fronto-parallel camera placed in front of each plane."""

    virtual_distance: float = param(1.2, "distance of the virtual camera from the plane centroid (paper: 1.2)", min=0.3, max=4.0, step=0.05, unit="m")
    focal_scale: float = param(1.0, "virtual focal length as a multiple of the camera's (sets px per metre)", min=0.25, max=4.0, step=0.05, unit="x")
    homography: str = param("closed_form", "how H is built: closed form, or the paper's 4-point DLT", choices=("closed_form", "dlt"), choice_labels=("closed form", "4-point DLT (paper)"))


@dataclass(frozen=True)
class TileParams:
    """Sliding tiles over the plane's box in the virtual view."""

    tile_size: int = param(320, "tile side in virtual px (the paper uses the detector input size)", min=64, max=1280, step=32, unit="px")
    overlap: float = param(0.5, "overlap of neighbouring tiles (paper: 0.5)", min=0.0, max=0.9, step=0.05)
    max_tiles: int = param(24, "cap on tiles per frame (the highest expected yield first); a grazing plane can otherwise ask for hundreds", min=1, max=1000, step=1)
    max_pixels: int = param(1_200_000, "cap on the pixels the detector reads per frame (dense: the union of the tiles; tiles: their sum), the highest expected yield first, so a big wall cannot make a frame slow; 0 = off", min=0, max=20_000_000, step=50_000, unit="px")
    max_magnification: float = param(8.0, "skip tiles the warp stretched more than this along an axis everywhere (a sign there had under ~15 camera px); 0 = off", min=0.0, max=50.0, step=0.5, unit="x")
    min_structure: float = param(2.0, "skip tiles whose strongest image gradient (grey levels per px at 1/4 size) stays below this: bare wall; 0 = off", min=0.0, max=50.0, step=0.1)
    min_valid_fraction: float = param(0.05, "skip tiles with less of their area seen by the camera (above 0, also those that see none of their plane)", min=0.0, max=1.0, step=0.05)
    cover: str = param("minimal", "tile count rule: minimal cover, or the original's floor(2W/w)+1", choices=("minimal", "original"), choice_labels=("fewest tiles that cover", "floor(2W/w) + 1 (original code)"))
    dense: bool = param(True, "run the detector once over each cluster of overlapping tiles, clipped to the plane's box, instead of on every tile (each pixel once; paper: off; a fixed-input model always runs on tiles)")


@dataclass(frozen=True)
class DetectorParams:
    """The CNN detector."""

    model: str = param("", "ONNX model file; empty = the shipped model (float)")
    names: str = param("", "class names file for a model without names metadata: Ultralytics data.yaml or one name per line")
    names_override: bool = param(False, "use detector.names even where the model's own names differ from them")
    provider: str = param("cpu", "onnxruntime execution provider; cuda needs the gpu extra (onnxruntime-gpu) and a CUDA device", choices=("cpu", "cuda"), choice_labels=("CPU", "CUDA GPU"))
    classifier: str = param("auto", "second-stage classifier of each detection's canonical crop (tells the skull placards apart, rejects background): an ONNX file, 'shipped', 'auto' = the shipped one behind the shipped detector only, empty = off")
    confidence: float = param(0.45, "minimum detection score (0.45 maximises F1 on validation frames)", min=0.0, max=1.0, step=0.01)
    score_floor: float = param(0.001, "lowest score the detector keeps: COCO AP is scored down to it (as Ultralytics val), and moving the confidence re-runs only the merge", min=0.0, max=1.0, step=0.001)
    nms_iou: float = param(0.5, "IoU above which the per-image class-aware NMS suppresses a box", min=0.05, max=1.0, step=0.05)
    baseline: bool = param(True, "also run the detector on the raw image (the paper's baseline)")
    baseline_size: int = param(640, "long side the raw image is resized to for the baseline", min=160, max=1920, step=32, unit="px")


@dataclass(frozen=True)
class MergeParams:
    """Back-projection of tile boxes and the cross-tile merge ("extended NMS")."""

    iou: float = param(0.4, "IoU above which back-projected boxes of one class are merged", min=0.05, max=1.0, step=0.05)
    edge_margin: float = param(8.0, "a box closer than this to a tile edge counts as cut by it", min=0.0, max=64.0, step=1.0, unit="px")
    inside_plane: bool = param(True, "drop detections whose centre falls outside the plane's outline")
    box_from: str = param("tips", "original-image box: around the back-projected edge midpoints (a diamond's tips) or corners", choices=("tips", "corners"), choice_labels=("diamond tips", "quad corners"))


@dataclass(frozen=True)
class Params:
    """All parameter blocks. Frozen: derive changed copies with :meth:`replace`."""

    cloud: CloudParams = field(default_factory=CloudParams)
    planes: PlaneParams = field(default_factory=PlaneParams)
    view: ViewParams = field(default_factory=ViewParams)
    tiles: TileParams = field(default_factory=TileParams)
    detector: DetectorParams = field(default_factory=DetectorParams)
    merge: MergeParams = field(default_factory=MergeParams)

    def get(self, key: str) -> Any:
        spec = spec_for(key)
        return getattr(getattr(self, spec.stage), spec.name)

    def replace(self, **changes: Any) -> Params:
        """A copy with ``{"stage.name": value}``-style changes, each validated.

        Keys use a double underscore in place of the dot when passed as keywords:
        ``params.replace(tiles__overlap=0.25)``; ``params.update({"tiles.overlap": 0.25})``
        takes dotted keys.
        """
        return self.update({k.replace("__", "."): v for k, v in changes.items()})

    def update(self, changes: dict[str, Any]) -> Params:
        by_stage: dict[str, dict[str, Any]] = {}
        for key, value in changes.items():
            spec = spec_for(key)
            by_stage.setdefault(spec.stage, {})[spec.name] = spec.validate(value)
        blocks = {s: dataclasses.replace(getattr(self, s), **v) for s, v in by_stage.items()}
        result = dataclasses.replace(self, **blocks)
        result.check()
        return result

    def check(self) -> None:
        """Cross-parameter constraints that one range cannot express."""
        if self.cloud.depth_min >= self.cloud.depth_max:
            raise ParamError(
                f"parameter cloud.depth_min ({self.cloud.depth_min}) must be below cloud.depth_max ({self.cloud.depth_max})"
            )

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {block: dataclasses.asdict(getattr(self, block)) for block in _blocks()}

    def flat(self) -> dict[str, Any]:
        return {spec.key: self.get(spec.key) for spec in declarations()}

    def __repr__(self) -> str:
        """``Params(tiles.overlap=0.25, detector.confidence=0.5)``: the values that differ from the
        defaults (``Params(defaults)`` when none does); :meth:`flat` has them all."""
        changed = [f"{k}={v!r}" for k, v in self.diff().items()]
        shown: list[str] = []
        for item in changed:
            if sum(len(c) + 2 for c in shown) + len(item) > 150:
                break
            shown.append(item)
        more = f", ... {len(changed) - len(shown)} more" if len(shown) < len(changed) else ""
        return f"Params({', '.join(shown) + more if changed else 'defaults'})"

    def diff(self, other: Params | None = None) -> dict[str, Any]:
        """The values that differ from ``other`` (the defaults when omitted)."""
        base = (other or Params()).flat()
        return {k: v for k, v in self.flat().items() if base[k] != v}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "params") -> Params:
        """Build from nested ``{stage: {name: value}}`` or flat ``{"stage.name": value}`` data.

        Missing values keep their defaults; unknown keys are errors that name ``source``.
        """
        if not isinstance(data, dict):
            raise ParamError(f"{source}: expected a table of stages ({{stage: {{name: value}}}}), got a {type(data).__name__}")
        flat: dict[str, Any] = {}
        for key, value in data.items():
            if isinstance(value, dict):
                if key not in _blocks():
                    raise ParamError(f"{source}: unknown stage [{key}]{did_you_mean(key, _blocks())}; "
                                     f"stages are {', '.join(_blocks())}")
                flat.update({f"{key}.{name}": v for name, v in value.items()})
            else:
                flat[key] = value
        try:
            return cls().update(flat)
        except ParamError as exc:
            raise ParamError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> Params:
        """Read a ``.toml`` or ``.json`` params file, or a preset name (``paper``, ``default``)."""
        path = Path(path)
        if not path.exists() and (PRESET_DIR / f"{path.name}.toml").exists():
            path = PRESET_DIR / f"{path.name}.toml"
        try:
            text = read_text_limited(path, MAX_PARAMS_BYTES, "params file", ParamError)
        except UnicodeDecodeError as exc:
            raise ParamError(f"params file {path}: not UTF-8 text (byte {exc.start})") from None
        except OSError as exc:
            raise ParamError(f"params file {path}: cannot read it ({exc.strerror or exc})") from None
        return cls.from_text(text, json_=path.suffix.lower() == ".json", source=f"params file {path}",
                             kind=path.suffix.lstrip(".") or "TOML")

    @classmethod
    def from_text(cls, text: str, *, json_: bool = False, source: str = "params", kind: str = "") -> Params:
        """Parse TOML (or JSON) ``text``; every failure is one :class:`ParamError` naming ``source``
        and ``kind`` (the file's format as its name says it)."""
        kind = kind or ("JSON" if json_ else "TOML")
        try:
            data = json.loads(text) if json_ else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ParamError(f"{source}: not valid {kind}: {exc}") from None
        except RecursionError:
            raise ParamError(f"{source}: not valid {kind}: values nested too deeply") from None
        except ValueError as exc:  # e.g. an integer past Python's 4300-digit conversion limit
            raise ParamError(f"{source}: not valid {kind}: {str(exc).split(';')[0]}") from None
        return cls.from_dict(data, source=source)

    def save(self, path: str | Path) -> Path:
        """Write every value to ``path`` as TOML, or JSON when it ends in ``.json`` (atomically;
        :class:`~hazviz.errors.OutputError` when it cannot)."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2) + "\n" if path.suffix.lower() == ".json" else self.to_toml()
        return write_text(path, text)

    def to_toml(self) -> str:
        lines = ["# hazviz parameters: load with --params FILE"]
        for stage, values in self.to_dict().items():
            lines.append(f"\n[{stage}]")
            for spec in declarations(stage):
                lines.append(f"{spec.name} = {toml_value(values[spec.name])}  # {spec.help}")
        return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Stage:
    """One pipeline stage, declared once: the cache rule, the panel's folders, the timings and the
    bench all read this record.

    Attributes:
        name: pipeline stage name, also the key in ``FrameResult.timings_ms``.
        title: human title: viser panel folder, status line, bench tables.
        block: the Params block holding its parameters (None: warp and the baselines have none).
        deps: what its output depends on besides its upstream's output: a parameter block
            (``"tiles"``), one ``"block.field"`` parameter, or ``"detection_floor"`` (the score the
            detector runs at, :func:`hazviz.pipeline.detection_floor`).
        upstream: the stage whose output it reads; None when it reads only the frame.
        output: for a detection output :meth:`~hazviz.pipeline.Pipeline.run` can be asked for, the
            ``FrameResult`` field it fills; else None.
    """

    name: str
    title: str
    block: str | None
    deps: tuple[str, ...]
    upstream: str | None = None
    output: str | None = None


# What a loaded detector's run depends on: the model as loaded and the thresholds it runs at.
_DETECTOR_RUN = ("detector.model", "detector.names", "detector.names_override", "detector.provider", "detector.nms_iou",
                 "detection_floor")

STAGES: tuple[Stage, ...] = (
    Stage("cloud", "Point cloud", "cloud", ("cloud",)),
    Stage("planes", "RANSAC planes", "planes", ("planes",), upstream="cloud"),
    Stage("view", "Virtual camera", "view", ("view",), upstream="planes"),
    Stage("tiles", "Tiles", "tiles", ("tiles",), upstream="view"),
    Stage("warp", "Warp", None, ("detector.model",), upstream="tiles"),  # a fixed-input model is never run dense
    Stage("detector", "Detector", "detector", _DETECTOR_RUN + ("detector.classifier",), upstream="warp"),
    Stage("merge", "Merge", "merge", ("detector.confidence", "merge"), upstream="detector", output="detections"),
    Stage("baseline", "Baseline", None, _DETECTOR_RUN + ("detector.baseline_size",), output="baseline"),
    Stage("baseline_tiled", "Baseline (tiled)", None, ("tiles", "merge") + _DETECTOR_RUN + ("detector.confidence",),
          output="baseline_tiled"),
)  # in pipeline order


def stage(name: str) -> Stage:
    """The :data:`STAGES` entry called ``name``."""
    for s in STAGES:
        if s.name == name:
            return s
    raise KeyError(f"no pipeline stage {name!r}; stages are {', '.join(s.name for s in STAGES)}")


@functools.cache
def stage_chain(name: str) -> tuple[str, ...]:
    """The stages that produce stage ``name``'s output, upstream first, ``name`` last: what it costs
    from the frame on (``stage_chain("merge")`` is the rectified detections' whole path)."""
    chain = [name]
    while (up := stage(chain[-1]).upstream) is not None:
        chain.append(up)
    return tuple(reversed(chain))


@functools.cache
def stage_dependencies(name: str) -> tuple[str, ...]:
    """Everything stage ``name``'s output depends on, upstream included, each once, upstream first:
    the whole cache-invalidation rule for that stage."""
    return tuple(dict.fromkeys(dep for s in stage_chain(name) for dep in stage(s).deps))


@functools.cache
def _blocks() -> dict[str, type]:
    """Params block name -> its dataclass, in declaration order (the TOML sections and key prefixes)."""
    hints = typing.get_type_hints(Params)
    return {f.name: hints[f.name] for f in dataclasses.fields(Params)}


def toml_value(value: Any) -> str:
    """``value`` as a TOML literal."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


@functools.cache
def _all_declarations() -> tuple[ParamSpec, ...]:
    return tuple(
        ParamSpec(stage=block_name, name=f.name, type=typing.get_type_hints(block)[f.name], default=f.default,
                  min=f.metadata["min"], max=f.metadata["max"], step=f.metadata["step"], unit=f.metadata["unit"],
                  help=f.metadata["help"], choices=f.metadata["choices"], choice_labels=f.metadata["choice_labels"])
        for block_name, block in _blocks().items() for f in dataclasses.fields(block)
    )


@functools.cache
def _specs_by_key() -> dict[str, ParamSpec]:
    return {spec.key: spec for spec in _all_declarations()}


def declarations(stage: str | None = None) -> Iterator[ParamSpec]:
    """Every declared parameter, in declaration order, optionally of one stage only."""
    return iter([s for s in _all_declarations() if stage is None or s.stage == stage])


def spec_for(key: str) -> ParamSpec:
    spec = _specs_by_key().get(key)
    if spec is not None:
        return spec
    raise ParamError(f"unknown parameter {key!r}{did_you_mean(key, _specs_by_key())}; "
                     f"`hazviz params` lists every parameter")
