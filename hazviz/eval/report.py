"""Tables, CSV and plots of an evaluation report, in the paper's layout.

A *report* is the JSON document ``hazviz eval`` writes::

    {"dataset": ..., "frames": N, "model": ..., "params": {...}, "ground_truth": true,
     "score_floor": f,
     "modes": {"baseline": {"overall": Metrics, "by": {key: {value: Metrics}}, "ms_per_frame": ms,
                            "errors": ...}, ...}}

with the report keys of :data:`hazviz.eval.modes.MODES`. Metrics are COCO's on every detection down
to ``score_floor`` (see :mod:`hazviz.eval.coco`) beside precision, recall and F1 at the display
confidence ``params.detector.confidence`` (:mod:`hazviz.eval.errors`); ``errors`` is the error
breakdown of ``eval --diagnose`` (:mod:`hazviz.eval.report_errors`). Without ground truth
(``"ground_truth": false``) a mode holds what can be measured instead (:mod:`hazviz.eval.unannotated`).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from hazviz.eval import paper
from hazviz.eval import unannotated
from hazviz.eval.coco import METRICS, PAPER_METRICS, value_sort_key
from hazviz.eval.errors import THRESHOLD_METRICS
from hazviz.eval.modes import in_order
from hazviz.eval.modes import label as mode_label
from hazviz.eval.modes import mode as mode_of
from hazviz.eval.render import fmt, pyplot, save_figure
from hazviz.eval.report_errors import errors_markdown, plot_errors
from hazviz.params_text import markdown_cell as md_cell
from hazviz.safe_io import write_text

EXTRA_METRICS = ("R50", "R30")  # recall at IoU 0.5 and 0.3, beside the paper's four
TABLE_METRICS = PAPER_METRICS + EXTRA_METRICS + THRESHOLD_METRICS


def _modes(report: Mapping[str, Any]) -> list[str]:
    return in_order(list(report["modes"]))


def group_values(report: Mapping[str, Any], key: str) -> list[str]:
    """Every value of metadata ``key`` that any mode reports, sorted numerically where possible."""
    values: set[str] = set()
    for mode in report["modes"].values():
        values.update(mode["by"].get(key, {}))
    return sorted(values, key=value_sort_key)


def _header(first: str, metrics: Sequence[str]) -> list[str]:
    return [f"| {md_cell(first)} | method | " + " | ".join(map(md_cell, metrics)) + " |",
            "|---|---|" + "---:|" * len(metrics)]


def _row(first: str, method: str, metrics: Mapping[str, Any], names: Sequence[str]) -> str:
    return (f"| {md_cell(first)} | {md_cell(mode_label(method))} | "
            + " | ".join(fmt(metrics.get(m)) for m in names) + " |")


def grouped_table(report: Mapping[str, Any], key: str = "angle_deg",
                  metrics: Sequence[str] = TABLE_METRICS, overall: bool = True) -> str:
    """Markdown table in the layout of the paper's Table 2: per value of ``key``, one row per mode.

    Columns are AP50, AP75, AP, AR (the paper's), R50 and R30, then precision, recall and F1 at the
    display confidence. A final block gives all frames.
    """
    heading = {"angle_deg": "angle (°)", "distance_m": "distance (m)"}.get(key, key)
    lines = _header(heading, metrics)
    for value in group_values(report, key):
        for mode in _modes(report):
            cell = report["modes"][mode]["by"].get(key, {}).get(value)
            if cell is not None:
                lines.append(_row(value, mode, cell, metrics))
    if overall:
        for mode in _modes(report):
            lines.append(_row("all", mode, report["modes"][mode]["overall"], metrics))
    return "\n".join(lines) + "\n"


def overall_table(report: Mapping[str, Any], metrics: Sequence[str] = TABLE_METRICS) -> str:
    """One row per mode over all frames, with the time per frame."""
    lines = ["| method | " + " | ".join(metrics) + " | ms / frame |", "|---|" + "---:|" * (len(metrics) + 1)]
    for mode in _modes(report):
        m = report["modes"][mode]
        lines.append(f"| {md_cell(mode_label(mode))} | " + " | ".join(fmt(m['overall'].get(k)) for k in metrics)
                     + f" | {m.get('ms_per_frame', 0.0):.0f} |")
    return "\n".join(lines) + "\n"


def _ap50_at(report: Mapping[str, Any], mode: str, angle: str) -> float | None:
    cell = report["modes"].get(mode, {}).get("by", {}).get("angle_deg", {}).get(angle)
    return None if cell is None else cell.get("AP50")


def paper_comparison(report: Mapping[str, Any], metrics: Sequence[str] = PAPER_METRICS) -> str:
    """The paper's Table 2 layout with its own rows beside ours: per angle, every mode measured
    here, then the paper's baseline and ours; a final block compares all frames with its Table 1."""
    lines = _header("angle (°)", metrics)
    modes = _modes(report)

    def paper_rows(first: str, cells: Mapping[str, Mapping[str, float]]) -> None:
        for key in paper.PAPER_MODES:
            if key in cells:
                lines.append(_row(first, f"paper {mode_label(key)}", cells[key], metrics))

    for angle in group_values(report, "angle_deg"):
        for key in modes:
            cell = report["modes"][key]["by"].get("angle_deg", {}).get(angle)
            if cell is not None:
                lines.append(_row(angle, key, cell, metrics))
        cells = {m: {k: paper.table2_cell(angle, m, k) for k in metrics} for m in paper.PAPER_MODES}
        paper_rows(angle, {m: c for m, c in cells.items() if c[metrics[0]] is not None})
    for key in modes:
        lines.append(_row("all", key, report["modes"][key]["overall"], metrics))
    paper_rows("all", paper.TABLE1)
    return "\n".join(lines) + "\n"


def check_targets(report: Mapping[str, Any]) -> list[tuple[str, bool | None, str]]:
    """The reproduction's targets on AP50 per angle: ``(target, passed or None when not measurable, detail)``.

    - rectified ≥ baseline at every angle;
    - at |angle| ≥ 60°: rectified ≥ 3 × baseline, and above baseline-tiled;
    - at ±75°: rectified ≥ 0.6.
    """
    if not report.get("ground_truth", True):
        return []
    angles = group_values(report, "angle_deg")
    out: list[tuple[str, bool | None, str]] = []

    def val(mode: str, a: str) -> float:
        v = _ap50_at(report, mode, a)
        return float("nan") if v is None else v

    if "rectified" in report["modes"] and "baseline" in report["modes"]:
        bad = [a for a in angles if not val("rectified", a) >= val("baseline", a)]
        out.append(("rectified AP50 ≥ baseline at every angle", not bad,
                    "all angles" if not bad else "missed at " + ", ".join(f"{a}° ({val('rectified', a):.3f} < {val('baseline', a):.3f})" for a in bad)))
    steep = [a for a in angles if abs(float(a)) >= 60]
    if steep and "rectified" in report["modes"] and "baseline" in report["modes"]:
        bad = [a for a in steep if not val("rectified", a) >= 3 * val("baseline", a)]
        out.append(("|angle| ≥ 60°: rectified ≥ 3 × baseline", not bad,
                    ", ".join(f"{a}°: {val('rectified', a):.3f} vs 3×{val('baseline', a):.3f}" for a in steep)))
    if steep and "rectified" in report["modes"] and "baseline_tiled" in report["modes"]:
        bad = [a for a in steep if not val("rectified", a) > val("baseline_tiled", a)]
        out.append(("|angle| ≥ 60°: rectified > baseline-tiled", not bad,
                    ", ".join(f"{a}°: {val('rectified', a):.3f} vs {val('baseline_tiled', a):.3f}" for a in steep)))
    at75 = [a for a in angles if abs(float(a)) == 75]
    if at75 and "rectified" in report["modes"]:
        bad = [a for a in at75 if not val("rectified", a) >= 0.6]
        out.append(("rectified AP50 ≥ 0.6 at ±75°", not bad, ", ".join(f"{a}°: {val('rectified', a):.3f}" for a in at75)))
    return out


def targets_markdown(report: Mapping[str, Any]) -> str:
    rows = check_targets(report)
    if not rows:
        return ""
    lines = ["| target | met | detail |", "|---|---|---|"]
    for name, ok, detail in rows:
        met = "–" if ok is None else "yes" if ok else "no"
        lines.append(f"| {md_cell(name)} | {met} | {md_cell(detail)} |")
    return "\n".join(lines) + "\n"


def scoring_line(report: Mapping[str, Any]) -> str:
    """What the numbers are computed on: the score floor the AP reaches, the display confidence."""
    floor = report.get("score_floor")
    confidence = report.get("params", {}).get("detector", {}).get("confidence")
    if floor is None or confidence is None:
        return ""
    return (f"AP and AR on every detection down to score {floor:g}; P, R and F1 (IoU 0.5) on those at or "
            f"above the display confidence {confidence:g}.\n")


def markdown_report(report: Mapping[str, Any]) -> str:
    """Everything a reader needs: overall, Table 2 by angle, the other groupings, paper, targets,
    and with ``--diagnose`` the error breakdown."""
    head = f"**{report['frames']} frames** of `{report['dataset']}`, model `{report['model']}`\n"
    if not report.get("ground_truth", True):
        return head + "\n" + unannotated.measured_markdown(report)
    parts = [head, scoring_line(report), overall_table(report)]
    keys: list[str] = []
    for mode in report["modes"].values():
        keys += [k for k in mode["by"] if k not in keys]
    for key in keys:
        parts.append(f"By `{key}`:\n\n" + grouped_table(report, key, overall=False))
    if "angle_deg" in keys:
        parts.append("Beside the paper's Tables 1 and 2 (Cai, Hou et al., SSRR 2020; real captures, "
                     "YOLOv3-tiny):\n\n" + paper_comparison(report))
        targets = targets_markdown(report)
        if targets:
            parts.append("Targets:\n\n" + targets)
    errors = errors_markdown(report)
    if errors:
        parts.append(errors)
    return "\n".join(p for p in parts if p)


def csv_rows(report: Mapping[str, Any]) -> Iterable[dict[str, Any]]:
    """Long-format rows: mode, group key, group value, every metric, ms per frame (without ground
    truth: mode, class, what was measured)."""
    if not report.get("ground_truth", True):
        yield from unannotated.measured_rows(report)
        return
    metrics = METRICS + THRESHOLD_METRICS
    for mode in _modes(report):
        m = report["modes"][mode]
        yield {"mode": mode, "group": "all", "value": "", **{k: m["overall"].get(k) for k in metrics},
               "ms_per_frame": m.get("ms_per_frame")}
        for key, values in m["by"].items():
            for value, cell in values.items():
                yield {"mode": mode, "group": key, "value": value, **{k: cell.get(k) for k in metrics},
                       "ms_per_frame": ""}


def write_csv(rows: Iterable[Mapping[str, Any]], path: str | Path | None = None) -> str:
    """Write dict rows as CSV (to ``path`` when given); returns the text. Empty cells for None."""
    rows = list(rows)
    buf = io.StringIO()
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    text = buf.getvalue()
    if path is not None:
        write_text(path, text)
    return text


def plot_by_angle(series: Mapping[str, Mapping[str, float | None]], path: str | Path, metric: str = "AP50",
                  title: str = "", reference: Mapping[str, Mapping[int, float]] | None = None,
                  colors: Mapping[str, str] | None = None, dpi: float = 120) -> Path:
    """One line per series of ``{angle: value}``; ``reference`` adds cross markers (the paper's cells).

    ``colors`` maps a series or reference label to a matplotlib colour. The format follows the
    suffix of ``path`` (``.png``, ``.svg``, ``.pdf``); ``dpi`` sets a raster's resolution. Returns
    the written path.
    """
    plt = pyplot()
    colors = colors or {}
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=dpi)
    for label, values in series.items():
        pts = sorted(((float(a), v) for a, v in values.items() if v is not None), key=lambda p: p[0])
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=label, color=colors.get(label))
    for label, values in (reference or {}).items():
        pts = sorted(values.items())
        ax.scatter([a for a, _ in pts], [v for _, v in pts], marker="x", s=60, label=label, zorder=3,
                   color=colors.get(label))
    ax.set_xlabel("board angle (°)")
    ax.set_ylabel(metric)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi)


