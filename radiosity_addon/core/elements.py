"""Substructuring (Cohen et al. 1986): patches split into smaller elements that receive.

Each triangle whose longest edge exceeds ``element_size`` is split into n x n similar
sub-triangles (n = ceil(longest / size)).  The original vertices keep their indices, so
values reconstructed at them from the elements serve the original mesh's corners; new
vertices are private to their triangle (elements never need to be conforming: they only
hold light, they are never written to a mesh).
"""
from __future__ import annotations

import numpy as np

from .geometry import PatchScene

__all__ = ["subdivide", "ElementMap"]


class ElementMap:
    """The element scene and, per element, its parent patch; ``corner_element[t, k]`` is
    the element of triangle t that holds corner k."""

    def __init__(self, elements: PatchScene, parent: np.ndarray, corner_element: np.ndarray):
        self.scene = elements
        self.parent = parent
        self.corner_element = corner_element


def _template(n):
    """Barycentric points (P,3) and triangles (n*n,3) of an n-fold split, corners first."""
    ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
    idx = {p: k for k, p in enumerate(ij)}
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append((idx[(i, j)], idx[(i + 1, j)], idx[(i, j + 1)]))
            if i + j < n - 1:
                tris.append((idx[(i + 1, j)], idx[(i + 1, j + 1)], idx[(i, j + 1)]))
    bary = np.array([[1 - (i + j) / n, i / n, j / n] for i, j in ij])
    tris = np.array(tris)
    # Corner k of the parent -> the template element that contains it.
    corner_pts = [idx[(0, 0)], idx[(n, 0)], idx[(0, n)]]
    corner_tri = [int(np.flatnonzero((tris == c).any(1))[0]) for c in corner_pts]
    return bary, tris, corner_pts, corner_tri


def _per_triangle(x):
    """(T,3) from per-triangle (T,3) or per-corner (T,3,3) values (their mean)."""
    return x.mean(axis=1) if x.ndim == 3 else x


def subdivide(scene: PatchScene, element_size: float, max_elements: int = 4_000_000) -> ElementMap:
    """Split every valid triangle longer than ``element_size`` into elements."""
    if not element_size > 0:
        raise ValueError(f"element_size must be > 0, got {element_size}")
    tri = scene.tri_vertices
    T = scene.n_triangles
    edges = np.stack([np.linalg.norm(tri[:, (k + 1) % 3] - tri[:, k], axis=1) for k in range(3)], 1)
    n = np.maximum(1, np.ceil(edges.max(1) / element_size)).astype(np.int64)
    n[~scene.valid] = 1
    total = int((n * n).sum())
    if total > max_elements:
        raise ValueError(f"element_size {element_size:g} would make {total} elements "
                         f"(limit {max_elements}); choose a larger element size")
    V0 = len(scene.vertices)
    verts = [scene.vertices]
    tris_out = [None] * T
    parent_out = [None] * T
    corner_el = np.zeros((T, 3), np.int64)
    next_v = V0
    blocks = []
    for k in np.unique(n):
        sel = np.flatnonzero(n == k)
        bary, tt, cpts, ctri = _template(int(k))
        P = len(bary)
        inner = np.setdiff1d(np.arange(P), cpts)            # template points that are new
        pts = np.einsum("pk,tkc->tpc", bary[inner], tri[sel])  # (S, P-3, 3)
        vid = np.empty((len(sel), P), np.int64)
        vid[:, cpts] = scene.triangles[sel]
        vid[:, inner] = next_v + np.arange(len(sel) * len(inner)).reshape(len(sel), len(inner))
        next_v += len(sel) * len(inner)
        verts.append(pts.reshape(-1, 3))
        blocks.append((sel, vid[:, tt], ctri, len(tt)))
    # Elements in parent order, so element numbering is stable.
    counts = n * n
    start = np.cumsum(counts) - counts
    E = int(counts.sum())
    el_tris = np.zeros((E, 3), np.int64)
    parent = np.repeat(np.arange(T), counts)
    for sel, et, ctri, m in blocks:
        rows = (start[sel][:, None] + np.arange(m)[None, :]).ravel()
        el_tris[rows] = et.reshape(-1, 3)
        corner_el[sel] = start[sel][:, None] + np.asarray(ctri)[None, :]
    V = np.concatenate(verts)
    el = PatchScene(V, el_tris, scene.reflectance[parent], scene.emission[parent],
                    material_index=scene.material_index[parent], receives=scene.receives[parent],
                    lights=scene.lights, sky=scene.sky,
                    two_sided_emission=scene.two_sided_emission, two_sided=scene.two_sided,
                    display_reflectance=_per_triangle(scene.display_reflectance)[parent])
    # Sub-triangles of a valid parent are valid; degenerate parents stay degenerate.
    el.valid &= scene.valid[parent]
    return ElementMap(el, parent, corner_el)
