"""Color transforms (core/color.py, no bpy)."""
import numpy as np

from radiosity_addon.core.color import LUMINANCE, linear_to_srgb, srgb_to_linear, to_display


def test_srgb_curve_known_values_and_round_trip():
    np.testing.assert_allclose(srgb_to_linear([0.0, 0.04045, 0.5, 1.0]),
                               [0.0, 0.04045 / 12.92, 0.21404114, 1.0], rtol=1e-7)
    x = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-12)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-12)
    # Continuous at the joins of the two pieces, and increasing.
    assert abs(linear_to_srgb(0.0031308) - 12.92 * 0.0031308) < 1e-6
    assert np.all(np.diff(linear_to_srgb(x)) > 0)


def test_to_display_clips_first_and_keeps_shape():
    lin = np.array([[-1.0, 0.0, 0.5], [1.0, 2.0, np.float32(0.18)]])
    d = to_display(lin)
    assert d.shape == (2, 3) and d.dtype == np.float64
    np.testing.assert_allclose(d[:, :2], [[0.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(d[0, 2], linear_to_srgb(0.5))
    assert np.all((d >= 0) & (d <= 1))


def test_luminance_weights_sum_to_one():
    assert abs(LUMINANCE.sum() - 1.0) < 1e-12
    assert LUMINANCE @ np.ones(3) == LUMINANCE.sum()


def test_mean_of_8_bit_srgb_pixels_equals_the_mean_of_their_linear_values():
    from radiosity_addon.core.color import srgb_mean_linear

    rng = np.random.default_rng(3)
    # A byte image as Blender hands it over: float32 values k / 255, skewed toward dark.
    codes = (255 * rng.random((5000, 3)) ** 3).astype(np.int64)
    pix = (codes / 255.0).astype(np.float32)
    np.testing.assert_allclose(srgb_mean_linear(pix), srgb_to_linear(pix).mean(axis=0), atol=1e-7)
    # A one-color image: its own linear value, not the curve of the mean code.
    one = np.full((7, 3), np.float32(200 / 255.0))
    np.testing.assert_allclose(srgb_mean_linear(one), srgb_to_linear(200 / 255.0), atol=1e-7)
    assert srgb_mean_linear(np.zeros((0, 3))).shape == (3,)
