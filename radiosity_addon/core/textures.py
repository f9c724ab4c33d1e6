"""Image texture lookup as Cycles' Image Texture node reads it, on NumPy pixel arrays.

``pix`` is an (h, w, c) array, row 0 at v = 0 (Blender's pixel order); UVs are (n, 2).
"""
from __future__ import annotations

import numpy as np

from .color import srgb_to_linear

__all__ = ["ReflectanceGrid", "alpha_weighted_mean", "box_mean", "grid_cell_corners", "grid_points", "summed_area", "reflectance_at", "sample_image", "texel_index", "texture_detail"]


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
    uv = np.clip(np.asarray(uv, np.float64), -1e6, 1e6)     # (huge UVs: no integer overflow)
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


# ------------------------------------------------------------ texture detail inside a face
def grid_points(k: int) -> np.ndarray:
    """(k*k, 3) barycentric weights of the centroids of the k*k sub-triangles a triangle
    splits into (each edge cut in k), in the order :func:`grid_cell` numbers them."""
    return grid_cell_corners(k).mean(axis=1)


def alpha_weighted_mean(alpha, values, fallback):
    """(n, C) the mean of ``values`` (n, m, C) over their m points weighted by ``alpha``
    (n, m): the mean over the part of a cut-out that is there (its clear texels' colors
    are never seen); ``fallback`` (n, C) where nothing of it is there."""
    sw = alpha.sum(axis=1)
    out = np.einsum("nm,nmc->nc", alpha, values) / np.maximum(sw, 1e-12)[:, None]
    return np.where((sw > 1e-6)[:, None], out, fallback)


def grid_cell_corners(k: int) -> np.ndarray:
    """(k*k, 3, 3) the barycentric weights of each sub-triangle's three corners: the k(k+1)/2
    upright ones, then the k(k-1)/2 upside-down ones, as :func:`grid_cell` numbers them."""
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    up = (i + j) <= k - 1
    down = (i + j) <= k - 2
    iu, ju, idn, jdn = i[up], j[up], i[down], j[down]
    uv = np.concatenate([np.stack([np.stack([iu, ju], 1), np.stack([iu + 1, ju], 1), np.stack([iu, ju + 1], 1)], 1),
                         np.stack([np.stack([idn + 1, jdn], 1), np.stack([idn, jdn + 1], 1),
                                   np.stack([idn + 1, jdn + 1], 1)], 1)]) / k      # (K, 3, 2)
    return np.concatenate([1.0 - uv.sum(axis=2, keepdims=True), uv], axis=2)


def summed_area(pix, srgb=False, step=1) -> np.ndarray:
    """(h + 1, w + 1, c) float64: the summed-area table of an image's (linear) values, row
    and column 0 zero, for :func:`box_mean`; ``step`` > 1: of the means of its step x step
    blocks (an image of h / step x w / step texels: 1 / step**2 of the work, for regions
    of many texels)."""
    if srgb:                              # 8-bit codes k / 255: one table lookup each
        codes = np.rint(np.clip(pix, 0.0, 1.0) * 255.0).astype(np.uint8)
        val = srgb_to_linear(np.arange(256) / 255.0)[codes]
    else:
        val = np.asarray(pix, np.float64)
    while step >= 2 and val.shape[0] >= 4 and val.shape[1] >= 4:      # halved, step a power of 2
        h, w = val.shape[0] // 2, val.shape[1] // 2
        val = 0.5 * (val[0:2 * h:2] + val[1:2 * h:2])
        val = 0.5 * (val[:, 0:2 * w:2] + val[:, 1:2 * w:2])
        step //= 2
    h, w, c = val.shape
    sat = np.zeros((h + 1, w + 1, c))
    np.add.accumulate(np.add.accumulate(val, axis=0), axis=1, out=sat[1:, 1:])
    return sat


def box_mean(sat, lo, hi, extension="REPEAT") -> np.ndarray:
    """(n, c) the mean of an image over the texels its UV boxes [lo, hi] ((n, 2) each)
    cover, at least one texel each (the nearest), from its :func:`summed_area` table:
    what the rays that land anywhere in a region read of the texture, on average.
    Repeat wraps the boxes; the other extensions clamp them to the image."""
    h, w = sat.shape[0] - 1, sat.shape[1] - 1
    x0 = np.floor(lo[:, 0] * w).astype(np.int64)
    y0 = np.floor(lo[:, 1] * h).astype(np.int64)
    x1 = np.maximum(np.ceil(hi[:, 0] * w).astype(np.int64), x0 + 1)
    y1 = np.maximum(np.ceil(hi[:, 1] * h).astype(np.int64), y0 + 1)
    if extension == "REPEAT":
        def F(X, Y):                      # the sum over [0, X) x [0, Y) of the tiled image
            qx, rx = np.divmod(X, w)
            qy, ry = np.divmod(Y, h)
            return ((qx * qy)[:, None] * sat[h, w] + qx[:, None] * sat[ry, w] + qy[:, None] * sat[h, rx]
                    + sat[ry, rx])
    else:
        x0 = np.clip(x0, 0, w - 1)
        y0 = np.clip(y0, 0, h - 1)
        x1 = np.clip(x1, x0 + 1, w)
        y1 = np.clip(y1, y0 + 1, h)

        def F(X, Y):
            return sat[Y, X]
    total = F(x1, y1) - F(x0, y1) - F(x1, y0) + F(x0, y0)
    return total / np.maximum((x1 - x0) * (y1 - y0), 1).astype(np.float64)[:, None]


