"""Patch geometry: the scene the solver works on, as NumPy arrays (no bpy)."""
from __future__ import annotations

import numpy as np

__all__ = ["PatchScene", "TRACEABLE_LIMIT"]

#: Ray offsets (``PatchScene.ray_epsilon``): per unit of a coordinate's magnitude (about
#: 17 float32 steps); per unit of a triangle's longest edge, times how far its normal is
#: from an axis (1 - max |n_k|: Embree's edge and normal arithmetic is exact for an
#: axis-aligned face); and a floor per unit of that edge, at most _SIZE_CAP times the
#: scene's median edge (hits near the edges of the faces around a point: a room's corner).
_EPS_COORD = 2e-6
_SIZE_CAP = 64.0
#: Coordinates beyond this cannot be ray traced in float32 (products of two overflow).
TRACEABLE_LIMIT = 1e18
_EPS_TILT = 1e-6
_EPS_SIZE = 2e-6


def _as_array(name, value, shape_tail, dtype):
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as a {np.dtype(dtype).name} array ({exc})") from None
    if arr.ndim != 1 + len(shape_tail) or tuple(arr.shape[1:]) != tuple(shape_tail):
        want = "(N, " + ", ".join(str(s) for s in shape_tail) + ")" if shape_tail else "(N,)"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(arr.shape)}")
    return arr


def _read_triangles(triangles):
    """(T,3) int64 vertex indices; float indices must be whole numbers."""
    try:
        t_raw = np.asarray(triangles)
    except Exception as exc:  # pragma: no cover - exotic input
        raise ValueError(f"triangles: cannot be read as an integer array ({exc})") from None
    if t_raw.dtype.kind == "f":
        if not np.all(np.isfinite(t_raw)):
            raise ValueError("triangles: contains NaN or inf")
        if np.any(t_raw != np.round(t_raw)):
            raise ValueError("triangles: indices must be integers")
    elif t_raw.size and t_raw.dtype.kind not in "iub":
        raise ValueError(f"triangles: indices must be integers, got dtype {t_raw.dtype}")
    return _as_array("triangles", t_raw, (3,), np.int64)


def _check_values(v, t, rho, le):
    """Rows per triangle, finite values, indices in range, reflectance in [0, 1] and
    emission >= 0."""
    T = len(t)
    for name, arr in (("reflectance", rho), ("emission", le)):
        if len(arr) != T:
            raise ValueError(f"{name}: has {len(arr)} rows but there are {T} triangles")
    for name, arr in (("vertices", v), ("reflectance", rho), ("emission", le)):
        if not np.all(np.isfinite(arr)):
            bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=1)))
            raise ValueError(f"{name}: contains NaN or inf ({bad} rows)")
    if T and (t.min() < 0 or t.max() >= len(v)):
        raise ValueError(f"triangles: indices out of range 0..{len(v) - 1} "
                         f"(found {int(t.min())}..{int(t.max())})")
    if np.any(rho < 0.0) or np.any(rho > 1.0):
        raise ValueError("reflectance: values must lie in [0, 1] "
                         f"(found {rho.min():.4g}..{rho.max():.4g})")
    if np.any(le < 0.0):
        raise ValueError(f"emission: values must be >= 0 (found {le.min():.4g})")


def _read_display(display_reflectance, T):
    """(T,3) per triangle, or (T,3,3) per corner (textures), in [0, 1]."""
    tail = (3, 3) if np.ndim(display_reflectance) == 3 else (3,)
    rho_d = _as_array("display_reflectance", display_reflectance, tail, np.float64)
    if len(rho_d) != T:
        raise ValueError(f"display_reflectance: has {len(rho_d)} rows but there are {T} triangles")
    if not np.all(np.isfinite(rho_d)) or np.any(rho_d < 0.0) or np.any(rho_d > 1.0):
        raise ValueError("display_reflectance: values must be finite and lie in [0, 1]")
    return rho_d


