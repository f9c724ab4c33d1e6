"""A Principled BSDF's specular lobe for the sun's light it reflects: where the gloss goes.

The transport reflectance (core.principled) passes a specular layer's reflection on as
if it were diffuse, white, the cosine-weighted mean of its albedo (GLOSS).  For light
that arrives from all around (a room's walls, the sky) that is close; for a sun it is
not: a sunlit floor's gloss leaves toward the mirror direction, up into an open sky,
and the walls beside it see little of it.  Measured with Cycles (a white wall standing
on a sunlit Principled floor, sun overhead, no sky): the add-on's wall was 6 % bright at
roughness 0.65, 9 % at 0.3 and 15 % on a base-0.15 floor; with the lobe below 1.5, 4.4
and 0.9 % off.

So for the suns' light alone, at a surface with a Principled BSDF's dielectric layer:

    L(v) = E_sun * ((rho - g) / pi + w * f(l, v))

``rho`` the transport reflectance, ``g`` the layer's share of it (w x GLOSS), ``w`` the
layer's weight (what metallic, transmission and a coat leave of it) and ``f`` single-
scattering GGX (Trowbridge-Reitz, alpha = roughness^2, height-correlated Smith masking,
exact dielectric Fresnel): its albedo from the normal matches the table Cycles' own bake
gave (core.principled.KEEP) within 0.001 over roughness 0.3-0.9.  The gather's hits
read it toward the ray's origin (:class:`HitLobe`), and the solve shoots the suns'
gloss along the lobe (:func:`shoot`) instead of spreading it: what leaves into the sky
is gone, what meets a wall lights it.  Lamps and the sky keep the diffuse share.

A metal's whole share of the reflectance (m x base) is gloss: the suns' light on it goes
along the same lobe (Fresnel taken as 1: the base color is the metal's F0), and what its
single scattering loses comes back spread, as its further bounces (Kulla-Conty).  A wall
on a sunlit metal floor was 1.37-2.8x Cycles, is 0.6-1.05x (smooth metals come out dark:
the wall's own light, which a near-mirror floor sends back, is spread as all light
between surfaces is).
"""
from __future__ import annotations

import numpy as np

from . import principled as _principled

__all__ = ["Lobe", "HitLobe", "ggx", "shoot", "suns_of", "blur_alpha", "SHOOT_RAYS"]

#: Rays per sunlit glossy patch of the solve's one specular shot.
SHOOT_RAYS = 16
#: Smallest alpha (= roughness^2) taken: a mirror's lobe stays a (narrow) lobe.
_MIN_ALPHA = 2e-3


#: The mean pdf of a cosine-weighted bounce, E[cos] / pi: what Cycles' Filter Glossy
#: weighs after the diffuse bounce off the baked point (:func:`blur_alpha`).
_BOUNCE_PDF = 2.0 / (3.0 * np.pi)


def blur_alpha(blur_glossy):
    """The least alpha a glossy lobe has in Cycles once a path has left a diffuse surface,
    with the scene's Filter Glossy ``blur_glossy`` (Render > Light Paths; 1.0 by default,
    0 off): Cycles raises every microfacet alpha after a bounce of pdf p to
    0.5 sqrt(1 - p / blur_glossy) (``shader_bsdf_blur``), 0.44 after a cosine bounce at the
    default.  Its Diffuse bake sees every floor's gloss so: a mirror floor under an
    overhead sun lit the wall beside it 0.19 in Cycles, 0 with Filter Glossy off (and 0 in
    the add-on before this)."""
    b = float(blur_glossy or 0.0)
    if b <= 0:
        return 0.0
    return 0.5 * float(np.sqrt(max(0.0, 1.0 - _BOUNCE_PDF / b)))


def suns_of(sources):
    """The SunLights among ``sources``."""
    from .lights import SunLight

    return [s for s in sources if isinstance(s, SunLight)]


def _eta(f0):
    s = np.sqrt(np.clip(f0, 0.0, 0.98))
    return (1.0 + s) / (1.0 - s)


def _fresnel(c, eta):
    """Exact unpolarized Fresnel reflectance of a dielectric of index ``eta`` at cosine c."""
    c = np.abs(c)
    g2 = eta * eta - 1.0 + c * c
    g = np.sqrt(np.maximum(g2, 0.0))
    a = (g - c) / np.maximum(g + c, 1e-12)
    b = (c * (g + c) - 1.0) / np.maximum(c * (g - c) + 1.0, 1e-12)
    return np.where(g2 > 0, 0.5 * a * a * (1.0 + b * b), 1.0)


