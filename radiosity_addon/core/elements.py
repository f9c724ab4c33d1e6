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

__all__ = ["subdivide", "ElementMap", "auto_element_size"]


class ElementMap:
    """The element scene and, per element, its parent patch; ``corner_element[t, k]`` is
    the element of triangle t that holds corner k."""

    def __init__(self, elements: PatchScene, parent: np.ndarray, corner_element: np.ndarray,
                 bary: np.ndarray | None = None):
        self.scene = elements
        self.parent = parent
        self.corner_element = corner_element
        #: (E,3,3): each element corner's barycentric coordinates in its parent triangle
        self.bary = bary

    def parent_corners(self, values):
        """(T,3,...) values at the parent scene's corners from per-element-corner values
        (E,3,...): each parent corner takes the value of the element corner that sits on it."""
        e_c, slot = self._corner_slots()
        return np.asarray(values)[e_c, slot]

    def _corner_slots(self):
        """(T,3) the element holding each parent corner, and (T,3) which of its corners
        sits there."""
        e_c = self.corner_element
        # bary[e, s, k] = 1 for the element corner s that sits on parent corner k
        return e_c, np.argmax(np.einsum("tksk->tks", self.bary[e_c]), axis=2)

    def written_corners(self):
        """(E,3) bool: the element corners that sit on a parent corner (their values are
        the parents' colors; the others only hold light)."""
        e_c, slot = self._corner_slots()
        out = np.zeros((self.scene.n_triangles, 3), bool)
        out[e_c, slot] = True
        return out

    def interpolate(self, corner_values):
        """(E,3,C) element-corner values interpolated from the parents' per-corner (T,3,C)."""
        x = np.asarray(corner_values, np.float64)
        return np.einsum("ekj,ejc->ekc", self.bary, x[self.parent])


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
    longest = np.where(scene.valid, edges.max(1), 0.0)
    if not np.all(np.isfinite(longest)):
        raise ValueError("faces too large to split into elements (non-finite edge lengths)")
    n = np.maximum(1, np.ceil(longest / element_size)).astype(np.int64)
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
    el_bary = np.zeros((int((n * n).sum()), 3, 3))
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
        blocks.append((sel, vid[:, tt], ctri, len(tt), bary[tt]))
    # Elements in parent order, so element numbering is stable.
    counts = n * n
    start = np.cumsum(counts) - counts
    E = int(counts.sum())
    el_tris = np.zeros((E, 3), np.int64)
    parent = np.repeat(np.arange(T), counts)
    for sel, et, ctri, m, eb in blocks:
        rows = (start[sel][:, None] + np.arange(m)[None, :]).ravel()
        el_tris[rows] = et.reshape(-1, 3)
        el_bary[rows] = np.broadcast_to(eb, (len(sel),) + eb.shape).reshape(-1, 3, 3)
        corner_el[sel] = start[sel][:, None] + np.asarray(ctri)[None, :]
    el = _element_scene(scene, np.concatenate(verts), el_tris, parent, el_bary)
    # Sub-triangles of a valid parent are valid; degenerate parents stay degenerate.
    el.valid &= scene.valid[parent]
    emap = ElementMap(el, parent, corner_el, el_bary)
    cw = getattr(scene, "corner_weight", None)
    if cw is not None and el_bary is not None:
        # The elements on the parents' corners weigh as those corners do; the others
        # (inside a parent, not written) by their area.
        w = np.repeat(el.area[:, None], 3, axis=1)
        e_c, slot = emap._corner_slots()
        w[e_c, slot] = cw
        el.corner_weight = w
    return emap


def _element_scene(scene, V, el_tris, parent, el_bary):
    """The PatchScene of the elements: the parents' materials and lights, per-corner
    attributes (shading normals, textured colours) interpolated at the element corners,
    as the renderer interpolates them across the parent."""
    rho_d = scene.display_reflectance
    if rho_d.ndim == 3:
        rho_d = np.einsum("ekj,ejc->ekc", el_bary, rho_d[parent])
    else:
        rho_d = rho_d[parent]
    cn = None
    if scene.corner_normal is not None:
        cn = np.einsum("ekj,ejc->ekc", el_bary, scene.corner_normal[parent])
        ln = np.linalg.norm(cn, axis=2, keepdims=True)
        cn = np.where(ln > 1e-12, cn / np.maximum(ln, 1e-12), scene.normal[parent][:, None, :])
    rho, grid_mean = _element_reflectance(scene, parent, el_bary)
    el = PatchScene(V, el_tris, rho, scene.emission[parent],
                    material_index=scene.material_index[parent], receives=scene.receives[parent],
                    lights=scene.lights, sky=scene.sky,
                    two_sided_emission=scene.two_sided_emission, two_sided=scene.two_sided,
                    display_reflectance=rho_d, corner_normal=cn,
                    alpha=_alpha(scene, parent, el_bary),
                    lobe=None if getattr(scene, "lobe", None) is None else scene.lobe[parent],
                    metal=None if getattr(scene, "metal", None) is None else scene.metal[parent])
    # The mesh the renderer shades: Cycles' corner points and its shadow rays' offset off
    # the smooth surface are the parents' (reconstruct._cycles_corners, _lift).
    el.parent_scene, el.parent, el.parent_bary = scene, parent, el_bary
    el.grid_mean = grid_mean
    el.glossy_blur = getattr(scene, "glossy_blur", 0.0)
    return el


