"""What an evaluation measures on frames without ground truth (a user's own recording): no AP,
but the detections per frame by class and score, and the planes and tiles per frame.

A mode's record (the report's ``modes[key]`` when ``ground_truth`` is false)::

    {"detections": n, "per_frame": n / frames, "frames_with_detections": k,
     "by_class": {name: {"detections": n, "per_frame": x, "median_score": s, "max_score": s,
                         "at_floor": n}},
     "score_histogram": {"edges": [0.0, 0.1, ..., 1.0], "counts": [...]},
     "ms_per_frame": ms}

``detections`` count those at or above the display confidence, ``at_floor`` and the histogram
every detection down to the score floor. The rectified mode adds ``planes_per_frame`` and
``tiles_per_frame`` (``{"mean", "min", "max"}``) and ``frames_without_plane``.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from hazviz.eval.modes import mode

SCORE_EDGES = tuple(round(0.1 * i, 1) for i in range(11))


def _spread(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, np.float64)
    return {"mean": round(float(v.mean()), 2), "min": float(v.min()), "max": float(v.max())} if v.size else {}


def measured_mode(outcomes: Sequence[Any], name: str, confidence: float,
                  categories: Mapping[int, str]) -> dict[str, Any]:
    """The record of mode ``name`` (see the module docstring) over frame outcomes
    (:class:`~hazviz.eval.runner.FrameOutcome`)."""
    key = mode(name).key
    frames = max(1, len(outcomes))
    results = [r for o in outcomes for r in o.results[key]]
    scores = np.array([r["score"] for r in results], np.float64)
    shown = scores >= confidence
    by_class: dict[str, dict[str, Any]] = {}
    for cid in sorted({int(r["category_id"]) for r in results}):
        s = np.array([r["score"] for r in results if int(r["category_id"]) == cid], np.float64)
        above = s[s >= confidence]
        by_class[categories.get(cid, f"class {cid}")] = {
            "detections": int(above.size), "per_frame": round(above.size / frames, 3),
            "median_score": round(float(np.median(above)), 3) if above.size else None,
            "max_score": round(float(s.max()), 3), "at_floor": int(s.size)}
    counts, _ = np.histogram(scores, bins=np.asarray(SCORE_EDGES))
    record: dict[str, Any] = {
        "detections": int(shown.sum()), "per_frame": round(float(shown.sum()) / frames, 3),
        "frames_with_detections": sum(any(r["score"] >= confidence for r in o.results[key]) for o in outcomes),
        "by_class": by_class,
        "score_histogram": {"edges": list(SCORE_EDGES), "counts": counts.tolist()},
        "ms_per_frame": round(sum(o.ms[key] for o in outcomes) / frames, 2),
    }
    if key == "rectified":
        record["planes_per_frame"] = _spread([o.planes for o in outcomes])
        record["tiles_per_frame"] = _spread([o.tiles for o in outcomes])
        record["frames_without_plane"] = sum(o.planes == 0 for o in outcomes)
    return record


def measured_modes(outcomes: Sequence[Any], names: Sequence[str], confidence: float,
                   categories: Mapping[int, str]) -> dict[str, dict[str, Any]]:
    """``{mode key: record}`` for the modes ``names``."""
    return {mode(n).key: measured_mode(outcomes, n, confidence, categories) for n in names}


def measured_markdown(report: Mapping[str, Any]) -> str:
    """The tables of a report without ground truth: per mode, detections per frame by class, then
    planes and tiles per frame."""
    from hazviz.eval.modes import in_order, label
    from hazviz.eval.render import markdown_rows

    confidence = report.get("params", {}).get("detector", {}).get("confidence")
    keys = in_order(list(report["modes"]))
    lines = [f"No ground truth: no AP. Detections at or above the display confidence {confidence:g} "
             f"(at floor: every detection down to score {report.get('score_floor', 0):g}).\n"]
    rows = [{"method": label(k), "detections / frame": report["modes"][k]["per_frame"],
             "frames with detections": report["modes"][k]["frames_with_detections"],
             "ms / frame": report["modes"][k]["ms_per_frame"]} for k in keys]
    lines.append(markdown_rows(rows))
    rows = [{"method": label(k), "class": name, **cell}
            for k in keys for name, cell in report["modes"][k]["by_class"].items()]
    if rows:
        lines.append("By class:\n\n" + markdown_rows(rows))
    rect = report["modes"].get("rectified")
    if rect is not None and rect.get("planes_per_frame"):
        lines.append("Rectified pipeline per frame:\n\n" + markdown_rows([
            {"": "planes", **rect["planes_per_frame"]}, {"": "tiles", **rect["tiles_per_frame"]}])
            + f"\n{rect['frames_without_plane']} of {report['frames']} frames found no plane.\n")
    return "\n".join(lines)


def measured_rows(report: Mapping[str, Any]):
    """CSV rows of a report without ground truth: one per mode and class (class ``all`` first)."""
    for key, m in report["modes"].items():
        yield {"mode": key, "class": "all", "detections": m["detections"], "per_frame": m["per_frame"],
               "ms_per_frame": m["ms_per_frame"]}
        for name, cell in m["by_class"].items():
            yield {"mode": key, "class": name, **cell}


def plot_measured(report: Mapping[str, Any], path: Any, dpi: float = 120) -> Any:
    """Detections per frame by class, a bar per mode (PNG, SVG or PDF by the suffix of ``path``)."""
    from hazviz.eval.modes import in_order, label, mode
    from hazviz.eval.render import pyplot, save_figure

    plt = pyplot()
    keys = in_order(list(report["modes"]))
    classes = sorted({c for k in keys for c in report["modes"][k]["by_class"]})
    fig, ax = plt.subplots(figsize=(7, 0.3 * max(4, len(classes)) + 1.2), dpi=dpi)
    y = np.arange(len(classes))
    height = 0.8 / max(1, len(keys))
    for i, k in enumerate(keys):
        cells = report["modes"][k]["by_class"]
        ax.barh(y + (i - (len(keys) - 1) / 2) * height, [cells.get(c, {}).get("per_frame", 0.0) for c in classes],
                height, label=label(k), color=mode(k).colour)
    ax.set_yticks(y, classes, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("detections per frame")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"no ground truth: {report['frames']} frames", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi)