def _smith_lambda(mu, a2):
    mu = np.clip(mu, 1e-6, 1.0)
    return 0.5 * (np.sqrt(1.0 + a2 * (1.0 - mu * mu) / (mu * mu)) - 1.0)


def _dg(cl, cv, ch, a2):
    """(m,) D G2 / (4 n.l n.v): GGX without its Fresnel factor; 0 below the surface."""
    D = a2 / (np.pi * np.square(ch * ch * (a2 - 1.0) + 1.0))
    G = 1.0 / (1.0 + _smith_lambda(cl, a2) + _smith_lambda(cv, a2))
    return np.where((cl > 0) & (cv > 0), D * G / np.maximum(4.0 * cl * cv, 1e-12), 0.0)


def ggx(cl, cv, ch, vh, a2, eta):
    """(m,) the GGX reflection BRDF from the cosines: ``cl`` = n.l, ``cv`` = n.v, ``ch`` =
    n.h, ``vh`` = v.h (h the half vector), ``a2`` = alpha^2, ``eta`` the index.  0 where
    either direction is below the surface."""
    return _fresnel(vh, eta) * _dg(cl, cv, ch, a2)


_A1 = None


def _albedo_one(mu, alpha):
    """(m,) the albedo of D G2 / (4 n.l n.v) for light from cosine ``mu`` (Fresnel 1),
    the single scattering's: a 16 x 16 table over (mu, alpha), by sampling the visible
    normals once (~1 s)."""
    global _A1
    if _A1 is None:
        rng = np.random.default_rng(12345)
        mus = np.linspace(0.02, 1.0, 16)
        als = np.linspace(np.sqrt(_MIN_ALPHA), 1.0, 16)
        M, A = (x.ravel() for x in np.meshgrid(mus, als, indexing="ij"))
        n = 4096
        m, a = np.repeat(M, n), np.repeat(A, n)
        l = np.stack([np.sqrt(1.0 - m * m), np.zeros_like(m), m], axis=1)
        v, _ = _sample_reflections(l, a, rng.random(len(m)), rng.random(len(m)))
        a2 = a * a
        w = (1.0 + _smith_lambda(m, a2)) / (1.0 + _smith_lambda(m, a2) + _smith_lambda(np.clip(v[:, 2], 1e-6, 1.0), a2))
        _A1 = (mus, als, np.where(v[:, 2] > 0, w, 0.0).reshape(-1, n).mean(axis=1).reshape(16, 16))
    mus, als, T = _A1
    return _table(T, mus, als, mu, alpha)


def _albedo_mean(alpha):
    """(m,) the cosine-weighted mean of :func:`_albedo_one` over the light's directions."""
    _albedo_one(1.0, 1.0)
    mus, als, T = _A1
    w = mus * np.gradient(mus)
    mean = (T * w[:, None]).sum(axis=0) / w.sum()
    return np.interp(alpha, als, mean)


def _table(T, mus, als, mu, alpha):
    x = np.clip((np.asarray(mu) - mus[0]) / (mus[1] - mus[0]), 0.0, 14.999)
    y = np.clip((np.asarray(alpha) - als[0]) / (als[1] - als[0]), 0.0, 14.999)
    i, j = x.astype(np.int64), y.astype(np.int64)
    fx, fy = x - i, y - j
    return ((T[i, j] * (1 - fx) + T[i + 1, j] * fx) * (1 - fy)
            + (T[i, j + 1] * (1 - fx) + T[i + 1, j + 1] * fx) * fy)


def _half_cosines(l, v, n):
    """(n.l, n.v, n.h, v.h) of unit (m,3) or (3,) directions."""
    h = l + v                   # (l, v opposite: h = 0; the BRDF is 0 there, n.l or n.v < 0)
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-12)
    dot = lambda a, b: np.sum(a * b, axis=-1)  # noqa: E731
    return dot(n, l), dot(n, v), dot(n, h), dot(v, h)