def plot_report(report: Mapping[str, Any], path: str | Path, metric: str = "AP50", with_paper: bool = True,
                dpi: float = 120) -> Path:
    """``metric`` against angle, one line per mode, with the paper's Table 2 cells as markers
    (PNG, SVG or PDF by the suffix of ``path``); without ground truth, the detections per frame
    by class instead."""
    if not report.get("ground_truth", True):
        return unannotated.plot_measured(report, path, dpi)
    series = {mode_label(m): {a: c.get(metric) for a, c in report["modes"][m]["by"].get("angle_deg", {}).items()}
              for m in _modes(report)}
    colors = {mode_label(m): mode_of(m).colour for m in _modes(report)}
    reference = None
    if with_paper and metric in PAPER_METRICS:
        reference = {f"paper {mode_label(k)}": {a: v[k][metric] for a, v in paper.TABLE2.items()}
                     for k in paper.PAPER_MODES}
        colors.update({f"paper {mode_label(k)}": mode_of(k).colour for k in paper.PAPER_MODES})
    return plot_by_angle(series, path, metric, title=f"{metric} vs. angle: {report['frames']} frames, {Path(str(report['dataset'])).name}",
                         reference=reference, colors=colors, dpi=dpi)


def sweep_rows(runs: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """One row per (grid point, mode): the varied parameters, overall metrics, AP50 per angle."""
    rows = []
    for run in runs:
        for mode, m in run["modes"].items():
            row: dict[str, Any] = {k: run["point"][k] for k in keys}
            row["mode"] = mode
            row.update({k: m["overall"].get(k) for k in TABLE_METRICS})
            for angle, cell in m["by"].get("angle_deg", {}).items():
                row[f"AP50@{angle}°"] = cell.get("AP50")
            row["ms_per_frame"] = round(m.get("ms_per_frame", 0.0), 1)
            rows.append(row)
    return rows


def plot_sweep(runs: Sequence[Mapping[str, Any]], keys: Sequence[str], path: str | Path, metric: str = "AP50",
               dpi: float = 120) -> Path:
    """``metric`` against angle, one line per grid point (and mode when several)."""
    series: dict[str, dict[str, float | None]] = {}
    for run in runs:
        point = ", ".join(f"{k.split('.')[-1]}={run['point'][k]}" for k in keys)
        for mode, m in run["modes"].items():
            name = point if len(run["modes"]) == 1 else f"{mode_label(mode)}: {point}"
            series[name] = {a: c.get(metric) for a, c in m["by"].get("angle_deg", {}).items()}
    return plot_by_angle(series, path, metric, title=f"sweep: {metric} vs. angle", dpi=dpi)


def report_plots(report: Mapping[str, Any], out: str | Path, stem: str, fmt: str, dpi: float = 120) -> list[Path]:
    """Every plot of a report in folder ``out``: ``<stem>_ap50_vs_angle.<fmt>`` and, with an error
    breakdown, ``<stem>_errors.<fmt>`` and ``<stem>_confusion.<fmt>``."""
    out = Path(out)
    written = [plot_report(report, out / f"{stem}_ap50_vs_angle.{fmt}", dpi=dpi)]
    return written + plot_errors(report, out / f"{stem}_errors.{fmt}", out / f"{stem}_confusion.{fmt}", dpi)