def _element_reflectance(scene, parent, el_bary):
    """(E, 3) each element's reflectance: its parent's, times the mean of the parent's
    texture detail (``reflectance_grid``) over the element, where the parent has one (a
    big textured face split into elements: each reflects its own part of the texture, as
    Cycles reads the texels there); and (E, 3) that mean (None without a grid)."""
    rho = scene.reflectance[parent]
    grid = getattr(scene, "reflectance_grid", None)
    if grid is None or el_bary is None:
        return rho, None
    from .textures import alpha_weighted_mean, grid_points, texture_detail

    exact = grid.lookup is not None
    # With the texels (the grid's lookup): the mean of 16 points spread over each element;
    # else the grid cells' at 4.  (A floor face's 15 cm bright strip beside a wall fell in
    # one cell of a quarter of the face: its 30 cm elements reflected the cell's mean, and
    # the wall above them baked 40 % dark against Cycles.)
    P = grid_points(4 if exact else 2)
    e = np.flatnonzero(grid.row[parent] >= 0)
    mean = np.ones((len(parent), 3))
    for a in range(0, len(e), 16384 if exact else 65536):
        ee = e[a:a + (16384 if exact else 65536)]
        pb = np.einsum("pk,ekj->epj", P, el_bary[ee]).reshape(-1, 3)
        pt = np.repeat(parent[ee], len(P))
        r = texture_detail(scene, pt, pb[:, 1], pb[:, 2], exact=exact).reshape(len(ee), len(P), 3)
        cut = scene.alpha
        if cut is not None and cut.tested[parent[ee]].any():
            # A cut-out's element: the mean over the part of it that is there (the clear
            # texels read black, as Cycles reads them; the element's alpha counts apart).
            al = np.where(cut.tested[pt], np.clip(cut.lookup(pt, pb[:, 1], pb[:, 2]), 0.0, 1.0), 1.0)
            mean[ee] = alpha_weighted_mean(al.reshape(len(ee), len(P)), r, r.mean(axis=1))
        else:
            mean[ee] = r.mean(axis=1)
    return np.clip(rho * mean, 0.0, 1.0), mean


def _alpha(scene, parent, el_bary):
    """The parents' alpha cut-outs, looked up for their elements (None if there are none):
    an element's (u, v) is turned into its parent's."""
    a = scene.alpha
    if a is None:
        return None
    from .raycast import AlphaCutout

    def lookup(tri, u, v):
        b = el_bary[tri]
        w = np.stack([1.0 - u - v, u, v], axis=1)
        pb = np.einsum("nk,nkj->nj", w, b)
        return a.lookup(parent[tri], pb[:, 1], pb[:, 2])

    return AlphaCutout(a.tested[parent], lookup)


#: Auto elements: a face is split when its longest edge exceeds this share of the scene's
#: size (the diagonal of its bounding box) -- the one-quad walls of a low-poly room.
AUTO_FRACTION = 1.0 / 8.0
#: Auto elements never make more than this many elements in all (beyond the scene's own
#: triangles, which stay elements): the element size grows until they fit.
AUTO_EXTRA = 200_000


def auto_element_size(scene: PatchScene, fraction: float = AUTO_FRACTION,
                      max_extra: int = AUTO_EXTRA) -> float:
    """An element size for scenes with faces that are large for the scene, or 0.0 when
    no face is: ``fraction`` of the bounding-box diagonal of the valid faces, grown (by
    factors of sqrt 2) until the split adds at most ``max_extra`` elements.

    A big face holds one value per corner; the light across it (the hot spot under a lamp,
    the dark band along a wall's foot) is then neither in the solve nor in the values the
    final gather reads where its rays land.  Elements hold it; the mesh is not changed."""
    ok = np.flatnonzero(scene.valid)
    if len(ok) == 0:
        return 0.0
    lo = scene.tri_vertices[ok].reshape(-1, 3).min(axis=0)
    hi = scene.tri_vertices[ok].reshape(-1, 3).max(axis=0)
    # Faces that glow are not what needs elements: their own light is uniform.
    ok = ok[~np.any(scene.emission[ok] > 0, axis=1)]
    tri = scene.tri_vertices[ok]
    size = float(fraction) * float(np.linalg.norm(hi - lo))
    if not (size > 0 and np.isfinite(size)):
        return 0.0
    longest = np.max(np.stack([np.linalg.norm(tri[:, (k + 1) % 3] - tri[:, k], axis=1)
                               for k in range(3)], axis=1), axis=1)
    if not np.any(longest > size):
        return 0.0
    for _ in range(64):
        n = np.ceil(longest[longest > size] / size)
        if float((n * n - 1).sum()) <= max_extra:
            return size
        size *= np.sqrt(2.0)
    return 0.0
