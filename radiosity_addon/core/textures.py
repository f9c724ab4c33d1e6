"""Image texture lookup as Cycles' Image Texture node reads it, on NumPy pixel arrays.

``pix`` is an (h, w, c) array, row 0 at v = 0 (Blender's pixel order); UVs are (n, 2).
"""
from __future__ import annotations

import numpy as np

from .color import srgb_to_linear

__all__ = ["sample_image", "texel_index"]


def texel_index(i, n, extension):
    """Texel indices wrapped by an Image Texture's extension; and which are inside (CLIP)."""
    if extension == "EXTEND":
        return np.clip(i, 0, n - 1), None
    if extension == "CLIP":
        inside = (i >= 0) & (i < n)
        return np.clip(i, 0, n - 1), inside
    if extension == "MIRROR":
        m = np.mod(i, 2 * n)
        return np.where(m < n, m, 2 * n - 1 - m), None
    return np.mod(i, n), None                                     # REPEAT


def sample_image(pix, uv, interpolation="Linear", extension="REPEAT", srgb=False) -> np.ndarray:
    """(n, c) image values at UVs (n, 2), as Cycles reads an Image Texture node: bilinear
    between texel centers (nearest texel for *Closest*; Cubic and Smart read as Linear),
    wrapped by the node's extension (Repeat, Extend, Clip: black outside, Mirror).
    ``srgb``: ``pix`` holds 8-bit sRGB values, made linear after the lookup (Cycles: a
    step between two stripes blends to 0.25, not 0.5, of the way in linear light)."""
    val = _lookup(pix, uv, interpolation, extension)
    return srgb_to_linear(np.clip(val, 0.0, 1.0)) if srgb else val


def _lookup(pix, uv, interpolation, extension):
    h, w = pix.shape[:2]
    uv = np.asarray(uv, np.float64)
    if interpolation == "Closest":
        x, ix = texel_index(np.floor(uv[:, 0] * w).astype(np.int64), w, extension)
        y, iy = texel_index(np.floor(uv[:, 1] * h).astype(np.int64), h, extension)
        out = pix[y, x]
        if ix is not None:
            out = out * (ix & iy)[:, None]
        return out
    fx = uv[:, 0] * w - 0.5
    fy = uv[:, 1] * h - 0.5
    x0 = np.floor(fx)
    y0 = np.floor(fy)
    ax, ay = fx - x0, fy - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    out = np.zeros((len(uv), pix.shape[2]))
    for dx, wx in ((0, 1 - ax), (1, ax)):
        x, ix = texel_index(x0 + dx, w, extension)
        for dy, wy in ((0, 1 - ay), (1, ay)):
            y, iy = texel_index(y0 + dy, h, extension)
            wgt = wx * wy
            if ix is not None:
                wgt = wgt * (ix & iy)
            out += wgt[:, None] * pix[y, x]
    return out