def _read_corner_normal(corner_normal, T):
    cn = _as_array("corner_normal", corner_normal, (3, 3), np.float64)
    if len(cn) != T:
        raise ValueError(f"corner_normal: has {len(cn)} rows but there are {T} triangles")
    if not np.all(np.isfinite(cn)):
        raise ValueError("corner_normal: contains NaN or inf")
    return cn


def _read_flags(name, value, T, dtype, default):
    """(T,) one value per triangle (``default`` for all when None)."""
    if value is None:
        return np.full(T, default, dtype)
    arr = _as_array(name, value, (), dtype)
    if len(arr) != T:
        raise ValueError(f"{name}: has {len(arr)} entries but there are {T} triangles")
    return arr


def _read_sky(sky):
    sky = np.asarray(sky, np.float64).reshape(3)
    if not np.all(np.isfinite(sky)) or np.any(sky < 0):
        raise ValueError("sky: must be three finite values >= 0")
    return sky


class PatchScene:
    """Triangular diffuse patches in world space.

    Parameters
    ----------
    vertices : (V, 3) float
    triangles : (T, 3) int, indices into ``vertices``; the winding gives the normal
        (counter-clockwise seen from the lit side, as in Blender).
    reflectance : (T, 3) RGB diffuse reflectance (albedo) in [0, 1].
    emission : (T, 3) emitted radiance, >= 0, in Blender's units (an Emission shader
        of strength 1 and white color is 1.0).
    material_index : optional (T,) int; reconstruction keeps corners of different
        materials apart.
    receives : optional (T,) bool; False marks occluder-only patches (they block and
        reflect nothing, and their radiosity is not needed).
    display_reflectance : optional (T, 3), or (T, 3, 3) per corner, what the baked
        colors show (default: ``reflectance``).
    alpha : optional :class:`core.raycast.AlphaCutout`: triangles light passes through
        where their alpha is below 1.
    corner_normal : optional (T, 3, 3) unit shading normal at each corner (Blender's
        corner normals: the vertex normal on smooth faces, the face normal on flat ones),
        which the light at the corners is evaluated for, as Cycles shades them; default
        the face normal.  A corner normal facing away from its face is not used.

    Patches are one-sided: they emit, receive and reflect on the side their normal
    points to; light reaching a back face is absorbed.  Triangles of (numerically)
    zero area are kept in the arrays but excluded from the solve (``valid``).
    Light sources other than emissive patches live in ``lights`` (see the accuracy
    work); ``sky`` is an RGB uniform background radiance for open scenes.
    """

    def __init__(self, vertices, triangles, reflectance, emission, *, material_index=None,
                 receives=None, lights=None, sky=None, two_sided_emission=False,
                 two_sided=False, display_reflectance=None, alpha=None, corner_normal=None,
                 lobe=None, metal=None):
        v = _as_array("vertices", vertices, (3,), np.float64)
        t = _read_triangles(triangles)
        T = len(t)
        rho = _as_array("reflectance", reflectance, (3,), np.float64)
        le = _as_array("emission", emission, (3,), np.float64)
        _check_values(v, t, rho, le)
        self.vertices = v
        self.triangles = t
        self.reflectance = rho
        #: what the baked color shows of the irradiance (L = Le + rho_d E / pi); the solve
        #: and what other surfaces receive use ``reflectance``.  They differ for a glossy
        #: layer: Cycles bakes only the diffuse lobe, but the gloss still lights the room.
        #: (T,3), or (T,3,3) per corner: a texture read at each corner's UV, as Cycles'
        #: bake reads it at each vertex.
        self.display_reflectance = rho if display_reflectance is None else _read_display(display_reflectance, T)
        self.corner_normal = None if corner_normal is None else _read_corner_normal(corner_normal, T)
        #: optional (T, 3): the weight each triangle corner has in its vertex's value (1
        #: for the triangle that stands for a face corner in Cycles' vertex bake, else 0;
        #: set by the Blender export); None: area-weighted (reconstruct._smooth_plan).
        self.corner_weight = None
        #: optional core.textures.ReflectanceGrid: the textures' detail inside their faces
        #: (set by the Blender export), read where a gather ray lands beside its point.
        self.reflectance_grid = None
        #: Cycles' Filter Glossy (Render > Light Paths) the gloss is seen through after a
        #: diffuse bounce (core.gloss.blur_alpha); 0: none (set by the Blender export)
        self.glossy_blur = 0.0
        #: optional (T,3): a Principled BSDF's dielectric layer per triangle -- weight,
        #: roughness, F0 (core.gloss: where the suns' gloss goes); None: none anywhere
        #: ``metal`` (T,3): a metal's color (its share of the reflectance), None: none
        self.lobe = self.metal = None
        if metal is not None:
            mt = np.nan_to_num(_as_array("metal", metal, (3,), np.float64), nan=0.0, posinf=0.0, neginf=0.0)
            if len(mt) != T:
                raise ValueError(f"metal: {len(mt)} rows but there are {T} triangles")
            self.metal = np.clip(mt, 0.0, 1.0) if mt.any() else None
        if lobe is not None:
            lb = np.nan_to_num(_as_array("lobe", lobe, (3,), np.float64), nan=0.0, posinf=0.0, neginf=0.0)
            if len(lb) != T:
                raise ValueError(f"lobe: {len(lb)} rows but there are {T} triangles")
            self.lobe = np.clip(lb, 0.0, 1.0) if (lb[:, 0].any() or self.metal is not None) else None
        self.emission = le
        self.material_index = _read_flags("material_index", material_index, T, np.int64, 0)
        self.receives = _read_flags("receives", receives, T, bool, True)
        self.lights = list(lights) if lights else []
        self.sky = None if sky is None else _read_sky(sky)
        #: emissive triangles also emit from their back (Cycles' emission shader does)
        self.two_sided_emission = bool(two_sided_emission)
        #: surfaces reflect on both sides, as Cycles' diffuse shader does: a triangle whose
        #: back is not buried inside a closed object gets a back patch of its own in the
        #: progressive Monte Carlo solve (else light that reaches a back face is absorbed)
        self.two_sided = bool(two_sided)
        #: alpha cut-outs (:class:`core.raycast.AlphaCutout`) or None: light passes the
        #: transparent parts of those triangles, in every ray query
        if alpha is not None and len(np.asarray(alpha.tested)) != T:
            raise ValueError(f"alpha: {len(alpha.tested)} tested flags but there are {T} triangles")
        self.alpha = alpha
        longest = self._triangle_geometry(v, t)
        self._bounds(v)
        self.tri_epsilon = self._ray_offsets(longest)

    def _triangle_geometry(self, v, t):
        """Corner positions, areas, validity and unit normals of the triangles; returns
        each one's squared longest edge."""
        T = len(t)
        tri = v[t] if T else np.zeros((0, 3, 3))
        self.tri_vertices = tri                       # (T,3,3)
        # Coordinates beyond TRACEABLE_LIMIT (an object scaled by inf, which Blender clamps
        # to the float maximum) overflow float32 ray tracing: such triangles are left out.
        self.traceable = (np.abs(tri).max(axis=(1, 2)) <= TRACEABLE_LIMIT) if T else np.zeros(0, bool)
        with np.errstate(over="ignore", invalid="ignore"):
            e1 = tri[:, 1] - tri[:, 0]
            e2 = tri[:, 2] - tri[:, 0]
            cross = np.cross(e1, e2)
            dbl = np.linalg.norm(cross, axis=1)
            dbl[~self.traceable] = 0.0
            # Degenerate: zero area relative to the triangle's own edge lengths (scale-free).
            longest = np.maximum.reduce([np.einsum("ij,ij->i", e, e) for e in
                                         (e1, e2, tri[:, 2] - tri[:, 1])]) if T else np.zeros(0)
            longest[~self.traceable] = 0.0
        self.area = 0.5 * dbl                          # (T,)
        self.valid = (dbl > 1e-10 * np.maximum(longest, 1e-300)) & self.traceable
        normal = np.zeros_like(cross)
        normal[self.valid] = cross[self.valid] / dbl[self.valid, None]
        self.normal = normal                           # (T,3) unit, zero for degenerate
        return longest

    def _bounds(self, v):
        """Centroids, the bounding box's diagonal and the largest coordinate."""
        with np.errstate(over="ignore", invalid="ignore"):
            self.centroid = self.tri_vertices.mean(axis=1) if len(self.triangles) else np.zeros((0, 3))
            if len(v):
                lo, hi = v.min(axis=0), v.max(axis=0)
                self.diagonal = float(np.linalg.norm(hi - lo))
                self.extent = float(np.abs(v).max())
            else:
                self.diagonal = self.extent = 0.0

    def _ray_offsets(self, longest):
        """(T,) per triangle: the offset that keeps rays leaving it off its own plane (see
        ray_epsilon); 0 for degenerate triangles."""
        T, tri = len(self.triangles), self.tri_vertices
        with np.errstate(over="ignore", invalid="ignore"):
            an = np.abs(self.normal)
            mag = np.einsum("tk,tk->t", np.abs(tri).max(axis=1), an) if T else np.zeros(0)
            size = np.sqrt(longest) if T else np.zeros(0)
            tilt = 1.0 - an.max(axis=1) if T else np.zeros(0)
            typical = float(np.median(size[self.valid])) if self.valid.any() else 0.0
            local = np.minimum(size, _SIZE_CAP * typical)
            eps = _EPS_COORD * mag + _EPS_TILT * tilt * size + _EPS_SIZE * local
        return np.where(self.valid & np.isfinite(eps), eps, 0.0)

    # ------------------------------------------------------------------ info
    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @property
    def n_degenerate(self) -> int:
        return int(np.count_nonzero(~self.valid))

    def emitted_power(self) -> np.ndarray:
        """Emitted power per patch and channel, pi * Le * A (W), zero for degenerate."""
        return np.pi * self.emission * (self.area * self.valid)[:, None]

    def emits(self) -> bool:
        """True when something in the scene emits light."""
        if np.any(self.emitted_power() > 0):
            return True
        if self.sky is not None and np.any(self.sky > 0):
            return True
        return any(light.emits() for light in self.lights)

    def ray_epsilon(self, points=None, normals=None, tris=None):
        """Offset along the normal that keeps ray origins off their own surface.

        Per point (``points`` (M,3), their unit ``normals`` and, when known, the triangle
        ``tris`` (M,) each lies on): about 17 float32 steps (Embree's precision) of the
        point's coordinates and of its triangle's vertices, measured along the normal
        (``sum_k |n_k| |x_k|``: the error that moves a point off its plane -- a flat
        ground 100 km wide is exact in z), plus up to 1e-6 of the triangle's longest edge
        for a face not aligned with an axis (the rounding inside Embree's ray-triangle
        test), plus 2e-6 of that edge (at most 64 times the scene's median edge), so that
        rays from a corner robustly hit the faces meeting there.  Without ``normals``: the point's largest coordinate (an offset within a
        plane, e.g. a corner nudged into its face).  So each point's offset follows its
        own precision: a far or huge object no longer lifts everyone's rays (the old rule,
        2e-6 of the scene's largest coordinate, baked a 2 m room on a 1e6 ground black).
        Without ``tris`` the triangle term is the median of the scene's.

        Without arguments: one value for the whole scene, the largest triangle offset (a
        bound, for tolerances that need one number).
        """
        if points is None:
            return max(float(self.tri_epsilon.max(initial=0.0)), 1e-30)
        X = np.asarray(points, np.float64)
        ax = np.abs(X)
        if normals is None:
            mag = ax.max(axis=1) if len(X) else np.zeros(0)
        else:
            mag = np.einsum("mk,mk->m", ax, np.abs(np.asarray(normals, np.float64)))
        if tris is not None:
            face = self.tri_epsilon[np.asarray(tris, np.int64)]
        else:
            ok = self.tri_epsilon[self.valid]
            face = float(np.median(ok)) if len(ok) else 0.0
        return np.maximum(_EPS_COORD * mag, face) + 1e-30

    def __repr__(self):
        return (f"PatchScene({self.n_triangles} triangles, {self.n_degenerate} degenerate, "
                f"{len(self.lights)} lights)")
