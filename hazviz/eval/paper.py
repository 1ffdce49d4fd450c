"""The published results of Cai, Hou et al., SSRR 2020, every cell of its Tables 1 and 2.

Real captures (MARS-Hazmat-RGBD, Intel RealSense), YOLOv3-tiny trained from scratch on
fronto-parallel images only; COCO metrics. "baseline" is the detector on the raw image, "ours"
(here ``rectified``) the plane-induced homography with sliding tiles.
"""

from __future__ import annotations

from hazviz.eval.coco import PAPER_METRICS  # the columns of both tables; AP and AR over IoU .50:.95

PAPER_MODES = ("baseline", "rectified")

# Table 1: the whole test set. mode -> metric -> value
TABLE1: dict[str, dict[str, float]] = {
    "baseline": dict(zip(PAPER_METRICS, (0.236, 0.053, 0.088, 0.150))),
    "rectified": dict(zip(PAPER_METRICS, (0.530, 0.193, 0.246, 0.351))),
}

# Table 2: by board yaw angle in degrees. angle -> mode -> metric -> value
_TABLE2_ROWS: tuple[tuple[int, tuple[float, ...], tuple[float, ...]], ...] = (
    # angle, baseline (AP50, AP75, AP, AR), ours (AP50, AP75, AP, AR)
    (-75, (0.009, 0.000, 0.001, 0.004), (0.132, 0.006, 0.034, 0.051)),
    (-60, (0.184, 0.016, 0.054, 0.077), (0.477, 0.055, 0.158, 0.216)),
    (-45, (0.329, 0.099, 0.139, 0.195), (0.645, 0.274, 0.303, 0.401)),
    (-30, (0.445, 0.149, 0.188, 0.272), (0.679, 0.365, 0.362, 0.456)),
    (0, (0.538, 0.222, 0.263, 0.357), (0.665, 0.386, 0.375, 0.492)),
    (30, (0.434, 0.090, 0.169, 0.247), (0.632, 0.367, 0.364, 0.455)),
    (45, (0.287, 0.041, 0.098, 0.145), (0.663, 0.361, 0.364, 0.460)),
    (60, (0.116, 0.015, 0.029, 0.045), (0.586, 0.179, 0.269, 0.351)),
    (75, (0.026, 0.000, 0.004, 0.005), (0.530, 0.114, 0.222, 0.281)),
)
TABLE2: dict[int, dict[str, dict[str, float]]] = {
    angle: {"baseline": dict(zip(PAPER_METRICS, base)), "rectified": dict(zip(PAPER_METRICS, ours))}
    for angle, base, ours in _TABLE2_ROWS
}

def table2_cell(angle: str | float, mode: str, metric: str) -> float | None:
    """The paper's value at a report's angle key (``"-75"``, ``"60.0"``), or None where it has none."""
    try:
        a = float(angle)
    except (TypeError, ValueError):
        return None
    if not a.is_integer():
        return None
    return TABLE2.get(int(a), {}).get(mode, {}).get(metric)
