"""Per-angle summary of where the rectified pipeline loses each sign.

The per-sign records come from :func:`hazviz.detect.diagnose.diagnose_result`; this module
groups them the way the eval report does.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from hazviz.detect.diagnose import CAUSES


def summarize(records: Sequence[dict[str, Any]], key: str | None = None) -> list[dict[str, Any]]:
    """Per value of ``key`` (default: ``condition`` when the records have one, else ``angle_deg``):
    sign count, share on a found plane, median |yaw error| and virtual width, share in a whole
    tile, detector hits in tiles, recall at IoU 0.5 / 0.3, the skipped whole tiles, and causes."""
    if key is None:
        key = "condition" if any(r.get("condition") is not None for r in records) else "angle_deg"
    groups: dict[Any, list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault(r.get(key), []).append(r)
    rows = []
    for value in sorted(groups, key=lambda v: (v is None, v if isinstance(v, (int, float)) else str(v))):
        rs = groups[value]
        n = len(rs)
        yaw = [r["yaw_error_deg"] for r in rs if r["yaw_error_deg"] is not None]
        width = [r["virtual_width_px"] for r in rs if r["virtual_width_px"] is not None]
        row: dict[str, Any] = {
            key: value, "signs": n,
            "on plane": round(sum(r["plane"] is not None for r in rs) / n, 3),
            "yaw err (°)": round(float(np.median(yaw)), 1) if yaw else None,
            "raw width (px)": round(float(np.median([r["gt_width_px"] for r in rs])), 1),
            "virtual width (px)": round(float(np.median(width)), 1) if width else None,
            "whole in a tile": round(sum(r["whole_tiles"] > 0 for r in rs) / n, 3),
            "tile hit": round(sum(r["tile_iou"] >= 0.5 for r in rs) / n, 3),
            "R50": round(sum(r["iou"] >= 0.5 for r in rs) / n, 3),
            "R30": round(sum(r["iou"] >= 0.3 for r in rs) / n, 3),
            "wrong class": round(sum(r["iou"] < 0.5 <= r["iou_any_class"] for r in rs) / n, 3),
        }
        skipped = [r.get("skipped_as") for r in rs if r["cause"] != "found" and r.get("skipped_as")]
        row["whole tile skipped"] = ", ".join(f"{n_} {k}" for k, n_ in sorted(
            {k: skipped.count(k) for k in set(skipped)}.items())) or "-"
        for c in CAUSES[:-1]:
            row[f"lost: {c}"] = sum(r["cause"] == c for r in rs)
        rows.append(row)
    return rows
