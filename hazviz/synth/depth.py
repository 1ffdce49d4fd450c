"""A RealSense-D435-like depth model applied to the renderer's true depth.

What it reproduces, and why it matters downstream (plane fitting and the ground filter):

* axial noise growing with z^2 (stereo: dz = z^2 * d_disp / (f * B)), about 5-10 mm at 1.5 m,
  spatially correlated because the stereo matcher aggregates over a window;
* 1 mm quantisation (depth_scale 1000);
* random dropouts and clustered holes, and more dropouts at grazing incidence (beyond ~60 degrees
  the projector's dots smear and matching fails);
* flying pixels at depth edges (mixed foreground/background depths);
* the stereo occlusion shadow to the left of a near object (seen by the left imager only);
* nothing outside the sensor's range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hazviz.synth.render import Rendered
from hazviz.synth.textures import smooth_noise


@dataclass(frozen=True)
class DepthModel:
    sigma_at_1m: tuple[float, float] = (0.0025, 0.0040)  # metres at 1 m, so 5.6-9 mm at 1.5 m
    correlation_px: float = 4.0
    white_fraction: float = 0.35  # share of the noise std that is per-pixel (the matcher correlates the rest)
    min_range_m: float = 0.28
    max_range_m: float = 6.0
    baseline_m: float = 0.050
    dropout: tuple[float, float] = (0.002, 0.008)
    hole_area: tuple[float, float] = (0.002, 0.008)
    hole_px: tuple[float, float] = (5.0, 12.0)
    grazing_start_deg: float = 62.0
    grazing_full_deg: float = 89.0
    grazing_max_drop: float = 0.65
    depth_scale: float = 1000.0


def _uniformish(field: np.ndarray) -> np.ndarray:
    """Map roughly unit-normal values to (0, 1) with the logistic approximation of the normal CDF."""
    return 1.0 / (1.0 + np.exp(-1.702 * field))


def sensor_depth(r: Rendered, fx: float, rng: np.random.Generator, model: DepthModel = DepthModel()) -> np.ndarray:
    """Measured depth as the sensor would report it.

    Args:
        r: the rendered frame (true depth, board coverage, incidence), all (H, W).
        fx: focal length in pixels (for the stereo shadow's disparity).
    Returns:
        (H, W) uint16 depth in 1/depth_scale metres, 0 = no measurement.
    """
    H, W = r.z.shape
    z = r.z.astype(np.float64).copy()

    # flying pixels: a partly covered board-edge pixel reports a depth between board and background
    edge = (r.board_alpha > 0.03) & (r.board_alpha < 0.97)
    mix = np.clip(r.board_alpha + 0.3 * rng.standard_normal((H, W)), 0, 1)
    behind = np.where(np.isfinite(r.z_behind), r.z_behind, np.inf)
    with np.errstate(invalid="ignore"):
        flying = np.where(np.isfinite(behind), mix * r.z_board + (1 - mix) * behind,
                          np.where(mix > 0.5, r.z_board, np.inf))
    z[edge] = flying[edge]

    valid = np.isfinite(z)
    disparity = np.where(valid, model.baseline_m * fx / np.where(valid, z, 1.0), 0.0)

    # stereo shadow: a pixel hidden from the right imager by something nearer on its right
    span = int(min(np.ceil(disparity.max() - disparity[valid].min()) if valid.any() else 0, 96))
    shadow = np.zeros((H, W), bool)
    for k in range(1, span + 1):
        shadow[:, :-k] |= disparity[:, k:] - disparity[:, :-k] > k

    sigma1 = rng.uniform(*model.sigma_at_1m)
    corr = smooth_noise(rng, H, W, model.correlation_px)
    corr /= max(float(corr.std()), 1e-6)
    white = rng.standard_normal((H, W), dtype=np.float32)
    a = model.white_fraction
    noise = np.sqrt(1 - a * a) * corr + a * white
    with np.errstate(invalid="ignore"):
        zn = z + sigma1 * z * z * noise

    theta = np.degrees(np.arccos(np.clip(r.cos_incidence, 0, 1)))
    t = np.clip((theta - model.grazing_start_deg) / (model.grazing_full_deg - model.grazing_start_deg), 0, 1)
    p_graze = model.grazing_max_drop * t * t * (3 - 2 * t)
    blotch = _uniformish(smooth_noise(rng, H, W, 3.0) * 1.3)
    drop = blotch < p_graze
    drop |= rng.random((H, W)) < rng.uniform(*model.dropout)
    holes = smooth_noise(rng, H, W, rng.uniform(*model.hole_px))
    drop |= holes > np.quantile(holes, 1 - rng.uniform(*model.hole_area))
    drop |= edge & (rng.random((H, W)) < 0.3)
    drop |= shadow

    ok = valid & ~drop & (zn >= model.min_range_m) & (zn <= model.max_range_m)
    out = np.zeros((H, W), np.uint16)
    out[ok] = np.clip(np.round(zn[ok] * model.depth_scale), 1, 65535).astype(np.uint16)
    return out
