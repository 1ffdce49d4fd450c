"""Photometric degradations: each changes the image the way its camera or print effect should."""

from __future__ import annotations

import numpy as np
import pytest

from hazviz.synth import photometric as P


def edges() -> np.ndarray:
    """(96, 96, 3) float32: a vertical edge in the left half, a horizontal one in the right half."""
    img = np.full((96, 96, 3), 0.2, np.float32)
    img[:, 24:48] = 0.8            # vertical edges at x = 24 and 48
    img[48:, 48:] = 0.8            # a horizontal edge at y = 48 (right half)
    return img


def grad_x(img):
    return np.abs(np.diff(img.mean(axis=2), axis=1))


def grad_y(img):
    return np.abs(np.diff(img.mean(axis=2), axis=0))


def test_exposure_scales_the_light():
    img = np.full((8, 8, 3), 0.4, np.float32)
    brighter, darker = P.exposure(img, 1.0), P.exposure(img, -1.0)
    assert darker.mean() < img.mean() < brighter.mean()
    # one stop is twice the linear light
    np.testing.assert_allclose(brighter ** 2.2, np.minimum(2 * 0.4 ** 2.2, 1), rtol=1e-4)


def test_gain_noise_grows_with_the_gain():
    rng = np.random.default_rng(0)
    flat = np.full((64, 64, 3), 0.5, np.float32)
    low, high = P.gain_noise(flat, rng, 1.0).std(), P.gain_noise(flat, rng, 8.0).std()
    assert 0 < low < high / 3
    assert abs(P.gain_noise(flat, rng, 8.0).mean() - 0.5) < 0.02  # noise, not a brightness change


def test_low_light_is_noisier_than_a_clean_image():
    rng = np.random.default_rng(1)
    flat = np.full((64, 64, 3), 0.5, np.float32)
    assert P.low_light(flat, rng, 3.0).std() > 5 * P.gain_noise(flat, rng, 1.0).std()


def test_motion_blur_smears_along_its_direction_only():
    img = edges()
    horizontal = P.motion_blur(img, 9, 0.0)
    # the vertical edges (steps along x) lose their sharpness, the horizontal edge keeps it
    assert grad_x(horizontal)[:, 20:30].max() < 0.5 * grad_x(img)[:, 20:30].max()
    assert grad_y(horizontal)[44:52, 60:90].max() == pytest.approx(grad_y(img)[44:52, 60:90].max(), abs=1e-5)
    vertical = P.motion_blur(img, 9, 90.0)
    assert grad_y(vertical)[44:52, 60:90].max() < 0.5 * grad_y(img)[44:52, 60:90].max()
    assert np.abs(P.motion_blur(img, 0.5, 0.0) - img).max() == 0  # below a pixel: unchanged
    assert P.motion_blur(img, 9, 33.0).mean() == pytest.approx(img.mean(), abs=1e-3)  # energy kept


def test_defocus_blurs_every_direction():
    img = edges()
    out = P.defocus_blur(img, 3.0)
    assert grad_x(out)[:, 20:30].max() < 0.5 * grad_x(img)[:, 20:30].max()
    assert grad_y(out)[44:52, 60:90].max() < 0.5 * grad_y(img)[44:52, 60:90].max()
    assert out.mean() == pytest.approx(img.mean(), abs=1e-3)


def test_jpeg_loses_more_at_low_quality():
    img = edges()
    img[..., 0] = np.linspace(0, 1, 96, dtype=np.float32)[None, :]  # colour detail for the chroma
    err_low = np.abs(P.jpeg(img, 10) - img).mean()
    err_high = np.abs(P.jpeg(img, 95) - img).mean()
    assert err_high < 0.5 * err_low and err_high < 0.01


def test_glare_brightens_a_spot_and_leaves_the_rest():
    img = np.full((100, 100, 3), [0.6, 0.1, 0.1], np.float32)  # a red sign
    out = P.glare(img, (30, 40), 8.0, 1.2)
    assert out[40, 30].min() > 0.98                     # saturated white at the core
    np.testing.assert_allclose(out[95, 95], img[95, 95], atol=1e-3)  # untouched far away
    assert (out >= img - 1e-6).all()


def test_colour_cast_changes_the_channel_balance():
    img = np.full((4, 4, 3), 0.5, np.float32)
    out = P.colour_cast(img, (1.3, 1.0, 0.7))
    assert out[0, 0, 0] > out[0, 0, 1] > out[0, 0, 2]


def test_print_fading_loses_saturation_and_density():
    red = np.full((4, 4, 3), [0.8, 0.05, 0.05], np.float32)
    faded = P.print_fading(red, 0.8)
    sat = lambda x: x.max(axis=2) - x.min(axis=2)  # noqa: E731
    assert sat(faded).mean() < 0.5 * sat(red).mean()
    assert faded.min() > red.min()                      # the ink's dark parts lighten towards paper
    np.testing.assert_allclose(P.print_fading(red, 0.0), red, atol=1e-6)


def test_random_degradation_keeps_the_image_valid_and_is_off_at_zero_strength():
    rng = np.random.default_rng(3)
    img = edges()
    np.testing.assert_array_equal(P.random_degradation(img, rng, 0.0), img)
    outs = [P.random_degradation(img, rng) for _ in range(40)]
    assert all(o.shape == img.shape and o.dtype == np.float32 and 0 <= o.min() and o.max() <= 1 for o in outs)
    assert sum(np.abs(o - img).mean() > 0.01 for o in outs) > 30  # most draws change something