class Lobe:
    """Per triangle of a scene: the dielectric layer's weight ``w``, ``alpha``, ``a2`` =
    alpha^2, ``eta``, ``g`` its share of the transport reflectance (w x GLOSS), and the
    metal's color ``metal`` (its share).  From ``scene.lobe`` ((T,3): weight, roughness,
    F0; None: no Principled layer) and ``scene.metal`` ((T,3) or None)."""

    def __init__(self, scene):
        lobe = np.asarray(scene.lobe, np.float64)
        self.w = np.clip(lobe[:, 0], 0.0, 1.0)
        rough = np.clip(lobe[:, 1], 0.0, 1.0)
        f0 = np.clip(lobe[:, 2], 0.0, 1.0)
        #: the material's alpha, and the one Cycles' paths see it with (Filter Glossy)
        self.alpha_true = np.maximum(rough * rough, _MIN_ALPHA)
        self.alpha = np.maximum(self.alpha_true, blur_alpha(getattr(scene, "glossy_blur", 0.0)))
        self.a2 = self.alpha ** 2
        self.eta = _eta(f0)
        # (at most the transport reflectance's least channel: what it takes off stays >= 0)
        self.g = np.minimum(self.w * _principled._bilinear_array(_principled.GLOSS, rough, f0),
                            scene.reflectance.min(axis=1))
        #: (T,3) a metal's color: all of its share of the reflectance goes along the lobe
        metal = getattr(scene, "metal", None)
        self.metal = (np.zeros((len(self.w), 3)) if metal is None
                      else np.minimum(np.asarray(metal, np.float64), scene.reflectance - self.g[:, None]))
        self.metal = np.maximum(self.metal, 0.0)
        # What a metal's lobe loses to the visible normals' masking comes back from its
        # microfacets' further bounces (Cycles' multiscatter GGX), spread like light from
        # a rough surface (Kulla-Conty): its color F_avg^2 E / (1 - F_avg (1 - E)), E the
        # mean albedo, F_avg taken as the metal's color -- at the material's own alpha
        # (Cycles sets that energy before Filter Glossy widens the lobe).
        self.metal_ms = None
        if self.metal.any():
            E = _albedo_mean(self.alpha_true)[:, None]
            self.e_mean = E[:, 0]
            self.metal_ms = self.metal ** 2 * E / np.maximum(1.0 - self.metal * (1.0 - E), 1e-6)
        #: (T,3) what the lobes take off the diffuse share: the layer's gloss and the metal
        self.g3 = self.g[:, None] + self.metal
        self.on = ((self.w > 0) & (self.g > 0)) | (self.metal.max(axis=1) > 0)
        self.scene_normal = scene.normal

    @classmethod
    def of(cls, scene):
        """The scene's Lobe, or None (no layer anywhere)."""
        if getattr(scene, "lobe", None) is None:
            return None
        lobe = cls(scene)
        return lobe if lobe.on.any() else None

    def brdf(self, tris, l, v, n):
        """(m,3) w f(l, v) plus the metal's lobe at points of ``tris`` with normal ``n``
        (all unit, (m,3); ``l`` may be one (3,) direction)."""
        cl, cv, ch, vh = _half_cosines(l, v, n)
        a2 = self.a2[tris]
        dg = _dg(cl, cv, ch, a2)
        out = np.repeat((self.w[tris] * _fresnel(vh, self.eta[tris]) * dg)[:, None], 3, axis=1)
        mt = self.metal[tris]
        hot = np.flatnonzero(mt.max(axis=1) > 0)
        if len(hot):
            al, th = self.alpha_true[tris][hot], tris[hot]
            spread = ((1.0 - _albedo_one(np.clip(cl[hot], 0.0, 1.0), al))
                      * (1.0 - _albedo_one(np.clip(cv[hot], 0.0, 1.0), al))
                      / (np.pi * np.maximum(1.0 - self.e_mean[th], 1e-3)))
            spread = np.where((cl[hot] > 0) & (cv[hot] > 0), spread, 0.0)
            out[hot] += mt[hot] * dg[hot][:, None] + self.metal_ms[th] * spread[:, None]
        return out

    def shot_share(self, tris, l):
        """(m,3) the share of the reflectance that one shot along the lobes takes off the
        light from ``l``: the layer's gloss and the metal's, but for the metal's further
        bounces, which stay spread (as the solve spreads light)."""
        out = np.repeat(self.g[tris][:, None], 3, axis=1)
        hot = np.flatnonzero(self.metal[tris].max(axis=1) > 0)
        if len(hot):
            th = tris[hot]
            cl = np.clip(self.scene_normal[th] @ np.asarray(l, np.float64), 0.0, 1.0)
            out[hot] += self.metal[th] - self.metal_ms[th] * (1.0 - _albedo_one(cl, self.alpha_true[th]))[:, None]
        return out


