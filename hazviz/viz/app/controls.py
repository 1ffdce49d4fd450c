"""The panel's controls, generated from the parameter declarations.

Ranged numbers become sliders (number boxes when the range has too many steps for a slider), bools
checkboxes, choices dropdowns showing the declared human labels, free strings text boxes; the hint
is the declaration's help, range and unit.
"""

from __future__ import annotations

from typing import Any

from hazviz.params import STAGES, ParamSpec, declarations

# Names that read as jargon in a panel: what the control does, in words (the key stays in the hint).
HUMAN_LABELS: dict[str, str] = {
    "cloud.stride": "pixel stride",
    "cloud.voxel_size": "voxel size",
    "cloud.depth_min": "nearest depth",
    "cloud.depth_max": "farthest depth",
    "planes.distance_threshold": "inlier distance",
    "planes.iterations": "RANSAC tries",
    "planes.preserve_ratio": "stop at share left",
    "planes.depth_step": "depth sensor step",
    "planes.step_tolerance": "inlier tolerance",
    "planes.max_planes": "planes to rectify",
    "planes.max_candidates": "candidate planes",
    "planes.min_inliers": "least points",
    "planes.outlier_removal": "remove stray points",
    "planes.sor_neighbors": "stray-pt neighbours",
    "planes.sor_sigma": "stray-pt spread σ",
    "planes.ground_threshold": "horizontal from",
    "planes.horizontal_prior": "weight of floors",
    "planes.min_structure": "least texture",
    "planes.up": "up from",
    "planes.split_regions": "split regions",
    "planes.seed": "random seed",
    "view.virtual_distance": "virtual distance",
    "view.focal_scale": "virtual zoom",
    "view.homography": "homography from",
    "tiles.max_tiles": "most tiles per frame",
    "tiles.max_magnification": "most stretch",
    "tiles.min_structure": "least tile texture",
    "tiles.min_valid_fraction": "least seen area",
    "tiles.cover": "tile count rule",
    "tiles.dense": "dense tile runs",
    "detector.names_override": "names file wins",
    "detector.confidence": "min score shown",
    "detector.score_floor": "min score kept",
    "detector.nms_iou": "NMS IoU",
    "detector.baseline": "run the baseline",
    "detector.baseline_size": "baseline size",
    "merge.iou": "merge IoU",
    "merge.edge_margin": "tile edge margin",
    "merge.inside_plane": "inside plane only",
    "merge.box_from": "box from",
}

# Params block -> folder title, in the order the pipeline runs them.
STAGE_FOLDERS: dict[str, str] = {s.block: s.title for s in STAGES if s.block is not None}
MAX_SLIDER_STEPS = 200  # above this a slider's thumb cannot be put on one value: use a number box


def control_label(spec: ParamSpec) -> str:
    """The GUI label of a parameter in words, e.g. ``virtual camera distance (m)``
    (:data:`HUMAN_LABELS`, else its name); unique across the panel: a name two stages share says
    its stage (``planes min structure``)."""
    name = HUMAN_LABELS.get(spec.key)
    if name is None:
        name = spec.name.replace("_", " ")
        if sum(other.name == spec.name for other in declarations()) > 1:
            name = f"{spec.stage} {name}"
    return name + (f" ({spec.unit})" if spec.unit else "")


def control_hint(spec: ParamSpec) -> str:
    """The hover help of a control: the parameter's own help text, its range and its key."""
    rng = ""
    if spec.min is not None and spec.max is not None:
        rng = f" Range {spec.min:g}–{spec.max:g}{' ' + spec.unit if spec.unit else ''}."
    return f"{spec.help.rstrip('.')}.{rng} [{spec.key}]"


def slider_marks(spec: ParamSpec) -> tuple[tuple[float, str], ...]:
    """The labels under a slider's two ends, so its range is seen without hovering."""
    return ((spec.min, f"{spec.min:g}"), (spec.max, f"{spec.max:g}"))


def human_change(spec: ParamSpec, value: Any) -> str:
    """``"tile overlap 0"``: one changed parameter as the change line says it."""
    shown = choice_label(spec, value)
    if isinstance(shown, float):
        shown = f"{shown:g}"
    label = control_label(spec)
    return f"{label.rsplit(' (', 1)[0]} {shown}{' ' + spec.unit if spec.unit and not isinstance(value, str) else ''}"


def _decimals(step: float | None) -> int:
    if not step:
        return 6
    text = f"{step:.10g}"
    return len(text.split(".")[1]) if "." in text else 0


def gui_value(spec: ParamSpec, value: Any) -> Any:
    """A GUI value coerced to the parameter's type, floats rounded to its step's precision.

    A browser slider reports 0.30000000000000004 for 0.3; without rounding, the params file and the
    cache key would carry that noise.
    """
    if spec.type is float:
        return round(float(value), _decimals(spec.step) + 2)
    if spec.type is int:
        return int(round(float(value)))
    if spec.choices and spec.choice_labels and value in spec.choice_labels:
        return spec.choices[spec.choice_labels.index(value)]
    return spec.validate(value)


def choice_label(spec: ParamSpec, value: Any) -> Any:
    """What a dropdown shows for ``value``: the declared human label of a choice."""
    if spec.choices and spec.choice_labels and value in spec.choices:
        return spec.choice_labels[spec.choices.index(value)]
    return value


def uses_slider(spec: ParamSpec) -> bool:
    if spec.type not in (int, float) or spec.min is None or spec.max is None or not spec.step:
        return False
    return (spec.max - spec.min) / spec.step <= MAX_SLIDER_STEPS


def add_control(gui: Any, spec: ParamSpec, value: Any) -> Any:
    """Add the control a declaration asks for, showing ``value``."""
    label, hint = control_label(spec), control_hint(spec)
    if spec.type is bool:
        return gui.add_checkbox(label, bool(value), hint=hint)
    if spec.choices:
        return gui.add_dropdown(label, spec.choice_labels or spec.choices, initial_value=choice_label(spec, value),
                                hint=hint)
    if spec.type is str:
        return gui.add_text(label, str(value), hint=hint)
    cast = int if spec.type is int else float
    if uses_slider(spec):
        return gui.add_slider(label, min=cast(spec.min), max=cast(spec.max), step=cast(spec.step),
                              initial_value=cast(value), hint=hint, marks=slider_marks(spec))
    return gui.add_number(label, cast(value), min=None if spec.min is None else cast(spec.min),
                          max=None if spec.max is None else cast(spec.max),
                          step=None if spec.step is None else cast(spec.step), hint=hint)