def _cell_table(k):
    """(k, k, 2) the sub-triangle number of cell (i, j), up (0) or down (1); -1 outside."""
    t = np.full((k, k, 2), -1, np.int64)
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    up = (i + j) <= k - 1
    down = (i + j) <= k - 2
    n_up = int(up.sum())
    t[i[up], j[up], 0] = np.arange(n_up)
    t[i[down], j[down], 1] = n_up + np.arange(int(down.sum()))
    return t


def grid_cell(u, v, k: int) -> np.ndarray:
    """(n,) the sub-triangle of :func:`grid_points` that holds the points (1-u-v, u, v)
    (points on or just outside the triangle go to the nearest one)."""
    fu = np.clip(np.asarray(u, np.float64), 0.0, 1.0) * k
    fv = np.clip(np.asarray(v, np.float64), 0.0, 1.0) * k
    i = np.clip(np.floor(fu).astype(np.int64), 0, k - 1)
    j = np.clip(np.floor(fv).astype(np.int64), 0, k - 1)
    over = i + j > k - 1                          # past the far edge: its edge cell
    j = np.where(over, k - 1 - i, j)
    down = ~over & ((fu - i) + (fv - j) > 1.0) & (i + j <= k - 2)
    return _cell_table(k)[i, j, down.astype(np.int64)]


class ReflectanceGrid:
    """A texture's detail inside the faces it covers: per textured triangle, its mean
    reflectance over each of its k*k sub-triangles (:func:`grid_cell_corners`) over the
    face's own (their mean is 1).  The solve and the corner values take each face's (or
    element's) mean reflectance; a gather ray that lands right beside its point (a near
    hit) reads the part of the texture it lands on, as Cycles reads the texels there: a
    big textured face seen up close (a wall dark at its foot) reflects what is under the
    hit, not the face's mean.  ``tris`` (G,) the triangles, ``ratio`` (G, k*k, 3)."""

    def __init__(self, n_tris, tris, ratio, k):
        self.k = int(k)
        self.row = np.full(int(n_tris), -1, np.int64)
        self.row[np.asarray(tris, np.int64)] = np.arange(len(tris))
        self.ratio = np.asarray(ratio, np.float16)           # (2 bytes a value: Sponza 2 MB)
        #: Optional ``lookup(tri, u, v)`` -> (n, 3) the reflectance at the texels under the
        #: points of the grid's triangles (the export's; NumPy only), read at ray hits.
        self.lookup = None

    def ratio_at(self, tri, u, v) -> np.ndarray:
        """(n, 3) the reflectance at the points over their face's (1 off the grid)."""
        tri = np.asarray(tri, np.int64)
        out = np.ones((len(tri), 3))
        r = self.row[tri]
        m = np.flatnonzero(r >= 0)
        if len(m):
            out[m] = self.ratio[r[m], grid_cell(np.asarray(u)[m], np.asarray(v)[m], self.k)]
        return out


def texture_detail(scene, tri, u, v, exact=False):
    """(n, 3) the reflectance at the points (1-u-v, u, v) of triangles ``tri`` over their
    face's (``scene.reflectance``): the mean over the grid cell they lie in
    (``scene.reflectance_grid``; on an element scene its parent's, the element's (u, v)
    turned into its parent's), or None where the scene has no grid.  ``exact``: the
    texels under the points themselves where the grid has a ``lookup`` (ray hits)."""
    grid = getattr(scene, "reflectance_grid", None)
    parent = None
    if grid is None:
        parent = getattr(scene, "parent_scene", None)
        grid = None if parent is None else getattr(parent, "reflectance_grid", None)
        if grid is None:
            return None
    tri = np.asarray(tri, np.int64)
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    ptri = tri
    if parent is not None:
        w = np.stack([1.0 - u - v, u, v], axis=1)
        pb = np.einsum("nk,nkj->nj", w, scene.parent_bary[tri])
        ptri, u, v = scene.parent[tri], pb[:, 1], pb[:, 2]
    if exact and grid.lookup is not None:
        out = np.ones((len(tri), 3))
        m = np.flatnonzero(grid.row[ptri] >= 0)
        if len(m):
            rho = scene.reflectance[tri[m]]
            out[m] = np.where(rho > 1e-6, grid.lookup(ptri[m], u[m], v[m]) / np.maximum(rho, 1e-6), 1.0)
        return out
    r = grid.ratio_at(ptri, u, v)
    gm = None if parent is None else getattr(scene, "grid_mean", None)
    return r if gm is None else r / np.maximum(gm[tri], 1e-6)   # the element's own mean


def reflectance_at(scene, tri, u, v) -> np.ndarray:
    """(n, 3) the reflectance at the points (1-u-v, u, v) of triangles ``tri``: the face's
    (``scene.reflectance``) times its texture's detail there (:func:`texture_detail`)."""
    rho = scene.reflectance[np.asarray(tri, np.int64)]
    r = texture_detail(scene, tri, u, v)
    return rho if r is None else np.clip(rho * r, 0.0, 1.0)
