"""Tables and plots of the error breakdown (:mod:`hazviz.eval.errors`) in an eval report: a mode's
``errors`` record (``eval --diagnose``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hazviz.eval.coco import value_sort_key
from hazviz.eval.errors import ERROR_KINDS, confusions
from hazviz.eval.modes import in_order, label, mode
from hazviz.eval.render import fmt, pyplot, save_figure
from hazviz.params_text import markdown_cell as md_cell


def _modes(report: Mapping[str, Any]) -> list[str]:
    return [k for k in in_order(list(report["modes"])) if "errors" in report["modes"][k]]


def _cells(report: Mapping[str, Any], key: str | None) -> list[tuple[str, str, Mapping[str, Any]]]:
    """``(group value, mode key, cell)`` rows: the overall cells when ``key`` is None, else per value of ``key``."""
    modes = _modes(report)
    if key is None:
        return [("all", m, report["modes"][m]["errors"]["overall"]) for m in modes]
    values: set[str] = set()
    for m in modes:
        values.update(report["modes"][m]["errors"]["by"].get(key, {}))
    return [(value, m, report["modes"][m]["errors"]["by"][key][value]) for value in sorted(values, key=value_sort_key)
            for m in modes if value in report["modes"][m]["errors"]["by"].get(key, {})]


def _heading(key: str | None) -> str:
    return "frames" if key is None else {"angle_deg": "angle (°)", "distance_m": "distance (m)"}.get(key, key)


def counts_table(report: Mapping[str, Any], key: str | None = None) -> str:
    """Per mode (and per value of metadata ``key`` when given): how many false positives of each
    kind, and missed signs, above the display confidence."""
    lines = [f"| {md_cell(_heading(key))} | method | " + " | ".join(ERROR_KINDS) + " |",
             "|---|---|" + "---:|" * len(ERROR_KINDS)]
    for value, m, cell in _cells(report, key):
        lines.append(f"| {md_cell(value)} | {md_cell(label(m))} | "
                     + " | ".join(str(cell["counts"][k]) for k in ERROR_KINDS) + " |")
    return "\n".join(lines) + "\n"


def costs_table(report: Mapping[str, Any], key: str | None = None) -> str:
    """Per mode (and value of ``key``): AP50, then what each kind costs of it on the whole curve,
    in two rows: fixed alone (TIDE's dAP50) and its share of 1 − AP50 (the shares add up to it)."""
    lines = [f"| {md_cell(_heading(key))} | method | AP50 | cost | " + " | ".join(ERROR_KINDS) + " | sum |",
             "|---|---|---:|---|" + "---:|" * (len(ERROR_KINDS) + 1)]
    for value, m, cell in _cells(report, key):
        for name, field in (("dAP50 alone", "dAP50"), ("share of 1 − AP50", "AP50_share")):
            costs = cell[field]
            total = None if cell["AP50"] is None else sum(v for v in costs.values() if v is not None)
            lines.append(f"| {md_cell(value)} | {md_cell(label(m))} | {fmt(cell['AP50'])} | {name} | "
                         + " | ".join(fmt(costs[k]) for k in ERROR_KINDS) + f" | {fmt(total)} |")
    return "\n".join(lines) + "\n"


def missed_causes_table(report: Mapping[str, Any]) -> str:
    """Where the rectified pipeline lost the signs missed above the display confidence, overall and
    per value of every metadata key; empty without the diagnosis."""
    errors = report["modes"].get("rectified", {}).get("errors")
    if not errors or "missed_by_cause" not in errors["overall"]:
        return ""
    causes: list[str] = []
    cells = [("all", "", errors["overall"])] + [(key, value, cell) for key, values in errors["by"].items()
                                                 for value, cell in values.items()]
    for _, _, cell in cells:
        causes += [c for c in cell["missed_by_cause"] if c not in causes]
    if not causes:
        return ""
    lines = ["| group | value | " + " | ".join(map(md_cell, causes)) + " |", "|---|---|" + "---:|" * len(causes)]
    for key, value, cell in cells:
        lines.append(f"| {md_cell(key)} | {md_cell(value)} | "
                     + " | ".join(str(cell["missed_by_cause"].get(c, 0)) for c in causes) + " |")
    return "\n".join(lines) + "\n"


def confusion_table(report: Mapping[str, Any], top: int = 10) -> str:
    """The largest off-diagonal cells of each mode's confusion matrix: a sign of one class boxed as another."""
    lines = ["| method | sign | detected as | count |", "|---|---|---|---:|"]
    for m in _modes(report):
        for true, pred, n in confusions(report["modes"][m]["errors"]["confusion"], top):
            lines.append(f"| {md_cell(label(m))} | {md_cell(true)} | {md_cell(pred)} | {n} |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def errors_markdown(report: Mapping[str, Any]) -> str:
    """Every table of the breakdown; empty when the report has none."""
    modes = _modes(report)
    if not modes:
        return ""
    confidence = report["modes"][modes[0]]["errors"]["confidence"]
    keys: list[str] = []
    for m in modes:
        keys += [k for k in report["modes"][m]["errors"]["by"] if k not in keys]
    parts = [f"False positives by kind, and missed signs, above the display confidence {confidence:g}:\n\n"
             + counts_table(report),
             "What each kind costs of AP50 on the whole curve: AP50 with it alone fixed, minus AP50 (TIDE, "
             "Bolya et al. 2020), and its share of 1 − AP50 (averaged over every order of fixing the kinds; "
             "the shares add up to it):\n\n" + costs_table(report)]
    for key in keys:
        parts += [f"Errors by `{key}`:\n\n" + counts_table(report, key), costs_table(report, key)]
    causes = missed_causes_table(report)
    if causes:
        parts.append("Missed signs by where the rectified pipeline lost them:\n\n" + causes)
    table = confusion_table(report)
    if table:
        parts.append("Class confusions above the display confidence (largest first):\n\n" + table)
    return "\n".join(parts)


def error_plot_paths(plot: str | Path) -> tuple[Path, Path]:
    """``OUT.png`` -> (``OUT.errors.png``, ``OUT.confusion.png``): the breakdown's plots beside the AP plot."""
    p = Path(plot)
    return p.with_name(f"{p.stem}.errors{p.suffix}"), p.with_name(f"{p.stem}.confusion{p.suffix}")


def plot_errors(report: Mapping[str, Any], errors_path: str | Path, confusion_path: str | Path,
                dpi: float = 120) -> list[Path]:
    """The breakdown as two figures: per error kind its count and its share of 1 − AP50, a bar
    per mode; and each mode's confusion matrix. Nothing is written when the report has no breakdown."""
    modes = _modes(report)
    if not modes:
        return []
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), dpi=dpi)
    y = np.arange(len(ERROR_KINDS))
    height = 0.8 / len(modes)
    for i, m in enumerate(modes):
        cell = report["modes"][m]["errors"]["overall"]
        offset = (i - (len(modes) - 1) / 2) * height
        axes[0].barh(y + offset, [cell["counts"][k] for k in ERROR_KINDS], height, label=label(m), color=mode(m).colour)
        axes[1].barh(y + offset, [cell["AP50_share"][k] or 0.0 for k in ERROR_KINDS], height, label=label(m),
                     color=mode(m).colour)
    confidence = report["modes"][modes[0]]["errors"]["confidence"]
    for ax, title in zip(axes, (f"count above confidence {confidence:g}", "share of 1 − AP50 (the AP50 it costs)")):
        ax.set_yticks(y, ERROR_KINDS)
        ax.invert_yaxis()
        ax.set_title(title, fontsize=10)
        ax.grid(axis="x", alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle(f"errors: {report['frames']} frames, {Path(str(report['dataset'])).name}", fontsize=10)
    fig.tight_layout()
    written = [save_figure(fig, errors_path, dpi)]
    written.append(_plot_confusion(report, modes, confusion_path, dpi))
    return written


def _plot_confusion(report: Mapping[str, Any], modes: list[str], path: str | Path, dpi: float) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(modes), figsize=(6.2 * len(modes), 5.6), dpi=dpi, squeeze=False)
    for ax, m in zip(axes[0], modes):
        confusion = report["modes"][m]["errors"]["confusion"]
        matrix = np.asarray(confusion["matrix"], np.float64)
        k = len(confusion["classes"])
        shown = matrix.copy()
        shown[np.arange(k), np.arange(k)] = 0  # the hits would drown the confusions in colour
        ax.imshow(shown, cmap="Reds", aspect="auto")
        dark = 0.6 * max(1.0, shown.max())
        for (g, p), n in np.ndenumerate(matrix):
            if n:
                ax.text(p, g, f"{int(n)}", ha="center", va="center", fontsize=6,
                        color="grey" if g == p else "white" if shown[g, p] > dark else "black")
        ax.set_xticks(range(len(confusion["columns"])), confusion["columns"], rotation=60, ha="right", fontsize=6)
        ax.set_yticks(range(k), confusion["classes"], fontsize=6)
        ax.axvline(k - 0.5, color="black", linewidth=0.8)
        ax.set_xlabel("detected as", fontsize=8)
        ax.set_ylabel("sign", fontsize=8)
        ax.set_title(f"{label(m)} (diagonal: hits, grey)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi)