class HitLobe:
    """For corner_gather: the suns' light reflected along the lobe at the gather's hits.
    (Each sun's bubble, ``bubbles``, likewise: the reflected bubble holds (rho - g) / pi
    of it, :meth:`subtract_bubble`.)

    ``suns`` the SunLights, ``tables`` one (T,3,3) per sun: its irradiance at every
    corner (0 where it is not known: those faces keep the diffuse share, and the table
    the gather reads (``reflected``) must hold rho / pi x E there, (rho - g) / pi x E
    where this holds E).  ``lobe``: the scene's :class:`Lobe`."""

    def __init__(self, lobe, suns, tables, bubbles=None):
        self.lobe, self.suns = lobe, list(suns)
        self.tables = [np.asarray(t, np.float32) for t in tables]
        self.to_sun = [-np.asarray(s.direction, np.float64) for s in self.suns]
        #: per sun, (T,3): its light at the face centres less the corners' mean (the
        #: bubble the hits add, 27 u v w), or None
        self.bubbles = None if bubbles is None else [np.asarray(b, np.float32) for b in bubbles]

    def subtract_bubble(self, bubble):
        """``bubble`` (T,3) (the reflected bubble) less the suns' g / pi x their bubble."""
        if self.bubbles is None:
            return bubble
        g = self.lobe.g3 * self.lobe.on[:, None] / np.pi
        return bubble - sum(g * b for b in self.bubbles)

    def subtract(self, reflected):
        """``reflected`` (T,3,3) less the suns' diffuse-spread gloss g / pi x E (in place)."""
        g = (self.lobe.g3 * self.lobe.on[:, None])[:, None, :] / np.pi
        for t in self.tables:
            reflected -= g * t
        np.maximum(reflected, 0.0, out=reflected)
        return reflected

    def rows(self, p2t):
        """Per Embree primitive (+ 1 dummy row 0): (n_prim + 1,) whether its face has a
        lobe and a sun's light, and the suns' (n_prim + 1, 9) corner tables."""
        lit = np.zeros(len(p2t), bool)
        ext = []
        for i, t in enumerate(self.tables):
            tp = t[p2t].reshape(-1, 9)
            if self.bubbles is not None:             # the bubble as a 10th column
                tp = np.hstack([tp, self.bubbles[i][p2t]])
            lit |= tp[:, :9].max(axis=1) > 0
            ext.append(np.vstack([np.zeros((1, tp.shape[1]), np.float32), tp]))
        return np.r_[False, lit & self.lobe.on[p2t]], ext

    def at(self, tris, v, n, E_suns):
        """(m,3) the suns' light the lobe reflects toward ``v`` at points of ``tris`` with
        normal ``n``, each sun's irradiance there ``E_suns`` (list of (m,3))."""
        out = np.zeros((len(tris), 3))
        for l, E in zip(self.to_sun, E_suns):
            out += self.lobe.brdf(tris, l, v, n) * E
        return out


