"""Reconstruction of smooth per-corner / per-vertex values from per-triangle values.

Nodal averaging: a corner takes the area-weighted mean of the triangles around its vertex
that face the same way (normals within ``angle_deg``) and share its material, so the
corners of one vertex on a floor and on a wall (a room's corner) keep separate values.
"""
from __future__ import annotations

import copy

import numpy as np

from . import gloss as _gloss, seeds
from .bins import bincount_rows, unique_rows
from .bright import BrightFaces
from .color import luminance
from .lights import SkyLight

__all__ = ["group_mean", "corner_values", "smooth_corner_values", "vertex_values", "corner_radiance",
           "vertex_radiance", "corners_to_vertices"]

_MAX_PAIRS = 1 << 23


def _values(scene, tri_values):
    x = np.asarray(tri_values, np.float64)
    if x.shape[0] != scene.n_triangles:
        raise ValueError(f"tri_values has {x.shape[0]} rows but the scene has {scene.n_triangles} triangles")
    return x.reshape(scene.n_triangles, -1), x.shape[1:]


def corner_values(scene, tri_values, angle_deg: float = 30.0) -> np.ndarray:
    """(T, 3, C) values at the three corners of every triangle."""
    x, tail = _values(scene, tri_values)
    return _smooth(scene, x, tail, angle_deg, per_corner=False)


def smooth_corner_values(scene, corner_vals, angle_deg: float = 30.0) -> np.ndarray:
    """(T, 3, C): per-corner values averaged (area-weighted, or one weight per face corner
    where the scene has ``corner_weight``, see _smooth_plan) with the compatible corners of
    the same vertex -- the same rule as :func:`corner_values`, for values that were
    computed at the corners themselves (direct light), so that faces that meet smoothly
    show one value at their shared vertex."""
    xc = np.asarray(corner_vals, np.float64)
    T = scene.n_triangles
    if xc.shape[:2] != (T, 3):
        raise ValueError(f"corner_vals must have shape (T, 3, ...), got {xc.shape}")
    tail = xc.shape[2:]
    return _smooth(scene, xc.reshape(3 * T, -1), tail, angle_deg, per_corner=True)


#: Smoothing plans (the compatible corner pairs and their weights) are kept on the scene
#: for reuse by the next call when they have at most this many pairs (20 bytes a pair).
_CACHED_PAIRS = 1 << 25


def _smooth_plan(scene, angle_deg):
    """Chunks of (corners, local pair index, pair weights, partner corner, partner
    triangle, weight sums per corner): every corner's compatible partners at its vertex
    (same material, normals within ``angle_deg``); the weights and sums as pairs (by
    area, by the scene's ``corner_weight``, or by area twice without it).  Depends only on the scene's
    geometry and the angle, so a bake's several smoothing passes share it."""
    T = scene.n_triangles
    cos_lim = np.cos(np.radians(angle_deg))
    corner_tri = np.repeat(np.arange(T), 3)
    order = np.argsort(scene.triangles.ravel(), kind="stable")
    vsorted = scene.triangles.ravel()[order]
    first = np.r_[True, vsorted[1:] != vsorted[:-1]]
    gstart = np.flatnonzero(first)
    gcount = np.diff(np.r_[gstart, len(vsorted)])
    gid = np.cumsum(first) - 1
    deg = gcount[gid]                                  # partners of each sorted corner
    start = gstart[gid]
    w_tri = scene.area * scene.valid
    # With the face corners known (a Blender export), each face corner counts once, on
    # the triangle that stands for it in Cycles' vertex bake; else area-weighted.
    cw = getattr(scene, "corner_weight", None)
    if cw is not None:
        cw = np.asarray(cw, np.float64).ravel() * np.repeat(scene.valid, 3)
    ends = np.cumsum(deg)
    idx = np.int32 if 3 * T < 2 ** 31 else np.int64
    a = 0
    while a < len(order):
        b = max(a + 1, int(np.searchsorted(ends, (ends[a - 1] if a else 0) + _MAX_PAIRS, side="right")))
        d = deg[a:b]
        rep = np.repeat(np.arange(a, b), d)
        offs = np.arange(len(rep)) - np.repeat(np.cumsum(d) - d, d)
        partner = order[start[rep] + offs]
        ta = corner_tri[order[rep]]
        tb = corner_tri[partner]
        ok = ((scene.material_index[ta] == scene.material_index[tb])
              & (np.einsum("ij,ij->i", scene.normal[ta], scene.normal[tb]) >= cos_lim))
        w = w_tri[tb] * ok
        local = (rep - a).astype(idx)
        den = np.bincount(local, weights=w, minlength=b - a)
        if cw is None:
            wc, den_c = w, den
        else:
            wc = cw[partner] * ok
            den_c = np.bincount(local, weights=wc, minlength=b - a)
        yield order[a:b], local, (w, wc), partner.astype(idx), tb.astype(idx), (den, den_c)
        a = b


