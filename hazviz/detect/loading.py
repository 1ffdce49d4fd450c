"""From the detector parameters to a loaded detector, and what its input asks back of the tiles.

:func:`load_detector_for` is the one way hazviz loads a detector. ``hazviz run`` and ``demo``,
the app, eval (its local workers, its Ray workers, and the Ray driver's check before any task),
bench and export all call it, so a model loads with the same class names, categories and
provider everywhere, and a model the driver accepts is one its workers load.

:func:`fit_tiles` decides, once per run, the tile size a fixed-input model forces; the pipeline
runs with the params it returns (so ``FrameResult.params`` holds the size the tiles really had) and
keeps the :class:`TileFit` in ``FrameResult.tile_fit`` for whoever shows it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from hazviz.detect import Detector, yolo
from hazviz.detect.onnx import DEFAULT_MODEL, THREADS, OnnxDetector
from hazviz.errors import ModelError
from hazviz.errors import ParamError
from hazviz.params import DetectorParams, Params, spec_for


def load_detector_for(detector: DetectorParams, categories: Mapping[int, str] | None = None,
                      threads: int = THREADS) -> OnnxDetector:
    """The detector ``detector`` describes: ``detector.model`` ("" = the shipped int8 model), its
    classes named by ``detector.names`` ("" = the model's metadata; refused where the model stores
    other names, unless ``detector.names_override``) and matched to ``categories``, run on
    ``detector.provider``.

    Args:
        detector: the detector parameter block; its thresholds are not read here.
        categories: dataset category id -> name the classes are matched to (None: the hazmat set).
        threads: onnxruntime intra-op threads (1 per worker when several processes share the cores).

    Raises:
        ModelError: the model or names file is missing or unreadable, the provider is not
            available, or the model's classes match no category.
    """
    try:
        names = yolo.read_names_file(detector.names) if detector.names else None
    except ValueError as exc:
        raise ModelError(str(exc)) from None
    return OnnxDetector(Path(detector.model) if detector.model else DEFAULT_MODEL, threads=threads, names=names,
                        categories=categories, provider=detector.provider, names_override=detector.names_override)


@dataclass(frozen=True)
class TileFit:
    """How a fixed-input detector met ``tiles.tile_size``.

    A fixed-input model letterboxes every tile to its input, so tiles of half its input side are
    upscaled 2x and the sign's pixel size no longer matches the canonical views.

    Attributes:
        model: the detector's model file.
        input_size: (width, height) every image is letterboxed to.
        requested: ``tiles.tile_size`` as the parameters set it.
        tile_size: the tile side the frame runs with.
    """

    model: str
    input_size: tuple[int, int]
    requested: int
    tile_size: int

    @property
    def fitted(self) -> bool:
        """True when the tiles took the model's input side in place of the requested size."""
        return self.tile_size != self.requested

    def message(self) -> str:
        """One line on what the model's input did to the tiles (for the log and the panel)."""
        w, h = self.input_size
        side = min(self.input_size)
        if self.fitted:
            return f"model {self.model} takes a fixed {w}x{h} input: tiles are {self.tile_size} px to match"
        return (f"model {self.model} takes a fixed {w}x{h} input: each {self.requested} px tile is scaled "
                f"{side / self.requested:.2f}x to it (set tiles.tile_size={side} to match)")


def fit_tiles(params: Params, detector: Detector | None) -> tuple[Params, TileFit | None]:
    """The params a frame runs with for ``detector``, and how its fixed input met the tile size.

    While ``tiles.tile_size`` is at its default, the tiles take a fixed-input model's input side
    (the returned params say so); a size set on purpose is kept and each tile is scaled to the
    input. The :class:`TileFit` is None when the detector takes any size, or its input side is
    the tile size already; ``params`` itself comes back unless the tile size changed.
    """
    fixed = getattr(detector, "fixed_input", None)
    size = params.tiles.tile_size
    if not fixed or min(fixed) == size:
        return params, None
    side = int(min(fixed))
    model = str(getattr(detector, "path", ""))
    if size == spec_for("tiles.tile_size").default:
        try:
            return params.update({"tiles.tile_size": side}), TileFit(model, tuple(fixed), size, side)
        except ParamError:  # the input side is outside the parameter's range: keep the size
            pass
    return params, TileFit(model, tuple(fixed), size, size)
