"""Color transforms: the sRGB transfer curve both ways, the display value, luminance.

Linear values are scene-referred (the baked radiance); display values are what a screen
shows after the standard sRGB curve, clipped to [0, 1] first.
"""
from __future__ import annotations

import numpy as np

__all__ = ["LUMINANCE", "luminance", "srgb_to_linear", "linear_to_srgb", "to_display"]

#: Rec. 709 luminance weights: Cycles' color -> float conversion in the default scene space.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def luminance(x):
    """(...,) the luminance of (..., 3) linear RGB, channel by channel (no (..., 3) dot)."""
    x = np.asarray(x)
    return x[..., 0] * LUMINANCE[0] + x[..., 1] * LUMINANCE[1] + x[..., 2] * LUMINANCE[2]


def srgb_to_linear(c):
    """sRGB-encoded values (0..1) -> linear (the IEC 61966-2-1 curve)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def srgb_mean_linear(pix):
    """(C,) the mean linear color of 8-bit sRGB pixels ``pix`` (N, C) (every value k / 255,
    as Blender stores a byte image): from a histogram of the 256 codes per channel, with
    no power per pixel (Sponza's 25 textures of 1-4 M pixels took 3 s of the export in
    :func:`srgb_to_linear`; this is 10x faster and the same to 1e-8)."""
    p = np.asarray(pix)
    if len(p) == 0:
        return np.zeros(p.shape[1])
    lut = srgb_to_linear(np.arange(256) / 255.0)
    code = (np.clip(p, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.array([np.bincount(code[:, c], minlength=256) @ lut
                     for c in range(p.shape[1])]) / len(p)


def linear_to_srgb(c):
    """Linear values in [0, 1] -> sRGB-encoded (the inverse of :func:`srgb_to_linear`)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def to_display(linear):
    """Linear color -> display value in [0, 1]: clipped, then the sRGB transfer curve."""
    return linear_to_srgb(np.clip(np.asarray(linear, np.float64), 0.0, 1.0))