def _smooth(scene, x, tail, angle_deg, per_corner):
    T = scene.n_triangles
    C = x.shape[1]
    out = np.zeros((T * 3, C))
    if T == 0:
        return out.reshape((T, 3) + tail)
    cache = scene.__dict__.setdefault("_smooth_plans", {})
    key = float(angle_deg)
    plan = cache.get(key)
    if plan is None:
        plan = _smooth_plan(scene, angle_deg)
        if 3 * T * 8 <= _CACHED_PAIRS:                 # at most ~8 partners a corner: keep it
            plan = list(plan)
            if sum(len(c[1]) for c in plan) <= _CACHED_PAIRS:
                cache[key] = plan
    for corners, local, ws, partner, tb, dens in plan:
        # Per-corner values (the shade stage's): one weight per face corner where the
        # scene has them (Cycles' vertex value).  Per-patch values: by area -- a tiny
        # patch's noisy solve value (one shot ray on 4e-5 m^2) must not weigh as much as
        # its big neighbours' (Sponza: corners read 780 where the light is about 1).
        w, den = (ws[1], dens[1]) if per_corner else (ws[0], dens[0])
        own = x[corners] if per_corner else x[corners // 3]
        src = partner if per_corner else tb
        safe = np.where(den > 0, den, 1.0)
        vals = np.empty((len(corners), C))
        for c in range(C):
            num = np.bincount(local, weights=w * x[src, c], minlength=len(corners))
            vals[:, c] = np.where(den > 0, num / safe, own[:, c])
        out[corners] = vals
    return out.reshape((T, 3) + tail)


def group_mean(index, values, n, weights=None) -> np.ndarray:
    """(n, C) weighted mean of ``values`` (M, C) per group ``index`` (M,); empty groups 0."""
    values = np.asarray(values, np.float64).reshape(len(index), -1)
    w = np.ones(len(index)) if weights is None else np.asarray(weights, np.float64)
    den = np.bincount(index, weights=w, minlength=n)
    safe = np.where(den > 0, den, 1.0)[:, None]
    return np.where(den[:, None] > 0, bincount_rows(index, w[:, None] * values, n) / safe, 0.0)


def vertex_values(scene, tri_values) -> np.ndarray:
    """(V, C) area-weighted mean of the valid triangles around each vertex."""
    x, tail = _values(scene, tri_values)
    out = group_mean(scene.triangles.ravel(), np.repeat(x, 3, axis=0), len(scene.vertices),
                     np.repeat(scene.area * scene.valid, 3))
    return out.reshape((len(scene.vertices),) + tail)

def corners_to_vertices(scene, corner_vals) -> np.ndarray:
    """(V, C) plain mean of the valid triangle corners of each vertex.  (Blender's POINT
    attribute is the mean over face corners instead, which the writeback takes: a quad
    corner lies in one or two of its triangles.)"""
    xc = np.asarray(corner_vals, np.float64)
    V = len(scene.vertices)
    out = group_mean(scene.triangles.ravel(), xc.reshape(3 * scene.n_triangles, -1), V,
                     np.repeat(scene.valid.astype(np.float64), 3))
    return out.reshape((V,) + xc.shape[2:])

def _nudged_corners(scene, tris):
    """(len(tris), 3, 3) the corners of ``tris``, nudged a hair into their own triangle so
    that a corner on a concave edge (floor meets wall) samples its own face's side: 1e-3
    of the way to the centroid, at most 4 ray epsilons (a 5 km face's corner moved 3 m,
    and a lamp 2 m above it lost 84 % of its light)."""
    tri = scene.tri_vertices[tris]
    to_c = tri.mean(axis=1, keepdims=True) - tri
    d = np.linalg.norm(to_c, axis=2, keepdims=True)
    eps = scene.ray_epsilon(tri.reshape(-1, 3), None, np.repeat(tris, 3)).reshape(-1, 3, 1)
    step = np.minimum(1e-3 * d, 4 * eps)
    return tri + to_c * (step / np.maximum(d, 1e-300))


def _cycles_corners(scene, tris):
    """(len(tris), 3, 3) the corners of ``tris`` where Cycles' vertex bake evaluates them
    (``bake_offset_towards_center``): moved toward their triangle's centroid by 1e-4 of
    the corner's largest coordinate (at least 1e-4, at most the way to the centroid):
    about 1 mm in a 10 m hall, a hundred times :func:`_nudged_corners`.  Cycles' vertex
    value is the mean of its corners' values there, so a corner that a surface separates
    from its vertex there (a roof ornament's tip poking 0.9 mm through a fascia, Sponza:
    Cycles 1.8, the vertex 0) is shaded there (:meth:`ShadingPoints._cut_off_corners`).
    The shared points stay at the small nudge: the mean of these corners lies off a
    curved surface (under a convex one, by 25 um for 3 degrees between faces)."""
    tri = scene.tri_vertices[tris]
    to_c, s = _cycles_nudge(tri)
    out = tri + to_c * s[:, :, None]
    par = _parents(scene, tris)
    if par is not None:
        # An element corner on a corner of its parent face is that corner: Cycles nudges
        # it toward the parent's centroid (the coarse Cornell box's tall block, one quad a
        # side: toward its small element's centroid, a side face's corner on the block's
        # top edge saw the light past the edge; Cycles' point, 0.1 mm down the face,
        # does not).
        ps, pt, b = par
        on = b.max(axis=2) > 1.0 - 1e-9
        e, j = np.nonzero(on)
        out[e, j] = _cycles_corners(ps, pt[e])[np.arange(len(e)), b[e, j].argmax(axis=1)]
    return out


def _cycles_nudge(tri):
    """((n,3,3), (n,3)): each corner's way to its triangle's centroid (``tri`` (n,3,3)) and
    the share s of it that Cycles' ``bake_offset_towards_center`` moves the corner: 1e-4
    of the corner's largest coordinate (at least 1e-4), at most all of it."""
    to_c = tri.mean(axis=1, keepdims=True) - tri
    d = np.linalg.norm(to_c, axis=2, keepdims=True)
    step = np.minimum(d, 1e-4 * np.maximum(np.abs(tri).max(axis=2, keepdims=True), 1.0))
    return to_c, (step / np.maximum(d, 1e-300))[:, :, 0]


def _cycles_corner_weights(scene, tris):
    """(len(tris), 3, 3) the barycentric weights of Cycles' corner points in their own
    triangles (row j: corner j's, (1 - s) at the corner and s / 3 at all three; the
    points of :func:`_cycles_corners` on a scene that is not an element scene)."""
    s = _cycles_nudge(scene.tri_vertices[tris])[1]
    return (1.0 - s)[:, :, None] * np.eye(3)[None] + (s / 3.0)[:, :, None]


def _parents(scene, tris):
    """(parent scene, parent triangles (n,), barycentrics (n,3,3) of the corners of
    ``tris`` in them) when ``scene`` is an element scene (core.elements), else None."""
    ps = getattr(scene, "parent_scene", None)
    if ps is None:
        return None
    tris = np.asarray(tris, np.int64)
    return ps, scene.parent[tris], scene.parent_bary[tris]


#: Shadow rays from Cycles' corner points start off the smooth surface of their face as
#: Cycles' do (direct.terminator_lift); False: from the flat face.
_TERMINATOR = True


def _lift(scene, tris, P):
    """direct.terminator_lift at Cycles' corner points ``P`` of ``tris`` (of their parent
    faces on an element scene), or None."""
    from .direct import terminator_lift

    if not _TERMINATOR:
        return None
    par = _parents(scene, tris)
    if par is not None:                 # the smooth surface of the parent face
        return terminator_lift(par[0], par[1], P)
    return terminator_lift(scene, tris, P)


def _close_reach(X):
    """(M,) the distance within which a glowing face changes the direct light at ``X``
    measurably over Cycles' corner nudge (:func:`_cycles_corners`): _HOT_REACH nudges."""
    return _HOT_REACH * 1e-4 * np.maximum(np.abs(np.asarray(X)).max(axis=1), 1.0)


def _corner_points(scene, tris):
    """(3 len(tris), 3) the nudged corners of ``tris`` (:func:`_nudged_corners`)."""
    return _nudged_corners(scene, tris).reshape(-1, 3)


def shading_normals(scene, tris):
    """(3 len(tris), 3) the normal each corner of ``tris`` is shaded with: the scene's
    corner normal (a smooth face's vertex normal) where it has one that faces its own
    face's side (more than 5 degrees off its plane), else the face normal.  On a welded,
    smooth-shaded box the corners of an edge then share the edge's normal, as in Cycles'
    bake (the top row of a welded block was 30 % off when each corner took its face's)."""
    fn = np.repeat(scene.normal[tris], 3, axis=0)
    cn = getattr(scene, "corner_normal", None)
    if cn is None:
        return fn
    c = np.asarray(cn[tris], np.float64).reshape(-1, 3)
    ln = np.linalg.norm(c, axis=1)
    c = c / np.maximum(ln, 1e-30)[:, None]
    ok = (ln > 1e-6) & (np.einsum("ij,ij->i", c, fn) > 0.09)
    return np.where(ok[:, None], c, fn)


def sharp_lights(sources, limit=8):
    """What :class:`ShadingPoints` probes shadow edges with: per sun, the unit direction
    toward it (the first ``limit``).  Suns only: with the point lamps too, the interior's
    lamp stand under a shaded bulb baked 0.58 of Cycles (not understood; a lamp's shadow
    edges are soft at a millimetre anyway)."""
    from .lights import SunLight

    out = [-np.asarray(s.direction, np.float64) for s in sources
           if isinstance(s, SunLight) and s.emits()]
    return out[:limit]


#: A corner whose face leans more than this off its shading normal is shaded with light
#: from above its face only (Cycles' rule), on a point of its face's plane.
_PLANE_SPLIT_DEG = 10.0
#: Points of one corner each sit at that corner's point in Cycles' bake
#: (ShadingPoints._alone_at_cycles).
_ALONE_AT_CYCLES = True


class ShadingPoints:
    """The points where the shade stage evaluates light: one per vertex position and
    orientation, shared by the corners there (the faces around a vertex of a flat or
    smooth surface), instead of one per triangle corner.  Their values are averaged over
    those corners anyway (:func:`smooth_corner_values`), and a mesh vertex has about six
    triangle corners, so this is most of the shade stage's work saved.

    Corners join a point when they sit at the same position (welded or not: split UV
    seams and separate objects that share a vertex position count once) and their face
    normals fall in one cell of a grid over the unit sphere fine enough (an eighth of the
    smoothing angle) that no two corners the smoothing keeps apart can meet.  The point
    is the mean of its corners' nudged points (:func:`_nudged_corners`: a vertex on a
    concave edge stays on its faces' side) and faces the area-weighted mean of its corners'
    shading normals (:func:`shading_normals`).

    ``corner`` (3F,) the point of each corner of ``tris`` (row-major: triangle, corner);
    ``X``, ``N`` (P,3) positions and unit normals; ``count`` (P,) corners per point; ``tri``
    (P,) a triangle each point lies on (its ray offset); ``edges`` (E,2) points joined by
    a triangle edge.
    """

    def __init__(self, scene, tris, angle_deg=30.0, caster=None, tick=None, sharp=None):
        tris = np.asarray(tris, np.int64)
        # ``tick(part)``: called as each part of the work is done (a million triangles
        # take a few seconds: the progress lines go on meanwhile, and Esc works).
        tick = tick or (lambda part: None)
        pts = _nudged_corners(scene, tris).reshape(-1, 3)
        nrm = shading_normals(scene, tris)
        tick(0.05)
        if len(tris) == 0:
            self.corner = np.zeros(0, np.int64)
            self.count = np.zeros(0, np.int64)
            self.tri = np.zeros(0, np.int64)
            self.edges = np.zeros((0, 2), np.int64)
            self.X, self.N, self.Ng = pts, nrm, None
            self.group = np.zeros(0, np.int64)
            return
        key0 = self._keys(scene, tris, nrm, angle_deg)
        tick(0.05)
        fn = np.repeat(scene.normal[tris], 3, axis=0)
        key = self._by_plane(key0, fn, nrm, angle_deg)
        tick(0.05)
        w = np.repeat(scene.area[tris], 3)
        corner, X = self._group(key, pts)
        tick(0.2)
        if caster is not None:
            flat = ~self._bent_points(corner, fn, nrm)[corner]     # corners of one-plane points
            tick(0.2)
            own = self._blocked_corners(scene, tris, caster, pts, nrm, corner, X, flat)
            tick(0.05)
            qc = _cycles_corners(scene, tris).reshape(-1, 3)
            tick(0.05)
            cut = self._cut_off_corners(scene, tris, caster, qc, fn)
            tick(0.05)
            own = np.union1d(own, cut)
            if len(cut):
                pts = pts.copy()
                pts[cut] = qc[cut]
            if len(own):
                key = self._apart(key, own)
                corner, X = self._group(key, pts)
                tick(0.05)
            self._stay = np.zeros(len(pts), bool)
            self._stay[cut] = True
            pts, X = self._alone_at_cycles(corner, key0, key, pts, qc, X)
        tick(0.2)
        self._finish(scene, tris, corner, X, nrm, fn, w)
        tick(0.2)
        if caster is not None and self._bent.any():
            own = self._buried_corners(scene, tris, caster, pts, fn, corner)
            tick(0.05)
            if len(own):
                key = self._apart(key, own)
                corner, X = self._group(key, pts)
                pts, X = self._alone_at_cycles(corner, key0, key, pts, qc, X)
                self._finish(scene, tris, corner, X, nrm, fn, w)
        # Corners on a sharp shadow's edge take the direct light at their own points in
        # Cycles' bake (``edge``, ``edge_X``, ``edge_N``, ``edge_Ng``: corner indices, those
        # points, their shading and face normals); the rest of their light is the point's.
        self.edge = np.zeros(0, np.int64)
        if caster is not None and sharp:
            self.edge = self._shadow_edge_corners(scene, tris, caster, qc, nrm, corner, sharp, tick)
            self.edge_X, self.edge_N, self.edge_Ng = qc[self.edge], nrm[self.edge], fn[self.edge]
        # The points one vertex and shading normal were split into by their faces' planes
        # share their gather rays (corner_gather's ``groups``); parted corners do not.
        first = self._first
        self.group = np.where(key[first] < 0, -1 - np.arange(len(first)), key0[first])

    @staticmethod
    def _keys(scene, tris, nrm, angle_deg):
        """(3F,) int64 per corner: its welded vertex position and the cell of its normal
        in a grid over the unit sphere (an eighth of the smoothing angle)."""
        vid = scene.triangles[tris].ravel()
        used, vinv = np.unique(vid, return_inverse=True)
        _, pos_id = unique_rows(scene.vertices[used], return_inverse=True)
        pos_id = pos_id.ravel()[vinv.ravel()].astype(np.int64)
        half = np.radians(max(float(angle_deg), 1e-3)) / 16.0
        q = min(1e4, 1.0 / (2.0 * np.sin(half)))
        code = np.rint(nrm * q).astype(np.int64) + int(np.ceil(q)) + 1
        span = 2 * int(np.ceil(q)) + 3
        return pos_id * span ** 3 + (code[:, 0] * span + code[:, 1]) * span + code[:, 2]

    @staticmethod
    def _by_plane(key, fn, nrm, angle_deg):
        """``key`` with the corners whose face leans more than _PLANE_SPLIT_DEG off their
        shading normal (the edge of a welded, smooth-shaded box) keyed by their face's
        plane too: light from below a face counts 0 for its corners (Cycles' rule), so
        the top and the side of such an edge see different light."""
        lean = np.einsum("ij,ij->i", fn, nrm) < np.cos(np.radians(_PLANE_SPLIT_DEG))
        if not lean.any():
            return key
        half = np.radians(max(float(angle_deg), 1e-3)) / 16.0
        q = min(1e4, 1.0 / (2.0 * np.sin(half)))
        code = np.rint(fn[lean] * q).astype(np.int64) + int(np.ceil(q)) + 1
        span = 2 * int(np.ceil(q)) + 3
        plane = (code[:, 0] * span + code[:, 1]) * span + code[:, 2]
        _, kk = unique_rows(np.column_stack([key[lean], plane]), return_inverse=True)
        key = key.copy()
        key[lean] = key.max() + 1 + kk.ravel()
        return key

    @staticmethod
    def _apart(key, own):
        """``key`` with the corners ``own`` given points of their own."""
        key = key.copy()
        key[own] = -1 - own
        return key

    def _alone_at_cycles(self, corner, key0, key, pts, qc, X):
        """(pts, X) with the points of one corner each, and no other point of their
        vertex and shading normal to share rays with (``key0``; ``key`` < 0: parted
        corners, which share none), moved to that corner's point in Cycles' bake (``qc``)
        and marked to stay there: Cycles' vertex value is the mean of its corners' values
        there, and a lone corner's small nudge is no mean of several.  (The points of a
        ray group take their rays from one of them, which must sit where all sit.)
        (Sponza's roof ridges: a corner's point on the vertex, lifted to its leaning
        shading normal's plane, lay 7 um under the other slope's face, which overlaps the
        ridge: the corner got no sun and no sky, the vertex 0.75 of Cycles' bake.)"""
        if not _ALONE_AT_CYCLES:
            return pts, X
        joined = key >= 0
        _, k0 = np.unique(np.where(joined, key0, -1), return_inverse=True)
        k0 = k0.ravel()
        alone = np.flatnonzero((np.bincount(corner)[corner] == 1) & joined
                               & (np.bincount(k0, weights=joined)[k0] == 1) & ~self._stay)
        if len(alone) == 0:
            return pts, X
        pts = pts.copy()
        pts[alone] = qc[alone]
        self._stay[alone] = True
        X = X.copy()
        X[corner[alone]] = qc[alone]
        return pts, X

    @staticmethod
    def _blocked_corners(scene, tris, caster, pts, nrm, corner, X, flat):
        """Corners that geometry standing on the vertex parts from their point (a wall
        whose foot runs along a floor's vertex line): each side sees other light, and a
        gather hit on either side must read its own.  A corner whose short ray to the
        mirror of itself across the point is blocked keeps a point of its own.  Only the
        corners ``flat`` of points in one plane are probed: the mean of the nudged corners
        of a bent point (a box's edge) lies inside the solid, and every probe through it
        would be blocked (the box's corners then shadowed themselves)."""
        eps = scene.ray_epsilon(pts, nrm, np.repeat(tris, 3))
        a = pts + 2 * eps[:, None] * nrm
        d = 2 * (X[corner] - pts)
        L = np.linalg.norm(d, axis=1)
        probe = np.flatnonzero((L > 1e-3 * eps) & flat)
        blocked = np.zeros(len(pts), bool)
        if len(probe):
            blocked[probe] = caster.occluded(
                a[probe].astype(np.float32), (d[probe] / L[probe, None]).astype(np.float32),
                L[probe])
        return np.flatnonzero(blocked)

    def _shadow_edge_corners(self, scene, tris, caster, qc, nrm, corner, sharp, tick=lambda part: None):
        """Corners that see a sharp light (``sharp``: the suns, as
        :func:`sharp_lights` lists them) otherwise than their point does: a shadow edge
        runs between the vertex and the corner's point in Cycles' bake (``qc``), a
        millimetre into its face, where Cycles evaluates the corner (its vertex value is
        the mean of its corners'; Sponza's vertices on leaves' and ledges' shadow edges
        baked twice or half of Cycles').  One shadow ray toward each light's centre from
        every corner's point and from every shared point.  (Only their direct light is
        taken there: giving them points of their own changed the gather's rays and hats
        around them, and 420 more corners of Sponza came out over 0.2 brighter.)  The
        corners' rays start off their faces' smooth surface, as Cycles' (:func:`_lift`)."""
        fn = np.repeat(scene.normal[tris], 3, axis=0)
        ep_c = scene.ray_epsilon(qc, fn, np.repeat(tris, 3))
        oc = qc + 2 * ep_c[:, None] * fn
        ep_p = scene.ray_epsilon(self.X, self.Ng, self.tri)
        op = self.X + ep_p[:, None] * self.Ng
        tick(0.0)
        q = np.flatnonzero(~self._stay)          # (the others are at their points already)
        edge = np.zeros(len(qc), bool)
        from .direct import _terminator_share

        lift = _lift(scene, np.repeat(tris, 3)[q], qc[q])
        tick(0.0)
        for where in sharp:
            o = oc[q]
            if lift is not None:
                # From the smooth surface, as Cycles' shadow rays start (terminator_lift).
                o = o + _terminator_share(nrm[q] @ where, fn[q] @ where)[:, None] * lift
            vc = self._sees(caster, o, nrm[q], where)
            tick(0.0)
            pp = np.unique(corner[q])
            vp = np.zeros(len(self.X), bool)
            vp[pp] = self._sees(caster, op[pp], self.N[pp], where)
            edge[q] |= vc != vp[corner[q]]
            tick(0.0)
        return np.flatnonzero(edge)

    @staticmethod
    def _sees(caster, o, n, where):
        """(M,) bool: from origins ``o`` facing ``n``, the unit direction ``where`` (a sun)
        is above the normal and unblocked."""
        d = np.broadcast_to(np.asarray(where, np.float32), o.shape)
        up = np.flatnonzero(np.einsum("ij,j->i", n, where) > 0)
        out = np.zeros(len(o), bool)
        if len(up):
            out[up] = ~caster.occluded(o[up].astype(np.float32), np.ascontiguousarray(d[up]),
                                       np.full(len(up), 1e30))
        return out

    @staticmethod
    def _cut_off_corners(scene, tris, caster, qc, fn):
        """Corners whose point in Cycles' bake (``qc``, :func:`_cycles_corners`) a
        surface separates from their vertex: a short ray along the face, a hair
        above it, from that point toward the vertex (stopping short of it, where the
        neighbouring faces meet) is blocked.  They keep a point of their own there."""
        vpos = scene.vertices[scene.triangles[tris].ravel()]
        ep = scene.ray_epsilon(qc, fn, np.repeat(tris, 3))
        lift = 2 * ep[:, None] * fn
        d = vpos - qc
        L = np.linalg.norm(d, axis=1)
        probe = np.flatnonzero(L > 8 * ep)
        blocked = np.zeros(len(qc), bool)
        if len(probe):
            blocked[probe] = caster.occluded(
                (qc[probe] + lift[probe]).astype(np.float32),
                (d[probe] / L[probe, None]).astype(np.float32), L[probe] - 4 * ep[probe])
        return np.flatnonzero(blocked)

    def _buried_corners(self, scene, tris, caster, pts, fn, corner):
        """The corners of the bent points (on the vertex of faces of different planes)
        whose rays would start behind another surface (the top edge of a baseboard pressed
        against a wall: its shading normal leans into the wall): they part into their
        corners, each nudged into its own face and shaded with the face's normal.  Found
        by a short ray from each corner's own side of its face to the point's ray origin."""
        q = np.flatnonzero(self._bent[corner])              # corners of bent points
        ep = scene.ray_epsilon(pts[q], fn[q], np.repeat(tris, 3)[q])
        # From the vertex itself, lifted off the corner's face (its nudged point lies
        # under the neighbouring faces' planes at a convex edge: every probe from there
        # crossed one of them, and the box's corners parted and shadowed themselves).
        vpos = scene.vertices[scene.triangles[tris].ravel()[q]]
        a = vpos + 2 * ep[:, None] * fn[q]
        pc = corner[q]
        to = self.X[pc] + ep[:, None] * self.Ng[pc]
        d = to - a
        L = np.linalg.norm(d, axis=1)
        ok = L > 0
        blocked = np.zeros(len(q), bool)
        if ok.any():
            blocked[ok] = caster.occluded(a[ok].astype(np.float32),
                                          (d[ok] / L[ok, None]).astype(np.float32), L[ok])
        buried = np.unique(pc[blocked])
        if len(buried) == 0:
            return np.zeros(0, np.int64)
        return np.flatnonzero(np.isin(corner, buried))

    @staticmethod
    def _bent_points(corner, fn, nrm):
        """(P,) bool: points on a vertex of faces of different planes (a box's edge), or
        whose shading normal leans more than _PLANE_SPLIT_DEG off their face (a smooth,
        coarse face's corner): they sit on the vertex itself, not nudged into a face."""
        P = int(corner.max()) + 1 if len(corner) else 0
        Fm = bincount_rows(corner, fn, P)
        Fm /= np.maximum(np.linalg.norm(Fm, axis=1, keepdims=True), 1e-300)
        bent = np.zeros(P, bool)
        np.logical_or.at(bent, corner, np.einsum("ij,ij->i", fn, Fm[corner]) < 0.999)
        np.logical_or.at(bent, corner, np.einsum("ij,ij->i", fn, nrm)
                         < np.cos(np.radians(_PLANE_SPLIT_DEG)))
        return bent

    def _finish(self, scene, tris, corner, X, nrm, fn, w):
        P = len(X)
        Nn = bincount_rows(corner, w[:, None] * nrm, P)
        ln = np.linalg.norm(Nn, axis=1, keepdims=True)
        # Neighbours: points joined by a triangle edge.
        c3 = corner.reshape(-1, 3)
        e = np.concatenate([c3[:, [0, 1]], c3[:, [1, 2]], c3[:, [2, 0]]])
        e = e[e[:, 0] != e[:, 1]]
        e.sort(axis=1)
        self.edges = unique_rows(e) if len(e) else np.zeros((0, 2), np.int64)
        self.corner = corner
        self.count = np.bincount(corner, minlength=P)     # corners per point
        first = np.zeros(P, np.int64)
        first[corner[::-1]] = np.arange(len(corner))[::-1]
        self.tri = np.repeat(tris, 3)[first]              # a triangle each point lies on
        self._first = first                               # a corner of each point
        # A point whose corners lie on faces of different planes (the edge of a welded,
        # smooth-shaded box: one shading normal for the top and the sides): the mean of
        # their nudged points lies inside the solid; such a point sits on the vertex
        # itself, and its rays start off it along the shading normal.
        Fm = bincount_rows(corner, fn, P)
        Fm /= np.maximum(np.linalg.norm(Fm, axis=1, keepdims=True), 1e-300)
        bent = self._bent_points(corner, fn, nrm)
        stay = getattr(self, "_stay", None)
        if stay is not None and stay.any():
            # Corners cut off from their vertex are shaded where they are.
            bent[corner[stay]] = False
        if bent.any():
            # On the vertex, moved only by the part of its corners' mean nudge that does
            # not lead into the solid (the foot of a box's edge stays a hair above the
            # floor it stands on; a point on the top edge stays on the edge).
            X = X.copy()
            vpos = scene.vertices[scene.triangles[tris].ravel()][first[bent]]
            Nb = np.where(ln[bent] > 0, Nn[bent] / np.maximum(ln[bent], 1e-300), nrm[first[bent]])
            m = X[bent] - vpos
            m -= np.minimum(np.einsum("ij,ij->i", m, Nb), 0.0)[:, None] * Nb
            X[bent] = vpos + m
        self._bent = bent
        # The face normal each point is limited by: a bounce from below it counts 0 and
        # its rays leave along it (Cycles' rule for a smooth surface's diffuse bounce).
        self.Ng = Fm
        self.X = X
        self.N = np.where(ln > 0, Nn / np.maximum(ln, 1e-300), nrm[first])

    @staticmethod
    def _group(key, pts):
        """(corner -> point, point positions: the mean of their corners' points)."""
        _, corner = np.unique(key, return_inverse=True)
        corner = corner.ravel()
        P = int(corner.max()) + 1
        cnt = np.bincount(corner, minlength=P).astype(np.float64)
        X = bincount_rows(corner, pts, P) / cnt[:, None]
        return corner, X

    def __len__(self):
        return len(self.X)

    def near(self, radius):
        """(E,) bool: the edges whose points lie within both points' ``radius`` (P,) of
        each other and face the same way (normals within about 18 degrees)."""
        i, j = self.edges[:, 0], self.edges[:, 1]
        d = np.linalg.norm(self.X[i] - self.X[j], axis=1)
        return (d <= np.minimum(radius[i], radius[j])) & (np.einsum("ij,ij->i", self.N[i], self.N[j]) > 0.95)

    def to_corners(self, values):
        """(F, 3, C) per corner of ``tris`` from (P, C) per point."""
        v = np.asarray(values)
        return v[self.corner].reshape((-1, 3) + v.shape[1:])


def _first_pass_samples(gather_samples):
    """Rays per point of a gather pass before the last.  It only feeds the next pass's
    hits, whose rays average its noise over many points; a quarter of the rays left
    outliers (a vertex 2.6x its median over 8 seeds in a glowing Cornell box), half did
    not."""
    return max(16, int(gather_samples) // 2)


#: The neighbour filter takes a neighbour's value when the two differ by at most this
#: many standard errors, lie within _SHARE_RADIUS times the harmonic mean distance of the
#: surfaces around them (Ward's irradiance-cache radius: indirect light changes over about
#: that distance) and face within about 18 degrees; it is applied _FILTER_PASSES times
#: (each reaches one ring of mesh neighbours further).
_FILTER_SIGMAS = 2.0
_FILTER_PASSES = 2
_SHARE_RADIUS = 0.1
#: A shading point stands for this many corners at most when its sample counts are set
#: (one per corner, as when every corner took its own samples and they were averaged).
_CORNERS_MAX = 4
#: The adaptive gather's levels: a point takes n0 * 2**k rays, k <= _MAX_LEVEL.
_MAX_LEVEL = 4


def _points_kw(kw, q):
    """:func:`corner_gather`'s options ``kw`` for the points ``q`` only (their per-point
    arrays: triangles, face normals, the bright faces' MIS factors)."""
    kq = dict(kw, **{k: None if kw.get(k) is None else kw[k][q] for k in ("tris", "geometric", "groups")})
    if kw.get("bright") is not None:
        kq["bright"] = (kw["bright"][0], kw["bright"][1][q]) + tuple(kw["bright"][2:])
    return kq


def _group_max(group, values):
    """(P,) each point's ``values`` raised to the largest in its ray group (``group`` (P,)
    or None): the points that share rays take them in one call."""
    if group is None or len(values) == 0:
        return values
    g = np.unique(group, return_inverse=True)[1].ravel()
    top = np.full(g.max() + 1, np.iinfo(np.int64).min if values.dtype.kind == "i" else -np.inf,
                  values.dtype)
    np.maximum.at(top, g, values)
    return top[g]


def _group_rays(group, rays):
    """The rays the points cast, ``rays`` (P,) each, when those of one ray group (``group``
    (P,) or None) cast one set (the progress meter's estimate)."""
    if group is None or len(rays) == 0:
        return int(np.sum(rays))
    _, first = np.unique(group, return_index=True)
    return int(np.sum(np.asarray(rays)[first]))


def filtered_gather(scene, caster, sp, refl, gather_samples, seed, meter=None, written=None,
                    pilot=None, escapes=None, **kw):
    """(P,3) the final gather's irradiance at the shading points ``sp``.

    The noise of a point's value is that of all the rays that went into it, its own and
    those of the neighbours it is averaged with; so a point of a dense mesh, with many
    neighbours nearer than the light changes, needs few rays of its own, and one of a
    coarse mesh takes them all.  Each point aims at ``gather_samples`` rays per corner it
    stands for (at most _CORNERS_MAX):

    1. every point casts n0 = gather_samples / 4 rays; they tell its noise, and the
       harmonic mean distance R of the surfaces around it;
    2. its neighbours within _SHARE_RADIUS * R (and facing its way) will share their
       rays with it: a point takes the rest of its aim, divided by how many points share,
       in levels of n0 * 2**k (one gather call each);
    3. :func:`neighbour_filter` averages each point with the neighbours that agree with it
       to within their noise, twice (two rings).  A real change -- the contact shadow at
       an object's foot, the edge of a lit area -- differs by more than the noise and is
       kept; so is everything on a mesh coarser than the light's changes.
    4. the points far noisier than the rest take a new estimate (:func:`_noisiest_again`;
       only those ``written`` (P,) bool, when given: the others' values are not kept).
    ``pilot`` (sigma, limit), each (P,): the per-ray standard deviation of the luminance
    each point's rays read, measured by an earlier, independent pass, and the standard
    error it may have after the filter (see _GATHER_TARGET); with it, a point takes no
    more of its aim than brings its error under that: the dark galleries of a sunlit
    level need few rays.  (Decided on another pass's rays, the counts do not bias this
    one.)
    ``escapes`` (dict): receives "fraction" (P,), the share of each point's rays that
    left the scene (samples of the sky, see :meth:`_Shade._sky_from_gather`), and "rays"
    (P,), how many it cast (the noise rule's new estimates not counted).
    ``kw``: :func:`corner_gather`'s options (valid corners, back sides, ...).
    """
    from .direct import corner_gather

    P = len(sp)
    G = max(int(gather_samples), 1)
    n0 = max(16, G // 4) if G >= 64 else G
    r0 = meter.rays if meter is not None else 0
    _, E, m2, inv_t, esc = corner_gather(scene, caster, sp.X, sp.N, refl, None, samples=n0, seed=seed,
                                         moments=True, meter=meter, escapes=True, **kw)
    R = 1.0 / np.maximum(inv_t, 1e-30)
    aim = G * np.minimum(sp.count, _CORNERS_MAX)
    near = sp.near(R * _SHARE_RADIUS)                         # (edges) within reach
    deg = np.bincount(sp.edges[near].ravel(), minlength=P)
    share = 1 + 3 * deg                                       # two rings of a mesh
    want = np.maximum(aim / share, n0)
    if pilot is not None:
        sigma, limit = pilot
        with np.errstate(divide="ignore", invalid="ignore"):
            need = np.where(limit > 0, (sigma / np.maximum(limit, 1e-300)) ** 2 / share, want)
        want = np.clip(np.nan_to_num(need, nan=n0, posinf=np.inf), n0, want)
    level = np.clip(np.ceil(np.log2(want / n0) - 1e-9), 0, _MAX_LEVEL).astype(np.int64)
    level = _group_max(kw.get("groups"), level)
    if meter is not None:
        # The pass's rays: as many per ray group as its points' level, the first round's
        # included, times the rays per gather ray the first round took (near hits cast
        # two or three more): the estimate of the time left holds to the end.
        first = _group_rays(kw.get("groups"), np.full(P, n0))
        per_ray = max((meter.rays - r0) / max(first, 1), 1.0)
        meter.expect(int(per_ray * _group_rays(kw.get("groups"), n0 * 2 ** level)))
    n = np.full(P, n0, np.int64)
    acc = E * n0
    acc2 = m2 * n0
    acc_esc = esc * n0
    for k in range(1, _MAX_LEVEL + 1):
        q = np.flatnonzero(level == k)
        if len(q) == 0:
            continue
        extra = n0 * (2 ** k - 1)
        _, Ek, m2k, _, esck = corner_gather(scene, caster, sp.X[q], sp.N[q], refl, None, samples=extra,
                                            seed=seed + seeds.GATHER_LEVEL * k, moments=True, meter=meter,
                                            escapes=True, **_points_kw(kw, q))
        acc[q] += Ek * extra
        acc2[q] += m2k * extra
        acc_esc[q] += esck * extra
        n[q] += extra
    if escapes is not None:
        escapes.update(fraction=acc_esc / n, rays=n.copy())
    E = acc / n[:, None]
    se = np.sqrt(np.maximum(acc2 / n - luminance(E) ** 2, 0.0) / n)   # of each point's value
    E, se = _noisiest_again(scene, caster, sp, refl, E, se, n, share, seed, meter, kw, written,
                            min_rays=_NOISE_MIN_RAYS * G / 256.0)
    for _ in range(_FILTER_PASSES):
        E = neighbour_filter(sp, E, se, near)
    return E


#: The sky's light from its light samples and the gather passes' rays together
#: (:meth:`_Shade._sky_from_gather`).
_SKY_FROM_GATHER = True

#: The last gather pass's error target (filtered_gather's ``pilot``): a point's standard
#: error after the filter at most this times the mean light of the vertex colors (shown
#: reflectance x irradiance, over the points), divided by its own shown reflectance -- the
#: error of its color, against the colors' mean, which is what per-vertex RMSE measures.
_GATHER_TARGET = 0.005
#: The same for the passes before the last (:meth:`_Shade._first_pass`), against the
#: solve's indirect light at each point.
_FIRST_PASS_TARGET = 0.02

#: The noise rule (:func:`_noisiest_again`): a point whose expected standard error after
#: the filter is over _NOISE_TARGET times the points' mean light takes a new estimate
#: with up to _NOISE_MAX_GAIN times its rays, within _NOISE_BUDGET times the pass's rays
#: -- on an element scene, or _NOISE_MIN_RAYS (at 256 gather samples; in proportion to
#: them) if that is more: its few written points may all take it.  (On the 244k-triangle
#: atrium a quarter of the pass made the bake 10 s longer.)
_NOISE_TARGET, _NOISE_MAX_GAIN, _NOISE_BUDGET, _NOISE_MIN_RAYS = 0.02, 16, 0.1, 1_000_000


def _noisiest_again(scene, caster, sp, refl, E, se, n, share, seed, meter, kw, written=None,
                    min_rays=_NOISE_MIN_RAYS):
    """(E, se) with a new estimate at the points whose gather is far noisier than the
    rest: a coarse mesh's vertex in a room's corner, whose rays land beside it on the
    neighbouring walls and take one more bounce there (NearHits), with no neighbours to
    share its noise (on the one-quad-a-wall Cornell box such vertices carried most of the
    error).  Expected error after the filter: se / sqrt(share); the points with no
    neighbour to share with (share 1) and over _NOISE_TARGET times the points' mean
    luminance, the worst first and within the budget (see
    _NOISE_BUDGET), take (se / target)^2 times their rays (at most _NOISE_MAX_GAIN
    times, in powers of 2).  The new estimate replaces the first, so the choice, made on
    the first's own noise, does not bias the result."""
    from .direct import corner_gather

    lum = luminance(E)
    lit = lum > 0
    if not lit.any():
        return E, se
    target = _NOISE_TARGET * float(lum[lit].mean())
    eff = se / np.sqrt(np.maximum(share, 1))
    # Only points with no neighbour to share their noise with: the others' noise the
    # filter averages.
    cand = np.flatnonzero((eff > target) & (share <= 1) & (True if written is None else written))
    if len(cand) == 0 or target <= 0:
        return E, se
    gain = np.clip(2.0 ** np.ceil(np.log2((eff[cand] / target) ** 2)), 2, _NOISE_MAX_GAIN)
    cost = gain * n[cand]
    order = np.argsort(-eff[cand])
    # The floor of the budget is for element scenes (a mesh so coarse that it was split
    # into elements): there the few written points are all that counts.
    budget = _NOISE_BUDGET * float(n.sum())
    if written is not None:
        budget = max(budget, min_rays)
    keep = order[np.cumsum(cost[order]) <= budget]
    if len(keep) == 0:
        return E, se
    cand, gain = cand[keep], gain[keep]
    if meter is not None:                     # the pass's rays, with these
        meter.expect_more(int((gain * n[cand]).sum()))
    E, se = E.copy(), se.copy()
    for g in np.unique(gain):
        for nq in np.unique(n[cand[gain == g]]):
            q = cand[(gain == g) & (n[cand] == nq)]
            rays = int(g * nq)
            _, Eq, m2q, _ = corner_gather(scene, caster, sp.X[q], sp.N[q], refl, None, samples=rays,
                                          seed=seed + seeds.GATHER_NOISY + rays, moments=True,
                                          meter=meter, **_points_kw(kw, q))
            E[q] = Eq
            se[q] = np.sqrt(np.maximum(m2q - luminance(Eq) ** 2, 0.0) / rays)
    return E, se


def neighbour_filter(sp, E, se, near=None):
    """(P,3) ``E`` averaged, with equal weights, with the mesh neighbours (points joined by
    a triangle edge; ``near``: those of ``sp.edges`` that may share) that agree with it:
    |E_i - E_j| <= _FILTER_SIGMAS * sqrt(se_i^2 + se_j^2) in luminance, ``se`` the
    standard error of each point's estimate.  (Inverse-variance weights were biased: a
    brighter point's estimate is noisier, and the mean came out 0.2 % dark per pass.)"""
    edges = sp.edges if near is None else sp.edges[near]
    if len(edges) == 0:
        return E
    i, j = edges[:, 0], edges[:, 1]
    lum = luminance(E)
    ok = np.abs(lum[i] - lum[j]) <= _FILTER_SIGMAS * np.sqrt(se[i] ** 2 + se[j] ** 2)
    a = np.concatenate([i[ok], j[ok]])
    b = np.concatenate([j[ok], i[ok]])
    P = len(E)
    den = 1.0 + np.bincount(a, minlength=P)
    return (E + bincount_rows(a, E[b], P)) / den[:, None]


def _hit_light_faces(E_corner, E_patch):
    """(T,) faces whose corner-interpolated direct light misses their light: the mean of
    the corner values and the patch-level average differ by a factor of 2 or more (a big
    face next to a lamp, whose hot spot no corner sees).  A 10 % rule flagged 24 % of the
    refined courtyard's faces (sun shadows crossing them) and made its bake 45 % slower;
    this one flags 5 %."""
    c = np.asarray(E_corner).sum(axis=2).mean(axis=1)
    p = np.asarray(E_patch).sum(axis=1)
    big = np.maximum(c, p)
    return np.abs(c - p) > 0.5 * big + 1e-12 * max(float(big.max(initial=0.0)), 1e-300)


def _cut_faces(scene, caster, tris):
    """(len(tris),) bool: faces that other geometry stands on or passes through, so that
    a corner lies on the far side of it -- a floor triangle running under a wall that has
    no vertex on the wall's line.  Its interpolated corner values blend the far corner
    (behind the wall, in its shadow) into the floor in front of the wall: the wall's foot,
    which sees that floor, came out 15 % too dark.  Found by 3 rays per face, along its
    edges just above its surface."""
    if len(tris) == 0:
        return np.zeros(0, bool)
    eps = np.repeat(scene.tri_epsilon[tris], 3)                      # per corner
    lift = 2 * eps.reshape(-1, 3, 1) * scene.normal[tris][:, None, :]
    a = _nudged_corners(scene, tris) + lift                          # the corner points
    b = np.roll(a, -1, axis=1)
    d = (b - a).reshape(-1, 3)
    L = np.linalg.norm(d, axis=1)
    ok = L > 4 * eps
    blocked = np.zeros(len(d), bool)
    if ok.any():
        blocked[ok] = caster.occluded(a.reshape(-1, 3)[ok].astype(np.float32),
                                      (d[ok] / L[ok, None]).astype(np.float32),
                                      L[ok] - 2 * eps[ok])
    return blocked.reshape(-1, 3).any(axis=1)


def _contact_corners(scene, tris, max_pairs=5_000_000):
    """Corners pressed against another surface that faces them in the same plane -- the
    bottom of a box standing on the ground, and the ground under it: ((len(tris), 3) bool,
    (len(tris), 3, 3) the emitted radiance of the surface each one touches).  Nothing but
    that surface's own glow reaches them (Cycles bakes a box's bottom black), but their
    corner points, lifted off the surface, lay under the ground and saw the sky.

    Found by matching planes (opposite normals, the same offset), then, within a plane,
    by a grid of cells about a face's size: each corner is tested against the faces whose
    bounds cover its cell (not against every face of a large ground).  A search that
    would test more than ``max_pairs`` is not made."""
    F = len(tris)
    out = np.zeros((F, 3), bool)
    glow = np.zeros((F, 3, 3))
    valid = np.flatnonzero(scene.valid)
    if F == 0 or len(valid) == 0:
        return out, glow
    search = _ContactSearch(scene, tris, valid)
    if len(search.G) == 0:
        return out, glow
    pts = _nudged_corners(scene, tris).reshape(-1, 3)           # (3F, 3)
    pairs = search.candidates(pts, max_pairs)
    if pairs is None:
        return out, glow
    pi, gi = pairs
    g = search.G[gi]
    tol_pair = 8 * np.minimum(scene.tri_epsilon[tris[pi // 3]], scene.tri_epsilon[g])
    ok = np.abs(search.d[tris[pi // 3]] + search.d[g]) <= tol_pair   # the same plane, to within tol
    pi, g = pi[ok], g[ok]
    inside = _in_triangles(scene.tri_vertices[g], pts[pi])
    flat = out.reshape(-1)
    flat[pi[inside]] = True
    np.maximum.at(glow.reshape(-1, 3), pi[inside], scene.emission[g[inside]])
    return out, glow


def _in_triangles(tv, p):
    """(M,) bool: the points ``p`` (M,3) lie in the triangles ``tv`` (M,3,3) (barycentric
    coordinates, in their plane)."""
    e1, e2 = tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0]
    w = p - tv[:, 0]
    d11, d12, d22 = (np.einsum("ij,ij->i", e1, e1), np.einsum("ij,ij->i", e1, e2),
                     np.einsum("ij,ij->i", e2, e2))
    w1, w2 = np.einsum("ij,ij->i", w, e1), np.einsum("ij,ij->i", w, e2)
    det = np.maximum(d11 * d22 - d12 * d12, 1e-300)
    u = (d22 * w1 - d12 * w2) / det
    v = (d11 * w2 - d12 * w1) / det
    return (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)


#: 2-D coordinates in a plane: drop the axis its normal is closest to (these two remain).
_PLANE_AXES = np.array([[1, 2], [0, 2], [0, 1]])
_CELL_OFF, _CELL_LIM = 1 << 19, (1 << 20) - 1


class _ContactSearch:
    """For :func:`_contact_corners`: the faces ``G`` (into the scene) that lie in a plane a
    facing partner of a query face of ``tris`` would lie in, and a grid over each plane of
    cells about a face's size with the faces whose bounds cover each cell."""

    def __init__(self, scene, tris, valid):
        self.scene, self.tris = scene, tris
        self.tol = 8 * scene.ray_epsilon()   # the largest: the planes' bins; each pair its own
        self.n = scene.normal
        self.d = np.einsum("ij,ij->i", self.n, scene.tri_vertices[:, 0])
        # The planes a facing partner of a query face would lie in (the offset bins either
        # side too: an offset near a bin's edge), and the faces in those planes.
        self.kf = [self._key(tris, -1.0, sh) for sh in (-1, 0, 1)]
        kg = self._key(valid, 1.0)
        keep = np.isin(kg, np.concatenate(self.kf))
        self.G, kg = valid[keep], kg[keep]
        if len(self.G):
            self.planes, self.gid = np.unique(kg, return_inverse=True)

    def _key(self, idx, sign, shift=0):
        """One int64 per plane: the normal to 1e-3 (11 bits a component) and the offset in
        bins of ``tol`` (18 bits)."""
        q = np.clip(np.round(sign * self.n[idx] * 1e3).astype(np.int64) + 1024, 0, 2047)
        o = np.clip(np.floor(sign * self.d[idx] / self.tol).astype(np.int64) + shift + (1 << 17),
                    0, (1 << 18) - 1)
        return (q[:, 0] << 40) | (q[:, 1] << 29) | (q[:, 2] << 18) | o

    @staticmethod
    def _cell_key(g_id, cx, cy):
        return ((g_id << 40) | (np.clip(cx + _CELL_OFF, 0, _CELL_LIM) << 20)
                | np.clip(cy + _CELL_OFF, 0, _CELL_LIM))

    def _grid(self, max_pairs):
        """The cell size h and, sorted by cell key, (keys, faces into G) of the faces of
        at most 64 cells; (faces of more, sorted by plane, their planes).  None if the
        small faces alone cover more than ``max_pairs`` cells."""
        G, n, gid = self.G, self.n, self.gid
        tvG = self.scene.tri_vertices[G]
        g2 = np.take_along_axis(tvG, _PLANE_AXES[np.argmax(np.abs(n[G]), axis=1)][:, None, :], axis=2)
        lo, hi = g2.min(axis=1), g2.max(axis=1)                     # (g, 2) bounds
        h = max(float(np.median((hi - lo).max(axis=1))), self.tol)
        c0 = np.floor(lo / h).astype(np.int64)
        c1 = np.floor(hi / h).astype(np.int64)
        span = c1 - c0 + 1
        cells = span[:, 0] * span[:, 1]
        small = np.flatnonzero(cells <= 64)                         # faces of about the cell size
        if int(cells[small].sum()) > max_pairs:
            return None
        rep = np.repeat(small, cells[small])
        k = np.arange(len(rep)) - np.repeat(np.cumsum(cells[small]) - cells[small], cells[small])
        ck = self._cell_key(gid[rep], c0[rep, 0] + k // span[rep, 1], c0[rep, 1] + k % span[rep, 1])
        order = np.argsort(ck, kind="stable")
        # Faces larger than 64 cells: against every corner in their plane.
        big = np.flatnonzero(cells > 64)
        big = big[np.argsort(gid[big], kind="stable")]
        return h, (ck[order], rep[order]), (big, gid[big])

    def candidates(self, pts, max_pairs):
        """(corner, face into G) pairs to test, the corners' points ``pts`` (3F,3); None if
        there would be more than ``max_pairs``."""
        grid = self._grid(max_pairs)
        if grid is None:
            return None
        h, (ck, cg), (big, big_gid) = grid
        # The query corners, in their partner plane's coordinates.
        axes = np.repeat(_PLANE_AXES[np.argmax(np.abs(self.n[self.tris]), axis=1)], 3, axis=0)
        pc = np.floor(np.take_along_axis(pts, axes, axis=1) / h).astype(np.int64)
        pi_l, gi_l = [], []
        total = 0
        for kfs in self.kf:
            at = np.searchsorted(self.planes, kfs)
            hit = at < len(self.planes)
            hit[hit] = self.planes[at[hit]] == kfs[hit]
            q = np.flatnonzero(np.repeat(hit, 3))                   # corners with a partner plane
            if len(q) == 0:
                continue
            qg = np.repeat(at, 3)[q]
            for p_, g_ in (_join(q, ck, cg, self._cell_key(qg, pc[q, 0], pc[q, 1])),
                           _join(q, big_gid, big, qg)):
                total += len(p_)
                if total > max_pairs:
                    return None
                pi_l.append(p_)
                gi_l.append(g_)
        if not pi_l:
            return None
        return np.concatenate(pi_l), np.concatenate(gi_l)


def _join(q, sorted_keys, values, query_keys):
    """Pairs (corner, value) of the corners ``q`` with every entry of ``values`` whose key
    (``sorted_keys``, ascending) equals the corner's."""
    a0 = np.searchsorted(sorted_keys, query_keys, "left")
    cnt = np.searchsorted(sorted_keys, query_keys, "right") - a0
    start = np.repeat(a0 - (np.cumsum(cnt) - cnt), cnt)
    return np.repeat(q, cnt), values[start + np.arange(int(cnt.sum()))]


def _back_corner_radiance(scene, sol, caster, samples, seed, angle_deg, meter=None, cap=None):
    """Two-sided scenes: what a gather ray that hits a back reads, for the triangles with
    a back patch (0 elsewhere): (reflected radiance (T,3,3), its indirect part (T,3,3),
    faces whose corners miss their light (T,) bool).  Direct light is evaluated at the
    corners, as for the fronts; the indirect is the back's patch value.  The back's own
    emission is found by the rays as light."""
    from .direct import direct_irradiance, light_sources
    from .lights import EmitterLight

    T = scene.n_triangles
    out = np.zeros((T, 3, 3))
    ind_out = np.zeros((T, 3, 3))
    flags = np.zeros(T, bool)
    backs = np.asarray(sol.backs, np.int64)
    if len(backs) == 0:
        return out, ind_out, flags
    sources = [s for s in light_sources(scene, emitters=True) if not isinstance(s, EmitterLight)]
    emitters = EmitterLight(scene)                  # light sampling alone (no MIS pair)
    if emitters.emits():
        sources.append(emitters)
    pts = _corner_points(scene, backs)
    nrm = -np.repeat(scene.normal[backs], 3, axis=0)
    e = np.zeros((len(pts), 3))
    if sources:
        e = direct_irradiance(scene, caster, pts, nrm, sources, samples=samples,
                              seed=seed + seeds.SHADE_BACK_DIRECT, tris=np.repeat(backs, 3), meter=meter)
    e = e.reshape(-1, 3, 3)
    bi = sol.back_irradiance_indirect[backs]
    if cap is not None:
        bi = np.minimum(bi, cap)                    # (see indirect_cap)
    ind = bi[:, None, :] + np.asarray(sol.ambient, np.float64).reshape(1, 1, -1)
    rho_pi = scene.reflectance[backs][:, None, :] / np.pi
    out[backs] = rho_pi * (e + ind)
    ind_out[backs] = rho_pi * ind                   # all but the direct light
    if sol.back_irradiance_direct is not None:
        flags[backs] = _hit_light_faces(e, sol.back_irradiance_direct[backs])
    return out, ind_out, flags


def corner_radiance(scene, sol, angle_deg: float = 30.0, samples: int = 64, seed: int = 0,
                    caster=None, final_gather: int = 0, gather_samples: int = 256,
                    mis_rays=None, progress=None, stats=None, direct_out=None,
                    written=None) -> np.ndarray:
    """(T, 3, 3) exitant radiance at every corner: the colors to bake.

    Direct light is evaluated at the corner points themselves -- exact where the eye is
    most sensitive: lights and sky with ``samples`` shadow-ray samples each; emissive
    patches by multiple importance sampling (power heuristic) of ``samples`` light samples
    and ``mis_rays`` (default ``gather_samples``, at least ``samples``) cosine-weighted
    rays, so that a large emitter right beside the corner (a room's corner in a glowing
    box) is as well resolved as a small lamp.  Indirect light: the patch solution's reflected
    irradiance reconstructed at the corners (nodal averaging, or from the elements of a
    substructured solve) plus the solution's ambient term (the power left unshot, so a
    loose tolerance does not darken); with ``final_gather`` = k >= 1 (True = 1) then k
    final-gather passes: ``gather_samples`` cosine rays per corner read the reflected
    radiance at their hit points, interpolated from the current corner estimate (each
    corner's own value; patches that do not receive keep their patch values; corners
    buried inside a closed object are skipped) -- two passes remove most of the bias that
    patch averages leave at concave edges.  ``mis_rays``: see above.  The result is
    smoothed over the compatible corners of each vertex.
    L = Le + rho_d / pi * (E_direct + E_indirect) with rho_d the scene's
    display_reflectance (per triangle or per corner); degenerate triangles get 0.

    Light is evaluated at :class:`ShadingPoints` (one per vertex position and
    orientation), not at every corner, and the last gather pass filters its noise over
    agreeing neighbours (:func:`filtered_gather`).
    ``progress(StageProgress)``: called every quarter second or so; a falsy return other
    than None raises progress.Cancelled.  ``stats`` (dict): receives "phases" (a list of
    {name, seconds, rays}), "points" and "rays".  ``direct_out`` (dict): receives
    "radiance", the (T,3,3) part of the result that is emission and direct light alone
    (the rest is indirect light), for checks against a renderer's direct-only bake.
    ``written`` (T,3) bool: the corners whose values are kept (an element scene's corners
    on its parents' corners); the gather spends its extra rays on them.  Default: all.
    """
    from .raycast import RayCaster

    T = scene.n_triangles
    if T == 0:
        return np.zeros((T, 3, 3))
    if sol.elements is not None:
        return _element_radiance(scene, sol, angle_deg, samples, seed, caster, final_gather,
                                 gather_samples, mis_rays, progress, stats, direct_out)
    tri_ok = np.flatnonzero(scene.valid & scene.receives)
    lights = _ShadeLights(scene, samples, mis_rays or gather_samples)
    E_dir = np.zeros((T, 3, 3))
    E_ind = None
    if len(tri_ok) and (lights.sources or final_gather):
        own = caster is None
        caster = caster or RayCaster(scene)
        try:
            shade = _Shade(scene, sol, caster, tri_ok, lights, angle_deg, samples, seed,
                           int(final_gather), gather_samples, progress, written)
            E_dir, E_ind = shade.run(progress, stats)
        finally:
            if own:
                caster.close()
    if E_ind is None:                       # nothing shaded: the solve's, unbounded
        E_ind = _indirect_at_corners(scene, sol, angle_deg)
    rho_d = scene.display_reflectance
    rho_d = rho_d if rho_d.ndim == 3 else rho_d[:, None, :]          # per corner or triangle
    L = scene.emission[:, None, :] + rho_d / np.pi * (E_dir + E_ind)
    if len(tri_ok):
        _press_contact_corners(scene, tri_ok, rho_d, L)
    L[~scene.valid] = 0.0
    if direct_out is not None:
        Ld = scene.emission[:, None, :] + rho_d / np.pi * E_dir
        Ld[~scene.valid] = 0.0
        direct_out["radiance"] = Ld
    return L


def _element_radiance(scene, sol, angle_deg, samples, seed, caster, final_gather, gather_samples,
                      mis_rays, progress, stats, direct_out=None):
    """corner_radiance of a substructured solve: the light is evaluated on the element
    scene (its corners are shading points too, so the final gather's rays read the light
    across a big face where they land, not its four corners' blend), and each of the
    scene's corners takes the value of the element corner that sits on it.  ``caster``:
    one for the element scene (another scene's is not used)."""
    emap, el = sol.elements
    if caster is not None and caster.scene is not emap.scene:
        caster = None
    el_direct = {} if direct_out is not None else None
    L = corner_radiance(emap.scene, el, angle_deg, samples, seed, caster, final_gather,
                        gather_samples, mis_rays, progress, stats, el_direct,
                        written=emap.written_corners())
    out = emap.parent_corners(L)
    out[~scene.valid] = 0.0
    if direct_out is not None:
        direct_out["radiance"] = emap.parent_corners(el_direct["radiance"])
        direct_out["radiance"][~scene.valid] = 0.0
    sol.coarse_faces = _coarse_parents(scene, emap, el, L, out)
    return out


def _coarse_parents(scene, emap, el, L, out):
    """The scene's faces whose vertex colors cannot hold the light on them: parents of the
    element faces found too coarse, and split faces whose corners' blend ``out`` misses
    their elements' mean light by a factor of 2 (a lamp's hot spot in the middle of a big
    floor: the elements see it, the floor's four corners do not)."""
    T = scene.n_triangles
    w = emap.scene.area * emap.scene.valid
    own = group_mean(emap.parent, np.asarray(L, np.float64).mean(axis=1), T, w)
    miss = _hit_light_faces(out, own) & scene.valid & ~(scene.emission.sum(axis=1) > 0)
    lit = np.maximum(out.sum(axis=2).mean(axis=1), own.sum(axis=1))
    pos = lit[scene.valid & (lit > 0)]
    level = float(np.median(pos)) if len(pos) else 0.0
    miss &= lit > 0.5 * level
    found = [np.flatnonzero(miss)]
    if el.coarse_faces is not None:
        found.append(np.asarray(emap.parent[el.coarse_faces]))
    return np.unique(np.concatenate(found))


class _ShadeLights:
    """The shade stage's sources: ``sources`` the lights and the sky, and the emissive
    faces (``emitters``, None if nothing glows) sampled as the light half of a MIS pair
    with ``mis_rays`` cosine rays; ``nee_sources`` the same sampled alone (for next-event
    estimation at gather hits)."""

    def __init__(self, scene, samples, mis_rays):
        from .direct import light_sources
        from .lights import EmitterLight

        self.sources = [s for s in light_sources(scene, emitters=True)
                        if not isinstance(s, EmitterLight)]
        emitters = EmitterLight(scene)
        self.emitters = emitters if emitters.emits() else None
        self.mis_rays = max(int(samples), int(mis_rays))
        if self.emitters is not None:
            self.emitters.mis = True
            self.emitters.mis_ratio = self.mis_rays / max(int(samples), 1)
            self.sources.append(self.emitters)
        self.nee_sources = [s for s in self.sources if not isinstance(s, EmitterLight)]
        if self.emitters is not None:
            self.nee_sources.append(EmitterLight(scene))     # light sampling alone


def _indirect_at_corners(scene, sol, angle_deg, cap=None):
    """(T,3,3) the solve's indirect irradiance at the corners, plus its ambient term."""
    ind = corner_values(scene, _patch_indirect(scene, sol, cap), angle_deg)
    # The power the solve left unshot arrives, in the end, as (roughly uniform) reflected
    # light: Cohen's ambient term, so that a loose tolerance does not darken the colors.
    return ind + _ambient(scene, sol, cap).reshape(1, 1, -1)


def _ambient(scene, sol, cap=None):
    """(3,) the solve's ambient term, plus, with ``cap``, the power the cap takes off
    the patches spread over all of them (the cap moves light, it does not remove it:
    on Sponza 25 patches held a fifth of the solve's indirect power)."""
    amb = np.asarray(sol.ambient, np.float64).reshape(-1)
    E = sol.irradiance_indirect
    if cap is None or E is None or not scene.valid.any():
        return amb
    A = scene.area * scene.valid
    lost = ((E - np.minimum(E, cap)) * A[:, None]).sum(axis=0)
    return amb + lost / A.sum()


def _patch_indirect(scene, sol, cap=None):
    """(T,3) the solve's indirect irradiance per patch (0 if it has none), at most
    ``cap`` (see :func:`indirect_cap`)."""
    if sol.irradiance_indirect is not None:
        return sol.irradiance_indirect if cap is None else np.minimum(sol.irradiance_indirect, cap)
    return np.zeros((scene.n_triangles, 3))


def indirect_cap(scene, E_dir_max):
    """(3,) an upper bound of the indirect irradiance anywhere: light reflected any
    number of times off surfaces of albedo at most rho, from direct irradiance at most
    E: rho / (1 - rho) E (the furnace's equality), twice that for the direct light's
    peaks between the points.  The solve's estimate on a tiny patch is a few shot rays
    over its area: on Sponza, patches of 4e-5 m^2 read 3000 W/m^2 where the light is
    about 5; the gather's hits, the bright faces and the near hits read them.  The power
    above the cap is spread over the patches as ambient light (:func:`_ambient`)."""
    ok = scene.valid
    rho = float(np.max(scene.reflectance[ok], initial=0.0)) if ok.any() else 0.0
    rho = min(rho, 0.95)
    return 2.0 * rho / (1.0 - rho) * np.maximum(np.asarray(E_dir_max, np.float64), 0.0)


#: Light samples per source at each face's centre (:meth:`_Shade.face_centres`).
_CENTRE_SAMPLES = 16
#: The back sides' corners (what a gather hit on a back reads, never baked) take this
#: share of the direct-light samples, at least _BACK_MIN_SAMPLES: each hit reads a blend
#: of three corners and each point averages many hits, as it does the solve's patch
#: values.  With all of them they were the 1M-triangle atrium's third-costliest step
#: (182M rays, 24 s: three corners of each of its 600k backs, unmerged).
_BACK_SAMPLE_SHARE, _BACK_MIN_SAMPLES = 0.25, 8
#: Points whose direct light is over this many times the mean of all points' take a new
#: estimate with _BRIGHT_EXTRA times the samples (:meth:`_Shade._brightest_again`).
_BRIGHT_POINT, _BRIGHT_EXTRA, _BRIGHT_SHARE = 16.0, 4, 0.01
#: The mean of the bubble 27 u v w over its triangle (27 * 2 / 5!).
_BUBBLE_MEAN = 27.0 / 60.0

#: Gather hits nearer than this times the longest edge of the face they land on take a
#: local estimate (direct light there + one more bounce: direct.NearHits).
_NEAR_FACTOR = 1.0
#: The brightest points' corners, and those of the points whose cosine rays meet a
#: glowing face within _HOT_REACH times Cycles' corner nudge (1e-4 of the largest
#: coordinate, at least 1e-4), take their direct light at Cycles' corner points
#: (:meth:`_Shade._hot_corners`).
_HOT_REACH = 50.0
_HOT_CORNERS = True
#: The corners of smooth, low-poly faces that see a light in the terminator's band take
#: their direct light at Cycles' corner points too (:meth:`_Shade._lean_points`), with
#: _LEAN_K times a sample set each.
_LEAN_CORNERS = True
_LEAN_K = 1


class _Shade:
    """The light at the shading points of one bake (one per vertex position and shading
    normal; the corners take their points' values, and the smoothing averages the
    compatible corners of a vertex): direct light, then the final gather's passes.

    :meth:`run` reads like the physics; each step is a method below it."""

    def __init__(self, scene, sol, caster, tri_ok, lights, angle_deg, samples, seed,
                 final_gather, gather_samples, progress=None, written=None):
        from .progress import Meter

        self.scene, self.sol, self.caster, self.tri_ok = scene, sol, caster, tri_ok
        self.lights, self.angle_deg, self.samples, self.seed = lights, angle_deg, samples, seed
        self.passes, self.gather_samples = final_gather, int(gather_samples)
        self.ind_cap = None                  # the indirect light's bound (run, indirect_cap)
        self.hot = None                      # corners shaded where Cycles shades them (_hot_corners)
        # The points take a few seconds on a million triangles: a step of their own.
        self.meter = Meter(progress)
        self.meter.step("placing shading points", len(tri_ok))
        self.meter.check()
        self.sp = ShadingPoints(scene, tri_ok, angle_deg, caster, tick=lambda part: self.meter.ping(),
                                sharp=sharp_lights(lights.sources))
        self.sets = np.minimum(self.sp.count, _CORNERS_MAX)   # sample sets per point
        # The points whose values are kept (all, but on an element scene).
        self.written = None
        if written is not None:
            w = np.asarray(written, bool)[tri_ok].ravel()
            self.written = np.bincount(self.sp.corner, weights=w, minlength=len(self.sp)) > 0
        # The sky's light apart (direct_light) and the gather's rays that left the scene,
        # the last pass's and the earlier passes' (_sky_from_gather).
        self.sky_e = self.sky_n = self._escapes = self._escapes_first = None
        # Glossy faces: each sun's light at the points apart (core.gloss), what the
        # gather's hits reflect along the lobe.
        self.lobe = _gloss.Lobe.of(scene) if final_gather else None
        self.suns = _gloss.suns_of(lights.sources) if self.lobe is not None else []
        self.sun_e = []
        self.bubble_suns = []             # (face_centres: each sun's bubble)
        self.open_backs = self._lit_backs(scene, sol)
        self.meter.plan.update(self._plan())

    @staticmethod
    def _lit_backs(scene, sol):
        """(T,) bool, the backs with a patch of their own that a light lights (a closed box
        around a lamp, seen from inside): surfaces, not the inside of a solid, so a point
        whose rays meet them is not buried (None: there are none).  The inside of a block
        standing on a floor, dark, stays the inside of a solid."""
        if sol.backs is None or len(sol.backs) == 0 or sol.back_irradiance_direct is None:
            return None
        backs = np.asarray(sol.backs, np.int64)
        # Lit by a light directly (the lamp inside): light that only seeps in, through a
        # seam or a gap a hair wide (over a panel hung under a ceiling), does not count.
        got = sol.back_irradiance_direct[backs].sum(axis=1)
        front = sol.irradiance_direct if sol.irradiance_direct is not None else np.zeros((1, 3))
        level = 1e-3 * float(np.mean(front.sum(axis=1)))
        lit = np.zeros(scene.n_triangles, bool)
        lit[backs[got > level]] = True
        return lit if lit.any() else None

    def run(self, progress=None, stats=None):
        """(E_dir, E_ind) (T,3,3) the smoothed direct and indirect irradiance."""
        from .progress import Meter

        scene, sp, tri_ok, T = self.scene, self.sp, self.tri_ok, self.scene.n_triangles
        e, back, close = self.direct_light()
        top = e.max(axis=0) if len(e) else np.zeros(3)
        if self.sol.irradiance_direct is not None and len(self.sol.irradiance_direct):
            top = np.maximum(top, self.sol.irradiance_direct[self.scene.valid].max(axis=0, initial=0.0))
        self.ind_cap = indirect_cap(scene, top)
        E_ind = _indirect_at_corners(scene, self.sol, self.angle_deg, self.ind_cap)
        E_dir = np.zeros((T, 3, 3))
        E_dir[tri_ok] = sp.to_corners(e)
        field_dir = self._direct_field(E_dir)
        self._edge_direct(E_dir)
        if self.hot is not None:
            f, k = np.divmod(self.hot[0], 3)
            E_dir[tri_ok[f], k] = self.hot[1]
        if self.passes and back is None:
            back = self.back_fractions()
        valid = self.readable_corners(back)
        backs = self.back_sides()
        front_flags = self.hit_light_faces(field_dir, valid)
        bubble = self.face_centres(field_dir, valid) if self.passes else None
        E_ind = self.final_gather(field_dir, E_ind, valid, front_flags, *backs, bubble=bubble,
                                  close=close)
        # (A million triangles' smoothing takes seconds: progress lines and Esc between.)
        self.meter.ping()
        self._sky_from_gather(E_dir)
        self.meter.ping()
        E_dir = smooth_corner_values(scene, E_dir, self.angle_deg)
        self.meter.ping()
        if valid is not None:
            # Corners buried inside a closed object that no light reaches (the floor under
            # a block) get none, as in Cycles, whose rays from there all meet the object's
            # inside.  (Backs lit by a light right beside them -- a ceiling just above a
            # glowing panel's back -- are not buried.)
            dark = ~valid & ~(E_dir.max(axis=2) > 0)
            E_ind[dark] = 0.0
        self.meter.close()
        if stats is not None:
            stats.update(phases=self.meter.phases, points=len(sp), rays=self.meter.rays)
        return E_dir, E_ind

    def _sky_from_gather(self, E_dir):
        """The sky's light in ``E_dir`` (T,3,3) from its light samples and the gather
        passes' rays together.  Both are cosine-weighted directions above the point's face
        (through the cut-outs' clear texels), and a gather ray that leaves the scene is a
        sample of the sky's light as much as a light sample that does; the gather casts 1
        to 16 times as many.  Each point's sky light becomes the mean over all of them,
        the same correction on each of its corners (those shaded at points of their own
        too: it is 0 on average).  (In a 262k-triangle level lit by a sun and the sky, the
        direct light's noise per vertex was as large as the gather's.)"""
        esc = self._escapes
        if self.sky_e is None or not esc:
            return
        sky = [s for s in self.lights.sources if isinstance(s, SkyLight)]
        L = np.sum([np.asarray(s.radiance, np.float64) for s in sky], axis=0)
        ng = esc["rays"].astype(np.float64)
        out = esc["fraction"] * ng
        first = self._escapes_first
        if first is not None:                 # the passes before the last: the same points
            out, ng = out + first[0], ng + first[1]
        w = ng / (ng + self.sky_n)
        delta = w[:, None] * (np.pi * L * (out / np.maximum(ng, 1))[:, None] - self.sky_e)
        tri_ok = self.tri_ok
        E_dir[tri_ok] = np.maximum(E_dir[tri_ok] + self.sp.to_corners(delta), 0.0)

    def _edge_direct(self, E_dir):
        """The direct light of the corners on a sharp shadow's edge (ShadingPoints.edge)
        at their own points, into ``E_dir`` (T,3,3): what their vertex colors show.  The
        gather's hits keep reading their points' (``field_dir``).  Glowing faces are
        light-sampled alone here (``nee_sources``; the MIS pair's light half alone baked
        a lamp stand under a glowing bulb at 0.58 of Cycles)."""
        from .direct import direct_irradiance

        sp = self.sp
        if not len(sp.edge):
            return
        f, k = np.divmod(sp.edge, 3)
        tri = self.tri_ok[f]
        E_dir[tri, k] = direct_irradiance(
            self.scene, self.caster, sp.edge_X, sp.edge_N, self.lights.nee_sources,
            samples=self.samples, seed=self.seed + seeds.SHADE_EDGE_DIRECT, meter=self.meter,
            tris=tri, offset=sp.edge_Ng, sky_face=sp.edge_Ng, lift=_lift(self.scene, tri, sp.edge_X))

    def _plan(self):
        """The progress meter's phases and their rays."""
        P, G, fg = len(self.sp), self.gather_samples, self.passes
        n_sets = int(self.sets.sum())
        plan = {"direct light": n_sets * self.samples * len(self.lights.sources) // 2}
        if self.lights.emitters is not None:
            plan["glowing faces"] = n_sets * self.lights.mis_rays
        if fg:
            plan["face centres"] = len(self.tri_ok) * _CENTRE_SAMPLES * (len(self.lights.sources) + 1)
        for b in range(fg):
            plan[f"gather {b + 1}/{fg}"] = P * (_first_pass_samples(G) if b < fg - 1 else G)
        return plan

    def direct_light(self):
        """(P,3) direct irradiance at the points, (P,) the fraction of the emitters'
        cosine rays that hit backs and (P,) the fraction that meet a glowing face within
        _HOT_REACH nudges (both None without emitters)."""
        from .direct import ray_groups, direct_irradiance

        sp, meter, em = self.sp, self.meter, self.lights.emitters
        meter.step("direct light")
        # A point's samples: one set per corner it stands for (at most _CORNERS_MAX);
        # the rest of a set only where its shadow rays disagree (a penumbra).
        plan = None if sp.Ng is None else ray_groups(sp.group, sp.N, sp.Ng)
        lift = self._stay_lift()
        sources = self.lights.sources
        sky = [s for s in sources if isinstance(s, SkyLight)]
        # The sky's part apart when the gather's rays will sample it too (_sky_from_gather).
        per_point = self.samples * np.minimum(sp.count, _CORNERS_MAX)
        self.sky_e, self.sky_n = None, per_point
        apart = bool(sky) and _SKY_FROM_GATHER and self.passes > 0
        suns = self.suns
        if plan is None:
            main = [s for s in sources if not (apart and isinstance(s, SkyLight))
                    and not any(s is u for u in suns)]
            kw = dict(samples=per_point, meter=meter, adaptive=True, tris=sp.tri, offset=sp.Ng,
                      neighbours=sp.corner.reshape(-1, 3), lift=lift, sky_face=sp.Ng)
            e = (direct_irradiance(self.scene, self.caster, sp.X, sp.N, main,
                                   seed=self.seed + seeds.SHADE_DIRECT, **kw)
                 if main else np.zeros((len(sp), 3)))
            for i, sun in enumerate(suns):
                self.sun_e.append(direct_irradiance(self.scene, self.caster, sp.X, sp.N, [sun],
                                                    seed=self.seed + seeds.SHADE_DIRECT_SUN + i, **kw))
                e = e + self.sun_e[-1]
            if apart:
                self.sky_e = direct_irradiance(self.scene, self.caster, sp.X, sp.N, sky,
                                               samples=per_point, seed=self.seed + seeds.SHADE_DIRECT_SKY,
                                               meter=meter, adaptive=True, tris=sp.tri, offset=sp.Ng,
                                               neighbours=sp.corner.reshape(-1, 3), lift=lift,
                                               sky_face=sp.Ng)
                e = e + self.sky_e
        else:
            # The points of one vertex and shading normal that the face planes split (the
            # gather's ray groups) see the same light of the lamps, sun and glowing faces
            # (it counts from below their faces, see direct_irradiance): one estimate, with
            # the samples of all their corners, from an origin above all their faces.  Not
            # the sky's, which counts 0 below each one's own face: on a convex edge (a
            # corbel's underside) the shared estimate saw 3x Cycles' sky.
            rep, (gi, _), _, off = plan
            n = np.minimum(np.bincount(gi, weights=sp.count).astype(np.int64), _CORNERS_MAX)
            rest = [s for s in sources if not isinstance(s, SkyLight) and not any(s is u for u in suns)]
            e = np.zeros((len(sp), 3))
            kw = dict(samples=self.samples * n, meter=meter, adaptive=True, tris=sp.tri[rep],
                      offset=off, neighbours=gi[sp.corner].reshape(-1, 3),
                      lift=None if lift is None else lift[rep])
            if rest:
                e += direct_irradiance(self.scene, self.caster, sp.X[rep], sp.N[rep], rest,
                                       seed=self.seed + seeds.SHADE_DIRECT, **kw)[gi]
            for i, sun in enumerate(suns):
                self.sun_e.append(direct_irradiance(self.scene, self.caster, sp.X[rep], sp.N[rep], [sun],
                                                    seed=self.seed + seeds.SHADE_DIRECT_SUN + i, **kw)[gi])
                e += self.sun_e[-1]
            if sky:
                e_sky = direct_irradiance(self.scene, self.caster, sp.X, sp.N, sky,
                                          samples=per_point, seed=self.seed + seeds.SHADE_DIRECT_SKY,
                                          meter=meter, adaptive=True, tris=sp.tri, offset=sp.Ng,
                                          sky_face=sp.Ng, neighbours=sp.corner.reshape(-1, 3))
                e += e_sky
                if apart:
                    self.sky_e = e_sky
        back = close = None
        if em is not None:
            # The other half of the MIS pair: mis_rays cosine rays, as many per point as
            # the corners it stands for (at most _CORNERS_MAX), the light samples' count
            # alike: the pair's ratio stays mis_rays / samples.
            meter.step("glowing faces")
            back = np.zeros(len(sp))
            close = np.zeros(len(sp)) if _HOT_CORNERS else None
            e += self._emitter_rays(np.arange(len(sp)), self.sets, 1, back, close=close)
        hot = self._brightest_again(e)
        self._cycles_corner_direct(hot, None if close is None else np.flatnonzero(close > 0))
        return e, back, close

    def _stay_lift(self):
        """(P,3) the terminator lift (:func:`_lift`) of the points at Cycles' corner points
        (the corners cut off from their vertex, ShadingPoints._stay), 0 elsewhere; None
        when there are none.  Sponza's arch ridge: a corner whose face the sun is 7 degrees
        below and its smooth normal 65 degrees above; Cycles' shadow ray starts 27 mm above
        the face and sees the sun (1.41), the face's own point does not (0.09)."""
        sp = self.sp
        stay = getattr(sp, "_stay", None)
        if not _TERMINATOR or stay is None or not stay.any():
            return None
        p = np.unique(sp.corner[np.flatnonzero(stay)])
        lift = np.zeros((len(sp), 3))
        lift[p] = _lift(self.scene, sp.tri[p], sp.X[p])
        return lift if np.any(lift) else None

    def _emitter_rays(self, pts, sets, factor, back=None, seed_shift=0, emitters=None, close=None):
        """(len(pts),3) the MIS cosine rays' half of the glowing faces' light at the points
        ``pts`` (``sets`` sample sets each, times ``factor``); ``back`` (all points) gets
        the fraction of those rays that hit backs, ``close`` (all points) the fraction that
        meet a glowing face within _HOT_REACH of Cycles' corner nudge (:func:`_close_reach`)."""
        from .direct import corner_gather

        sp, em = self.sp, emitters or self.lights.emitters
        out = np.zeros((len(pts), 3))
        for c in np.unique(sets):
            k = np.flatnonzero(sets == c)
            q = pts[k]
            res = corner_gather(self.scene, self.caster, sp.X[q], sp.N[q], None, em,
                                samples=self.lights.mis_rays * int(c) * factor,
                                seed=self.seed + seeds.SHADE_EMITTER_RAYS + int(c) + seed_shift,
                                back_fraction=True, meter=self.meter, tris=sp.tri[q],
                                open_backs=self.open_backs,
                                geometric=None if sp.Ng is None else sp.Ng[q],
                                emitted_below=True,
                                close_reach=None if close is None else _close_reach(sp.X[q]))
            out[k] = res[0]
            if back is not None:
                back[q] = res[2]
            if close is not None:
                close[q] = res[3]
        return out

    def _brightest_again(self, e):
        """Points far brighter than the scene's mean (the ceiling at the outline of a
        panel hung under it: 80 times the Cornell box's mean) carry most of the vertex
        colors' error for the same relative noise: they take a new estimate of their
        direct light with _BRIGHT_EXTRA times the samples, which replaces the first one
        (independent of the choice, so unbiased).  ``e`` (P,3) is changed in place; returns
        those points."""
        from .direct import direct_irradiance

        lum = e.sum(axis=1)
        mean = float(lum.mean()) if len(lum) else 0.0
        hot = np.flatnonzero(lum > _BRIGHT_POINT * mean) if mean > 0 else np.zeros(0, np.int64)
        # At most the brightest _BRIGHT_SHARE of the points (a level lined with glowing
        # strips would otherwise spend most of its rays here).
        most = max(64, int(_BRIGHT_SHARE * len(lum)))
        if len(hot) > most:
            hot = hot[np.argsort(-lum[hot], kind="stable")[:most]]
        sp, k, em = self.sp, _BRIGHT_EXTRA, self.lights.emitters
        sources = self.lights.sources
        em2 = None
        if em is not None:
            # Next to a glowing face the cosine rays are the better half of the MIS pair
            # (the light samples' share has a long tail there): k times as many again.
            em2 = copy.copy(em)
            em2.mis_ratio = em.mis_ratio * k
            sources = [em2 if s is em else s for s in sources]
        if len(hot) == 0:
            return hot
        sets = self.sets[hot]
        self.meter.step("brightest points", int(sets.sum()) * k * (
            self.samples * len(sources) + (k * self.lights.mis_rays if em is not None else 0)))
        e2 = np.zeros((len(hot), 3))
        for c in np.unique(sets):                  # all the samples: one count per call
            i = np.flatnonzero(sets == c)
            q = hot[i]
            e2[i] = direct_irradiance(self.scene, self.caster, sp.X[q], sp.N[q], sources,
                                      samples=self.samples * int(c) * k,
                                      seed=self.seed + seeds.SHADE_BRIGHTEST + int(c), meter=self.meter,
                                      tris=sp.tri[q], offset=None if sp.Ng is None else sp.Ng[q],
                                      sky_face=None if sp.Ng is None else sp.Ng[q])
        if em is not None:
            e2 += self._emitter_rays(hot, sets, k * k, seed_shift=seeds.SHADE_BRIGHTEST, emitters=em2)
        e[hot] = e2
        return hot

    def _cycles_corner_direct(self, hot, close):
        """The corners shaded where Cycles' vertex bake shades them (into ``self.hot``):
        those of the brightest points ``hot`` and of the points ``close`` to a glowing
        face, with _BRIGHT_EXTRA times a sample set each, and those of smooth, low-poly
        faces in a light's terminator band (:meth:`_lean_points`)."""
        if not _HOT_CORNERS:
            return
        near = hot if close is None else np.union1d(hot, close)
        self._hot_corners(near, _BRIGHT_EXTRA)
        if _LEAN_CORNERS:
            # The corners of smooth, low-poly faces (shading normal over _PLANE_SPLIT_DEG
            # off the face): Cycles' shadow rays from there start off the round surface
            # (_lift), and see a light past an edge, or not, otherwise than the vertex.
            self._hot_corners(np.setdiff1d(self._lean_points(), near), _LEAN_K)

    def _hot_corners(self, hot, k):
        """The direct light of the corners of the points ``hot`` at their own points in
        Cycles' bake (:func:`_cycles_corners`), into ``self.hot`` (corner indices, (n,3)
        values) for :meth:`run` to write over theirs: next to a light the direct light
        changes on the scale of that nudge.  Cornell's ceiling vertices on the outline of
        its light, which hangs 0.5 mm under the ceiling: Cycles' corner points, 0.1 mm
        into their faces, see 0.8 % more (0.18 mm inside the outline) and 2.1 % less light
        (0.02 mm outside it) than the vertex; Cycles' bake differs from the add-on's
        there by the same +0.9 % and -1.9 %, on 14 vertices 80-110 times the box's mean
        that held 86 % of its squared error at 32 quads a wall.  Their shadow rays start
        off the smooth surface of their face as Cycles' do (:func:`_lift`: the interior's
        smooth, low-poly lamp stand under its bulb baked 0.57 of Cycles from the flat
        face).  Each corner takes ``k`` times the samples of one of its point's sample
        sets (the point's own estimate stays what the gather's hits read).

        A glowing face's light is the MIS pair: on flat faces with the points' ratio of
        cosine rays to light samples, times ``k`` (the better half beside a big emitter:
        at Cycles' one-to-one, the 32-quad Cornell box's ceiling over the light came out
        2.7 % instead of 1.4 %); where the shadow rays start off a smooth surface and the
        cosine rays from the face, as Cycles' do, the pair's sum depends on its weights,
        and it takes Cycles' ratio (a welded, smooth-shaded Cornell box: 2.3 % at four
        cosine rays per light sample)."""
        from .direct import corner_gather, direct_irradiance

        if not _HOT_CORNERS or len(hot) == 0:
            return
        sp, scene = self.sp, self.scene
        is_hot = np.zeros(len(sp), bool)
        is_hot[hot] = True
        cc = np.flatnonzero(is_hot[sp.corner])
        f, kk = np.divmod(cc, 3)
        t = self.tri_ok[f]
        r = np.arange(len(cc))
        qc = _cycles_corners(scene, t)[r, kk]
        nrm = shading_normals(scene, t).reshape(-1, 3, 3)[r, kk]
        fn = scene.normal[t]
        lift = _lift(scene, t, qc)
        smooth = np.zeros(len(cc), bool) if lift is None else np.abs(lift).max(axis=1) > 0
        vals = np.zeros((len(cc), 3))
        em0 = self.lights.emitters
        for part, ratio in ((~smooth, None), (smooth, 1.0)):
            q = np.flatnonzero(part)
            if len(q) == 0:
                continue
            sources, em, n_cos = self.lights.sources, None, 0
            if em0 is not None:
                em = copy.copy(em0)
                em.mis_ratio = em0.mis_ratio * k if ratio is None else ratio
                n_cos = self.lights.mis_rays * k * k if ratio is None else self.samples * k
                sources = [em if s is em0 else s for s in sources]
            seed = self.seed + seeds.SHADE_HOT_CORNERS + 2 * int(ratio is not None)
            vals[q] = direct_irradiance(scene, self.caster, qc[q], nrm[q], sources,
                                        samples=self.samples * k, seed=seed, meter=self.meter,
                                        tris=t[q], offset=fn[q], sky_face=fn[q],
                                        lift=None if lift is None else lift[q])
            if em is not None:
                vals[q] += corner_gather(scene, self.caster, qc[q], nrm[q], None, em,
                                         samples=n_cos, seed=seed + 1, meter=self.meter,
                                         tris=t[q], open_backs=self.open_backs, geometric=fn[q],
                                         emitted_below=True)[0]
        self.hot = (cc, vals) if self.hot is None else (np.concatenate([self.hot[0], cc]),
                                                       np.concatenate([self.hot[1], vals]))

    def _lean_points(self):
        """(n,) the points with a corner whose shading normal leans over _PLANE_SPLIT_DEG
        off its face (a smooth, low-poly surface: a welded, smooth-shaded box's edges) and
        that sees a light in the terminator's band, where Cycles' shadow rays start off
        the round surface (above the shading normal, below cos 0.1 over the face: a sun's
        direction, a lamp's centre, an emitters' bounding box's corners and centre; not
        the sky, which is everywhere).  Sponza: all of its lean corners would have taken
        175M rays instead of 32M."""
        from .direct import TERMINATOR_CUTOFF
        from .lights import SkyLight, SunLight

        sp, scene = self.sp, self.scene
        nrm = shading_normals(scene, self.tri_ok)
        fn = np.repeat(scene.normal[self.tri_ok], 3, axis=0)
        c = np.flatnonzero(np.einsum("ij,ij->i", nrm, fn) < np.cos(np.radians(_PLANE_SPLIT_DEG)))
        if len(c) == 0:
            return np.zeros(0, np.int64)
        X = sp.X[sp.corner[c]]
        suns, spots = [], []
        for src in self.lights.sources:
            if isinstance(src, SunLight):
                suns.append(-np.asarray(src.direction, np.float64))
            elif isinstance(src, SkyLight):
                continue
            elif hasattr(src, "position"):
                spots.append(np.asarray(src.position, np.float64))
            elif hasattr(src, "matrix"):
                spots.append(np.asarray(src.matrix, np.float64)[:3, 3])
        em = self.lights.emitters
        if em is not None:
            tv = scene.tri_vertices[em.index].reshape(-1, 3)
            lo, hi = tv.min(axis=0), tv.max(axis=0)
            spots += [np.where([i & 1, i & 2, i & 4], hi, lo) for i in range(8)]
            spots.append(0.5 * (lo + hi))
        band = np.zeros(len(c), bool)
        for L in [np.broadcast_to(u, X.shape) for u in suns] + [
                (p - X) / np.maximum(np.linalg.norm(p - X, axis=1, keepdims=True), 1e-30) for p in spots]:
            NL = np.einsum("ij,ij->i", nrm[c], L)
            NgL = np.einsum("ij,ij->i", fn[c], L)
            band |= (NL > 0) & (NgL < TERMINATOR_CUTOFF)
        return np.unique(sp.corner[c[band]])

    def face_centres(self, field_dir, valid):
        """(T,3) the direct light at each face's centre less the mean of its corners': the
        height of the cubic bubble 27 u v w that the gather's hits add to the corners'
        linear blend.  A hit between the corners then reads the light's curvature across
        the face (brightest in a face's middle under a lamp, a shadow across it), not
        only its corners (a coarse wall read 6 % dark at the Cornell box's 8 quads a wall).
        Zero on faces with a corner the hits may not read, or a centre they cannot see."""
        from .direct import corner_gather, direct_irradiance

        scene, tris, T = self.scene, self.tri_ok, self.scene.n_triangles
        sources, em = self.lights.sources, self.lights.emitters
        bubble = np.zeros((T, 3))
        if not sources or len(tris) == 0:
            return None
        n_cos = 0 if em is None else max(int(round(_CENTRE_SAMPLES * em.mis_ratio)), 1)
        self.meter.step("face centres", len(tris) * (_CENTRE_SAMPLES * len(sources) + n_cos))
        C = scene.tri_vertices[tris].mean(axis=1)
        fn = scene.normal[tris]
        Nc = shading_normals(scene, tris).reshape(-1, 3, 3).sum(axis=1)
        Nc /= np.maximum(np.linalg.norm(Nc, axis=1, keepdims=True), 1e-30)
        kw = dict(samples=_CENTRE_SAMPLES, meter=self.meter, tris=tris, offset=fn, geometric=fn)
        rest = [s for s in sources if not any(s is u for u in self.suns)]
        Ec = (direct_irradiance(scene, self.caster, C, Nc, rest, seed=self.seed + seeds.SHADE_CENTRES, **kw)
              if rest else np.zeros((len(tris), 3)))
        # Each sun's part apart (its gloss goes along the lobe at the hits: core.gloss).
        Ec_suns = [direct_irradiance(scene, self.caster, C, Nc, [sun],
                                     seed=self.seed + seeds.SHADE_CENTRES + 2 + i, **kw)
                   for i, sun in enumerate(self.suns)]
        for e in Ec_suns:
            Ec += e
        hidden = np.zeros(len(tris), bool)
        if em is not None:          # the glowing faces' cosine rays: the MIS pair's other half
            ge, _, back = corner_gather(scene, self.caster, C, Nc, None, em, samples=n_cos,
                                        seed=self.seed + seeds.SHADE_CENTRES + 1, meter=self.meter,
                                        tris=tris, geometric=fn, back_fraction=True)
            Ec += ge
            # A centre that sees mostly backs is hidden (the ceiling over a panel hung a
            # hair below it, lit by the panel's back): no hit reads it.
            hidden = back >= 0.5
        bubble[tris] = np.where(hidden[:, None], 0.0, Ec - field_dir[tris].mean(axis=1))
        if valid is not None:
            bubble[~valid.all(axis=1)] = 0.0
        self.bubble_suns = []
        for e, se in zip(Ec_suns, self.sun_e):
            b = np.zeros((T, 3))
            b[tris] = np.where(hidden[:, None], 0.0, e - self.sp.to_corners(se).mean(axis=1))
            if valid is not None:
                b[~valid.all(axis=1)] = 0.0
            self.bubble_suns.append(b)
        return bubble

    def _direct_field(self, E_dir):
        """(T,3,3) what the gather rays read of the direct light where they land: every
        corner's own estimate (not the vertex average, which would mix in triangles the
        box on the floor covers); patches that do not receive the bake keep their patch
        values (they still reflect light)."""
        field_dir = np.zeros((self.scene.n_triangles, 3, 3))
        if self.sol.irradiance_direct is not None:
            field_dir = corner_values(self.scene, self.sol.irradiance_direct, self.angle_deg)
        field_dir[self.tri_ok] = E_dir[self.tri_ok]
        return field_dir

    def back_fractions(self):
        """(P,) the fraction of a few cosine rays per point that hit backs (when there
        was no MIS pass to tell)."""
        from .direct import corner_gather

        T = self.scene.n_triangles
        _, _, back = corner_gather(self.scene, self.caster, self.sp.X, self.sp.N,
                                   np.zeros((T, 3, 3)), None, samples=16,
                                   seed=self.seed + seeds.SHADE_BURIED, back_fraction=True,
                                   open_backs=self.open_backs,
                                   meter=self.meter, tris=self.sp.tri)
        return back

    def readable_corners(self, back):
        """(T,3) bool, the corners a gather hit may read (None: all).  A corner whose rays
        nearly all hit the backs of faces is buried inside a closed object (the floor
        under a wall): hits do not read it, or it would darken the lit floor at the
        wall's foot."""
        if back is None:
            return None
        valid = np.ones((self.scene.n_triangles, 3), bool)
        valid[self.tri_ok] = self.sp.to_corners(back < 0.9)
        return valid

    def back_sides(self):
        """What a gather hit on a back reads (:func:`_back_corner_radiance`), or Nones."""
        sol = self.sol
        if not (self.passes and sol.backs is not None):
            return None, None, None
        n = max(int(round(_BACK_SAMPLE_SHARE * self.samples)), min(_BACK_MIN_SAMPLES, self.samples), 1)
        self.meter.step("back sides' light", 3 * len(sol.backs) * n * max(len(self.lights.sources), 1))
        return _back_corner_radiance(self.scene, sol, self.caster, n, self.seed,
                                     self.angle_deg, self.meter, self.ind_cap)

    def hit_light_faces(self, field_dir, valid):
        """(T,) bool: faces whose corners miss their direct light (a big face next to a
        lamp; emissive faces' light too), where the gather takes the direct light at its
        hit points (next-event estimation).  Sets ``sol.coarse_faces``: those too coarse
        for their light."""
        scene, sol, tri_ok = self.scene, self.sol, self.tri_ok
        front_flags = np.zeros(scene.n_triangles, bool)
        if not (self.passes and sol.irradiance_direct is not None and self.lights.nee_sources):
            return front_flags
        front_flags[tri_ok] = _hit_light_faces(field_dir[tri_ok], sol.irradiance_direct[tri_ok])
        cand = np.flatnonzero(front_flags)
        if len(cand):
            front_flags[cand] = self._confirm_missed_light(field_dir, cand)
        # Too coarse: those among the scene's brighter faces (not a deep shadow a corner
        # peeks out of), with no corner buried under an object standing on them (that
        # corner is left out of the blend).
        coarse = front_flags if valid is None else front_flags & valid.all(axis=1)
        lit = np.maximum(field_dir.sum(axis=2).mean(axis=1), sol.irradiance_direct.sum(axis=1))
        level = np.median(lit[tri_ok][lit[tri_ok] > 0]) if np.any(lit[tri_ok] > 0) else 0.0
        sol.coarse_faces = np.flatnonzero(coarse & (lit > 0.5 * level))
        # Faces that geometry standing on them cuts in two: their far corner's value does
        # not hold on the near side.  (A corner buried inside a closed object, under a
        # box, is already left out of the blend: no light samples there.)
        open_faces = tri_ok if valid is None else tri_ok[valid[tri_ok].all(axis=1)]
        front_flags[open_faces] |= _cut_faces(scene, self.caster, open_faces)
        return front_flags

    def _confirm_missed_light(self, field_dir, cand):
        """(len(cand),) bool: the candidates that miss their light by light samples on the
        faces themselves.  (The patch-level value of an emitter-lit face comes from the
        solve's shots, which a loose solve makes few.)"""
        from .direct import direct_irradiance, patch_points, points_per_patch

        scene, nee = self.scene, self.lights.nee_sources
        per = points_per_patch(scene.area[cand], 4, scene.area[self.tri_ok])
        cp, owner = patch_points(scene, cand, per, seed=self.seed + seeds.SHADE_FACE_POINTS)
        self.meter.step("faces too large for their light", 16 * len(cp) * len(nee))
        ec = direct_irradiance(scene, self.caster, cp, scene.normal[cand][owner], nee,
                               samples=16, seed=self.seed + seeds.SHADE_FACE_LIGHT,
                               tris=cand[owner], meter=self.meter)
        return _hit_light_faces(field_dir[cand], group_mean(owner, ec, len(cand)))

    def final_gather(self, field_dir, field_ind, valid, front_flags, refl_back, back_ind,
                     back_flags, bubble=None, close=None):
        """(T,3,3) the smoothed indirect irradiance after the gather passes (``field_ind``
        itself, the solve's, without).  ``close``: :meth:`direct_light`'s, for
        :meth:`_not_shot`."""
        from .direct import HitLight, NearHits, corner_gather

        scene, sp, tri_ok, meter = self.scene, self.sp, self.tri_ok, self.meter
        ind = field_ind
        nee = self.lights.nee_sources
        # Hits right beside a point (a room's corner, an object's foot): a local estimate.
        near = (NearHits(self.lights.sources, scene, _NEAR_FACTOR)
                if nee and _NEAR_FACTOR > 0 else None)
        rho_pi = scene.reflectance[:, None, :] / np.pi
        hit_lobe = self._hit_lobe()
        pilot = None
        patch_ind = np.broadcast_to(
            (_patch_indirect(scene, self.sol, self.ind_cap) + _ambient(scene, self.sol, self.ind_cap))[:, None, :],
            (scene.n_triangles, 3, 3))
        for bounce in range(self.passes):
            # Reflected radiance at every corner from the current estimate (direct light
            # at the corners, indirect from the patches or the previous gather); the
            # gather rays read it, interpolated, where they land.
            refl = rho_pi * (field_dir + field_ind)
            if hit_lobe is not None:              # the suns' gloss: along the lobe, at the hits
                hit_lobe.subtract(refl)
            if bounce == 0:
                baked = np.zeros(scene.n_triangles, bool)
                baked[tri_ok] = True
                # Small, very bright reflectors: shot onto the points as well (MIS), with
                # the direct light they reflect taken at the shot rays' origins.
                bright = BrightFaces(scene, self.caster, sp, tri_ok, refl, refl_back,
                                     self.gather_samples * self.sets,
                                     self.seed + seeds.SHADE_BRIGHT, meter,
                                     exclude=self._not_shot(valid, refl_back is not None, close),
                                     near_factor=_NEAR_FACTOR if near is not None else 0.0,
                                     sources=nee, face_light=self._face_light(patch_ind), valid=valid)
                # The gather's hits on them take the light at the hit as well: the two
                # halves of the MIS pair must read the same light (the gather's corner
                # blend of a 2 x 2 panel 3 cm over a lamp read 17 % of it short).
                nee_front, nee_back = front_flags, back_flags
                if bright and bright.direct_L is not None:
                    bf, bb = bright.sides(scene.n_triangles)
                    nee_front = front_flags | bf
                    if back_ind is not None:
                        nee_back = bb if back_flags is None else back_flags | bb
                use_nee = bool(nee) and (nee_front.any() or (nee_back is not None and nee_back.any()))
            # At such hits: the lights' direct light there, plus the rest -- with the
            # face's patch-level indirect light, which, like its direct light, the
            # corners of a face too large for its light miss.
            hit_light = None
            if use_nee:
                rest = field_ind.copy()
                rest[front_flags] = patch_ind[front_flags]
                hit_light = HitLight(nee, nee_front, rho_pi * rest, nee_back, back_ind)
            bub = bub_ind = None
            if bubble is not None:
                bub_ind = rho_pi[:, 0, :] * self._indirect_bubble(patch_ind, field_ind, valid)
                bub = rho_pi[:, 0, :] * bubble + bub_ind
                if hit_lobe is not None:          # the suns' part: along the lobe, at the hits
                    bub = hit_lobe.subtract_bubble(bub)
            # What the bright faces shoot besides the direct light at the origins.
            shot = ((rho_pi * field_ind, back_ind, bub_ind) if bright and bright.direct_L is not None
                    else (refl, refl_back, bub))
            kw = dict(valid_corners=valid, reflected_back=refl_back, hit_light=hit_light,
                      meter=meter, tris=sp.tri, near=near, geometric=sp.Ng, groups=sp.group,
                      reflected_bubble=bub, lobe=hit_lobe,
                      bright=((bright.rows, bright.k, bright.corner_table(shot[0], shot[1], tri_ok, shot[2]),
                               baked) if bright else None))
            meter.step(f"gather {bounce + 1}/{self.passes}")
            seed = self.seed + seeds.SHADE_GATHER + bounce
            if bounce < self.passes - 1:
                # An earlier pass only feeds the next one's hits: fewer rays.  Its rays'
                # spread tells the last pass how many each point needs.
                gr, m2 = self._first_pass(refl, seed, kw, field_dir, field_ind)
                pilot = self._pilot(gr, m2, field_dir)
            else:
                self._escapes = {}
                gr = filtered_gather(scene, self.caster, sp, refl, self.gather_samples, seed,
                                     written=self.written, pilot=pilot, escapes=self._escapes, **kw)
            if bright:
                gr = gr + bright.irradiance(shot[0], shot[1], bubble=shot[2])
            field_ind = field_ind.copy()
            field_ind[tri_ok] = sp.to_corners(gr)
            meter.ping()
            ind = smooth_corner_values(scene, field_ind, self.angle_deg)
        return ind

    def _hit_lobe(self):
        """The gather's core.gloss.HitLobe (None without glossy faces or suns): each sun's
        irradiance at the corners, the points' own estimates on the baked faces, the
        patches' elsewhere."""
        if self.lobe is None or not self.sun_e:
            return None
        scene, T = self.scene, self.scene.n_triangles
        patch = getattr(self.sol, "irradiance_suns", None)
        tables = []
        for i, e in enumerate(self.sun_e):
            t = (corner_values(scene, patch[i], self.angle_deg) if patch is not None and i < len(patch)
                 else np.zeros((T, 3, 3)))
            t[self.tri_ok] = self.sp.to_corners(e)
            tables.append(t)
        return _gloss.HitLobe(self.lobe, self.suns, tables, getattr(self, "bubble_suns", None) or None)

    def _first_pass(self, refl, seed, kw, field_dir, field_ind):
        """(gr, m2) (P,3), (P,): a gather pass before the last, whose values only the
        next pass's hits read: _first_pass_samples rays per point, fewer where the solve's
        indirect light is dark against the colors' mean (_FIRST_PASS_TARGET, the ray
        spread taken as the indirect light itself): a dark point's noise there reaches
        the colors only through the little light it sends on.  (The sunlit courtyard of a
        262k-triangle level and its dark galleries: most points take the fewest.)"""
        from .direct import corner_gather

        sp = self.sp
        G1 = _first_pass_samples(self.gather_samples)
        rho, direct = self._point_light(field_dir)
        direct = luminance(direct)
        ind = luminance(group_mean(sp.corner, field_ind[self.tri_ok].reshape(-1, 3), len(sp)))
        level = float(np.mean(rho * (direct + ind)))
        low = max(16, G1 // 8)
        n = np.full(len(sp), G1, np.int64)
        if level > 0:
            limit = _FIRST_PASS_TARGET * level / np.maximum(rho, 1e-3)
            need = (ind / limit) ** 2
            # In powers of two from the fewest (one gather call each).
            k = np.ceil(np.log2(np.maximum(need, 1.0) / low) - 1e-9)
            n = np.minimum(low * 2 ** np.clip(k, 0, 30), G1).astype(np.int64)
            n = _group_max(kw.get("groups"), n)
        gr = np.zeros((len(sp), 3))
        m2 = np.zeros(len(sp))
        if self.meter is not None:
            self.meter.expect(_group_rays(kw.get("groups"), n))
        escaped = np.zeros(len(sp))
        for c in np.unique(n):
            q = np.flatnonzero(n == c)
            _, g, m, _, esc = corner_gather(self.scene, self.caster, sp.X[q], sp.N[q], refl, None,
                                            samples=int(c), seed=seed + int(c), moments=True,
                                            escapes=True, **_points_kw(kw, q))
            gr[q], m2[q] = g, m
            escaped[q] += esc * c
        # (Its rays that leave the scene sample the sky too: _sky_from_gather.)
        prev = self._escapes_first
        self._escapes_first = (escaped, n) if prev is None else (prev[0] + escaped, prev[1] + n)
        return gr, m2

    def _point_light(self, field_dir):
        """((P,), (P,3)): each point's reflectance (luminance) and direct irradiance (the
        mean of its corners'), what the gather passes weigh their errors by."""
        sp = self.sp
        return (luminance(self._shown()),
                group_mean(sp.corner, field_dir[self.tri_ok].reshape(-1, 3), len(sp)))

    def _shown(self):
        """(P,3) the reflectance each point's color shows of its light (the scene's display
        reflectance, a face's corners' mean: 1 in a light-only bake), the weight of its
        light's error in the colors.  (Weighed by the reflectance instead, the dark
        textures of a light-only bake of a 262k-triangle level took the fewest rays and
        were its noisiest vertices.)"""
        rd = self.scene.display_reflectance[self.sp.tri]
        return rd.mean(axis=1) if rd.ndim == 3 else rd

    def _pilot(self, gr, m2, field_dir):
        """(sigma, limit) per point for the last pass (filtered_gather's ``pilot``): the
        per-ray standard deviation of the luminance the rays read, and the error each point
        may have: _GATHER_TARGET x the mean color (reflectance x (direct + indirect
        irradiance), over the points and the three channels), over the point's effective
        reflectance.

        The error that per-vertex RMSE measures is the colors', over their three channels:
        with the rays' noise in proportion to what they read, channel by channel, a point's
        color error is its luminance error x sqrt(mean_c (rho_c E_c)^2) / lum(E), E its
        indirect light.  For grey surfaces that is rho; a red wall's luminance (0.2 of its
        red) hid three times its red channel's error, and it was the Cornell box's noisiest
        object (4.6 % per vertex at 64 gather rays, the box 2.3 %).

        (The spread pooled over two rings of mesh neighbours -- a point's 16 pilot rays
        often miss the small bright area its neighbours' rays find -- cast 35 % more rays
        on a 262k-triangle level for 0.1 % of its error against Cycles: not kept.)"""
        sigma = np.sqrt(np.maximum(m2 - luminance(gr) ** 2, 0.0))
        _, direct = self._point_light(field_dir)
        rho3 = self._shown()
        level = float(np.mean(rho3 * (direct + gr)))
        lum = luminance(gr)
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(lum > 0, np.sqrt(np.mean((rho3 * gr) ** 2, axis=1)) / lum, luminance(rho3))
        limit = _GATHER_TARGET * level / np.maximum(np.nan_to_num(rho), 1e-3)
        return sigma, limit

    def _indirect_bubble(self, patch_ind, field_ind, valid):
        """(T,3) the bubble 27 u v w whose height makes the mean over each baked face of
        what the hits read of its indirect light the solve's mean of that face, not its
        corners' mean.  Indirect light is brightest in a face's middle and darkest at the
        corners, where walls meet: the corners' blend read it low, and the Cornell box's
        indirect light came out 1.5 % dark at 8 quads a wall.  Zero on faces with a corner
        the hits may not read, and without the solve's indirect light."""
        T = self.scene.n_triangles
        out = np.zeros((T, 3))
        if self.sol.irradiance_indirect is None:
            return out
        tris = self.tri_ok
        out[tris] = (patch_ind[tris, 0, :] - field_ind[tris].mean(axis=1)) / _BUBBLE_MEAN
        if valid is not None:
            out[~valid.all(axis=1)] = 0.0
        return out

    def _not_shot(self, valid, two_sided, close=None):
        """(rows,) bool per face side (fronts, then backs): those not to shoot from, whose
        gather hits read a blend of only some corners (one is buried inside a solid).
        (Faces too large for their light are shot: the shot takes the direct light at its
        origins, as the gather's hits on them do.)

        A corner buried under a light -- most of its MIS cosine rays meet a glowing face
        within _HOT_REACH nudges (``close``, (P,) per point): the ceiling over a panel hung 0.5 mm
        under it -- is not inside a solid: its face is shot, the shot reading the readable
        corners as the hits do.  Through the gap, gather rays rarely found it, and lit it
        30 % bright in blotches (the 32-quad Cornell box's noise 1.3 % per vertex, 0.9 %
        shot).  Faces buried in solids stay unshot: shot rays from their buried part left
        through the solids' open sides (on Sponza, vertices that Cycles bakes 0.001-0.05
        baked 0.1-0.7)."""
        p2t = self.caster.prim_to_tri
        if valid is None:
            front = np.zeros(len(p2t), bool)
        else:
            solid = ~valid
            if close is not None:
                under = np.zeros((self.scene.n_triangles, 3), bool)
                under[self.tri_ok] = self.sp.to_corners(close >= 0.5)
                solid &= ~under
            front = solid[p2t].any(axis=1)
        if not two_sided:
            return front
        return np.concatenate([front, np.zeros(len(p2t), bool)])

    def _face_light(self, patch_ind):
        """(n_prim, 3) each front's reflected radiance from its patch-level light (the
        solve's), for choosing the bright faces: a face whose corners miss its light."""
        sol = self.sol
        if sol.irradiance_direct is None:
            return None
        rho_pi = self.scene.reflectance / np.pi
        return (rho_pi * (sol.irradiance_direct + patch_ind[:, 0, :]))[self.caster.prim_to_tri]


def _press_contact_corners(scene, tri_ok, rho_d, L):
    """Corners pressed against a surface facing them (a box's bottom on the ground) take,
    in ``L`` (T,3,3), their own glow and what they reflect of the glow of the surface they
    touch.  Only where every corner of the vertex in that plane touches: a floor vertex
    on the box's outline is half covered, and the smoothing over its corners holds that."""
    T = scene.n_triangles
    contact = np.zeros((T, 3), bool)
    glow = np.zeros((T, 3, 3))
    contact[tri_ok], glow[tri_ok] = _contact_corners(scene, tri_ok)
    if not contact.any():
        return
    q = np.round(np.repeat(scene.normal, 3, axis=0) * 1e3).astype(np.int64)
    groups = unique_rows(np.column_stack([scene.triangles.ravel(), q]), return_inverse=True)[1]
    c = contact.ravel()
    whole = np.bincount(groups, weights=c) == np.bincount(groups)
    contact = (c & whole[groups]).reshape(T, 3)
    touched = scene.emission[:, None, :] + rho_d * glow
    L[contact] = touched[contact]


def vertex_radiance(scene, sol, samples: int = 64, seed: int = 0, caster=None,
                    angle_deg: float = 30.0, **gather) -> np.ndarray:
    """(V, 3) radiance per vertex: the mean of its corners' :func:`corner_radiance`
    (``gather``: final_gather, gather_samples)."""
    return corners_to_vertices(scene, corner_radiance(scene, sol, angle_deg, samples, seed, caster,
                                                      **gather))
