"""Image texture lookup (core/textures.py, no bpy), as Cycles' Image Texture node reads."""
import numpy as np

from radiosity_addon.core.color import srgb_to_linear
from radiosity_addon.core.textures import sample_image, texel_index


def test_image_sampling_modes():
    pix = np.arange(12, dtype=np.float64).reshape(1, 4, 3)      # one row of 4 texels
    uv = np.array([[0.125, 0.5], [0.25, 0.5], [0.0, 0.5], [1.1, 0.5], [-0.1, 0.5]])
    lin = sample_image(pix, uv)[:, 0]
    np.testing.assert_allclose(lin[:2], [0.0, 1.5])              # a texel center; halfway
    np.testing.assert_allclose(lin[2], 4.5)                      # wraps: texels 3 and 0
    np.testing.assert_allclose(sample_image(pix, uv, "Closest")[:, 0], [0, 3, 0, 0, 9])
    ext = sample_image(pix, uv, "Linear", "EXTEND")[:, 0]
    np.testing.assert_allclose(ext[2:], [0.0, 9.0, 0.0])
    clip = sample_image(pix, uv, "Linear", "CLIP")[:, 0]
    np.testing.assert_allclose(clip[2:], [0.0, 0.9, 0.0])          # black beyond the edge
    mir = sample_image(pix, uv, "Linear", "MIRROR")[:, 0]
    np.testing.assert_allclose(mir[2], 0.0)


def test_texel_index_per_extension():
    i = np.array([-5, -1, 0, 3, 4, 7])
    assert texel_index(i, 4, "REPEAT")[0].tolist() == [3, 3, 0, 3, 0, 3]
    assert texel_index(i, 4, "EXTEND")[0].tolist() == [0, 0, 0, 3, 3, 3]
    assert texel_index(i, 4, "MIRROR")[0].tolist() == [3, 0, 0, 3, 3, 0]
    idx, inside = texel_index(i, 4, "CLIP")
    assert idx.tolist() == [0, 0, 0, 3, 3, 3] and inside.tolist() == [False, False, True, True, False, False]


def test_two_dimensional_bilinear_and_closest():
    pix = np.zeros((2, 2, 3))
    pix[0, 0], pix[0, 1], pix[1, 0], pix[1, 1] = 1.0, 2.0, 3.0, 4.0     # row 0 at v = 0
    uv = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.5, 0.5], [0.5, 0.25]])
    np.testing.assert_allclose(sample_image(pix, uv)[:, 0], [1.0, 2.0, 3.0, 2.5, 1.5])
    np.testing.assert_allclose(sample_image(pix, uv, "Closest")[:, 0], [1.0, 2.0, 3.0, 4.0, 2.0])
    # Cubic and Smart read as Linear.
    np.testing.assert_array_equal(sample_image(pix, uv, "Cubic"), sample_image(pix, uv))


def test_srgb_values_are_interpolated_as_stored_then_made_linear():
    pix = np.array([[[0.0] * 3, [1.0] * 3]])                           # a black and a white texel
    uv = np.array([[0.5, 0.5]])                                        # halfway between centers
    got = sample_image(pix, uv, srgb=True)[0, 0]
    assert got == srgb_to_linear(0.5) and abs(got - 0.214) < 1e-3     # not 0.5
    assert sample_image(pix, uv)[0, 0] == 0.5                          # float: linear already
    # Values outside [0, 1] are clipped before the curve.
    assert sample_image(pix * 2.0, uv, srgb=True)[0, 0] == 1.0