def _frames(n):
    """(m,3,3) rows t, b, n: an orthonormal frame around each unit normal (Duff et al.)."""
    s = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (s + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + s * n[:, 0] ** 2 * a, s * b, -s * n[:, 0]], axis=1)
    bb = np.stack([b, s + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return np.stack([t, bb, n], axis=1)


def _sample_reflections(lloc, alpha, u1, u2):
    """(m,3) reflected directions (local frames, z the normal) and (m,) their weights
    F G2 / G1 for light arriving from ``lloc`` (unit, z > 0): the visible normals of
    GGX sampled (Heitz 2018), so that the weights' mean is the directional albedo."""
    Vh = np.stack([alpha * lloc[:, 0], alpha * lloc[:, 1], lloc[:, 2]], axis=1)
    Vh /= np.linalg.norm(Vh, axis=1, keepdims=True)
    lensq = Vh[:, 0] ** 2 + Vh[:, 1] ** 2
    inv = 1.0 / np.sqrt(np.maximum(lensq, 1e-30))
    T1 = np.where((lensq > 0)[:, None], np.stack([-Vh[:, 1] * inv, Vh[:, 0] * inv, 0 * inv], axis=1),
                  np.array([1.0, 0.0, 0.0]))
    T2 = np.cross(Vh, T1)
    r, phi = np.sqrt(u1), 2.0 * np.pi * u2
    t1, t2 = r * np.cos(phi), r * np.sin(phi)
    s = 0.5 * (1.0 + Vh[:, 2])
    t2 = (1.0 - s) * np.sqrt(np.maximum(1.0 - t1 * t1, 0.0)) + s * t2
    Nh = (t1[:, None] * T1 + t2[:, None] * T2
          + np.sqrt(np.maximum(1.0 - t1 * t1 - t2 * t2, 0.0))[:, None] * Vh)
    h = np.stack([alpha * Nh[:, 0], alpha * Nh[:, 1], np.maximum(Nh[:, 2], 1e-6)], axis=1)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    lh = np.sum(lloc * h, axis=1)
    v = 2.0 * lh[:, None] * h - lloc
    return v, lh


def shoot(scene, caster, lobe, patch_tris, E_suns, suns, seed, rays=SHOOT_RAYS, back_row=None):
    """(N,3) the irradiance the suns' gloss brings to the patches: one shot along each
    sunlit glossy patch's lobe (``E_suns``: each sun's (N_front,3) irradiance on the front
    patches ``patch_tris``).  Rays that leave the scene take their light into the sky.
    A hit on a back counts on its back patch (``back_row`` (N_front,) its row, -1 for
    none), else it is absorbed.  N = N_front + backs."""
    from .direct import patch_points

    n_front = len(patch_tris)
    n_all = n_front if back_row is None else n_front + int((back_row >= 0).sum())
    out = np.zeros((n_all, 3))
    on = lobe.on[patch_tris]
    rng = np.random.default_rng(seed)
    for sun, E in zip(suns, E_suns):
        lit = np.flatnonzero(on & (E.max(axis=1) > 0))
        if not len(lit):
            continue
        tris = patch_tris[lit]
        pts, owner = patch_points(scene, tris, np.full(len(lit), int(rays)), seed=int(rng.integers(1 << 31)))
        t = tris[owner]
        n = scene.normal[t]
        F = _frames(n)
        l = -np.asarray(sun.direction, np.float64)
        lloc = np.einsum("mij,j->mi", F, l)
        ok = lloc[:, 2] > 1e-6
        lloc[:, 2] = np.maximum(lloc[:, 2], 1e-6)
        lloc /= np.linalg.norm(lloc, axis=1, keepdims=True)
        a2 = lobe.a2[t]
        alpha = lobe.alpha[t]
        vloc, lh = _sample_reflections(lloc, alpha, rng.random(len(t)), rng.random(len(t)))
        g2g1 = (1.0 + _smith_lambda(lloc[:, 2], a2)) / (
            1.0 + _smith_lambda(lloc[:, 2], a2) + _smith_lambda(np.clip(vloc[:, 2], 1e-6, 1), a2))
        g2g1 = np.where(ok & (vloc[:, 2] > 0), g2g1, 0.0)
        # (m,3): the layer's F G2 / G1 w; a metal's G2 / G1 x its color
        wgt = (_fresnel(lh, lobe.eta[t]) * g2g1 * lobe.w[t])[:, None] + lobe.metal[t] * g2g1[:, None]
        d = np.einsum("mi,mij->mj", vloc, F)
        org = pts + scene.ray_epsilon(pts, n, t)[:, None] * n
        keep = np.flatnonzero(wgt.max(axis=1) > 0)
        if not len(keep):
            continue
        prim = caster.intersect_prims(org[keep].astype(np.float32), d[keep].astype(np.float32))
        hit = prim >= 0
        # Power: E A w / rays x F G2 / G1 per ray (its mean over the rays: E A w x albedo).
        power = (E[lit][owner[keep]] * wgt[keep] * (scene.area[t[keep]] / rays)[:, None])[hit]
        pr = prim[hit].astype(np.int64)
        facing = np.einsum("ij,ij->i", d[keep][hit], caster.prim_normal[pr])
        row = pr.copy()                                 # Embree's numbering: the front rows
        back = facing >= 0
        if back_row is None:
            row[back] = -1
        else:
            row[back] = back_row[pr[back]]
        good = row >= 0
        for c in range(3):
            out[:, c] += np.bincount(row[good], weights=power[good, c], minlength=n_all)
    return out
