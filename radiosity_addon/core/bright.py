"""Bright faces shot onto the shading points: the final gather's fireflies.

A gather ray that lands on a small, very bright reflector -- the inside of a lamp shade
a few centimetres from its bulb -- carries hundreds of times a typical hit; few rays
find it, and the vertices around it come out speckled (four seeds of an interior
differed by 14 % per vertex, most of it on the walls beside a shaded lamp).  Shooting is
the opposite trade: rays from the bright face in proportion to its power land on the
receivers, and a receiving vertex reads the power that lands on its hat function (the
linear blend weight of its corners on the triangles around it, shrunk by KERNEL_SHRINK
about the vertex) divided by the hat's area.

The two estimates of the light from a bright face are joined per (point, face) with
the balance heuristic, as vertex connection and merging joins a gather with photon
density estimation (Georgiev et al. 2012): the densities of the two over the same
path differ only by a factor, so the weights are constants,

    w_gather = c / (c + s H),      w_shoot = s H / (c + s H),

``c`` the point's gather rays, ``s`` the face's shot rays per unit area and ``H`` the
point's hat area.  Where the shot rays are dense (a small bright face), shooting takes
over; a tiny receiver (a baseboard's edge) that few shot rays find keeps its gather.
The gather's hits on the bright faces are weighted with ``w_gather`` (``_Gather``'s
``bright``), and :meth:`BrightFaces.irradiance` adds the shot part.
"""
from __future__ import annotations

import numpy as np

from .bins import bincount_rows
from .color import luminance
from . import seeds
from .direct import _cosine_directions, readable_blend
from .textures import texture_detail

#: A face side is bright when its reflected radiance is this many times the median of the
#: lit front sides'.
BRIGHT_FACTOR = 16.0
#: Rays shot from the bright faces, in all (at least _MIN_RAYS each): SHOT_RAYS, or
#: SHOT_SHARE of the gather's rays (the points' ``gather_rays``) if that is less, but at
#: least SHOT_MIN_RAYS times the share of the shot power that lands (a coarse floor's few
#: vertices under a bright panel cast few gather rays, and it is there that the shot
#: counts most; the ceiling over the Cornell box's light sends 14 % of its rays into the
#: room).  A fixed million made the 8-quad box's bake 4x longer (0.6 -> 2.8 s) once the
#: ceiling over its light was shot; an eighth of the gather's rays left the interior's
#: lamp shade noisier (its room 5.4 % per vertex against Cycles, the lamp stand 23 %;
#: half of them: 4.8 %, 17.6 %, as with a million).
#: Shared in proportion to power x sqrt(f), f the share of a face's rays that land on a
#: baked face's front, which _PILOT_RAYS rays (in proportion to power) tell first: the
#: ceiling over the Cornell box's light, hung 0.5 mm under it, is bright and nearly all
#: its rays end on the light's back.  (n ~ p sqrt(f) minimizes the shot light's variance,
#: sum p^2 f / n, for the rays.  Cutting the total to SHOT_RAYS sum(p sqrt f) / sum(p)
#: as well made Sponza's gather take more weight from the shot's MIS pair, and its
#: fireflies with it: 8.95 % per vertex against 8.71 %.)
#: The SHOT_SHARE part is in proportion to the bright faces' share b of the light that
#: lands (their landing power over the reflected power of every face side), up to
#: SHOT_FULL_SHARE: where they carry little of the light, the gather alone reads them
#: well, and their shot is time spent on nothing.  The Cornell box's only bright faces
#: are the ceiling over its light (b = 0.04-0.06): shooting 4.4x fewer rays changed its
#: error by 0.02 % and took a fifth off its bake (16 quads: 1.22 -> 0.96 s); the
#: interior's lamp shade (b = 0.12) and the lamp-shade room of
#: tests/test_core_shade.py (b = 0.60) keep their rays.
SHOT_RAYS = 1 << 20
SHOT_SHARE, SHOT_MIN_RAYS = 0.5, 1 << 18
SHOT_FULL_SHARE = 0.25
_PILOT_RAYS = 1 << 15
_MIN_RAYS = 16
#: Light samples for the direct light at the shot rays' origins, in all (an origin is
#: shared by consecutive rays of a face when there are many sources).
SHOT_DIRECT_RAYS = 1 << 20
#: A shot ray counts for a corner on its hat shrunk by a factor q about the vertex (a
#: 1/q-size copy of the face's blend weight, q max(w - (1 - 1/q), 0); its area is the
#: hat's over q^2).  The whole hat reads the mean light over the faces around the
#: vertex: on a coarse wall beside a shaded lamp, across the sharp edge of the shade's
#: light cone (a room corner 0.45 m from the lamp came out 50 % too bright, a vertex in
#: the cone's light 15 % too dark), and under a bright panel 0.4 m over a floor of 1 m
#: cells, across all of the panel's light.  q is at least KERNEL_SHRINK, and large
#: enough that the shrunk hat's size (the square root of its area) is at most
#: KERNEL_REACH times the distance the shot rays came from (their harmonic mean over
#: the hat): the light from a face at distance d changes over about d.  At most
#: KERNEL_MAX_SHRINK; a small kernel catches few rays, and the MIS weights, which
#: follow the kernel's area, then lean on the gather.
KERNEL_SHRINK, KERNEL_REACH, KERNEL_MAX_SHRINK = 2.0, 0.07, 16.0
_CHUNK = 1 << 16


def _uniform_bary(u):
    """(R,3) uniform barycentric points on a triangle from u[:, 0], u[:, 1]."""
    su = np.sqrt(u[:, 0])
    return np.stack([1 - su, su * (1 - u[:, 1]), su * u[:, 1]], axis=1)


class BrightFaces:
    """The bright face sides of a gather pass (chosen once, from the first pass's
    reflected radiance) and the rays shot from them, traced once.

    ``refl`` (T,3,3) the reflected radiance at the fronts' corners; ``refl_back`` (T,3) or
    (T,3,3) the backs' (None: backs absorb); ``sp`` the shading points of the triangles
    ``tris``; ``gather_rays`` (P,) each point's gather rays (``c``).  After
    construction, ``rows`` (n_prim [* 2] + 1,) the shot density ``s`` per row of
    ``_Gather``'s tables (0: not bright) and ``k`` (P,) each point's H / c: the gather's
    weight at a hit on row r from point p is 1 / (1 + rows[r] k[p]).
    """

    def __init__(self, scene, caster, sp, tris, refl, refl_back, gather_rays, seed, meter=None,
                 exclude=None, near_factor=0.0, sources=None, face_light=None, valid=None):
        self.scene, self.caster, self.sp = scene, caster, sp
        # (T,3) bool, the corners the gather's hits may read (None: all): the shot reads a
        # face's corners as those hits do (see _radiance).
        self.valid = None if valid is None else np.asarray(valid, bool)
        self.sources = list(sources or [])
        self.direct_L = None
        p2t = caster.prim_to_tri
        self.n_prim = n_prim = len(p2t)
        two_sided = refl_back is not None
        L = [np.asarray(refl, np.float64)[p2t].mean(axis=1)]
        if two_sided:
            rb = np.asarray(refl_back, np.float64)[p2t]
            L.append(rb.mean(axis=1) if rb.ndim == 3 else rb)
        L = np.vstack(L)                                   # (rows - 1, 3) per side
        if face_light is not None:
            # The faces' own mean light, where their corners miss it (the face a lamp
            # hangs 3 cm under: its hot spot lies between the corners).
            fl = np.asarray(face_light, np.float64)[:len(L)]
            L[:len(fl)] = np.maximum(L[:len(fl)], fl)
        lum = luminance(L)
        area = np.tile(scene.area[p2t], len(L) // max(n_prim, 1))
        # The typical face: the median over the lit fronts (a huge dark ground under a
        # room is one face, and does not make the room's walls bright).
        lit = lum[:n_prim][lum[:n_prim] > 0]
        ref = float(np.median(lit)) if len(lit) else 0.0
        self.near_factor = float(near_factor)
        self.rows = np.zeros(len(L) + 1)
        self._memo = None
        self._alpha = None                 # (_radiance: the alpha under each landed ray's origin)
        self._detail = None               # (the texel detail at the landed rays' origins)
        self.k = np.zeros(len(sp))
        self.entries = np.zeros(0, np.int64)
        self.light_share = 0.0             # the bright faces' share of the landing light
        if ref <= 0 or not np.isfinite(ref) or len(sp) == 0:
            return
        hot = lum > BRIGHT_FACTOR * ref
        if exclude is not None:          # rows whose hits the gather reads otherwise
            hot &= ~np.asarray(exclude, bool)[:len(hot)]
        e = np.flatnonzero(hot)
        if len(e) == 0:
            return
        power = lum[e] * area[e]
        self.where = np.full(scene.n_triangles, -1, np.int64)    # triangle -> index in tris
        self.where[tris] = np.arange(len(tris))
        f = self._landing_share(e, power, seed + seeds.SHADE_BRIGHT_PILOT - seeds.SHADE_BRIGHT)
        ps = power * np.sqrt(f)
        reach = float((power * f).sum() / power.sum())        # the shot power that lands
        # The bright faces' share of the light: their landing power over all sides' power.
        share = float((power * f).sum() / max(float(np.sum(lum * area)), 1e-300))
        self.light_share = share
        total = min(SHOT_RAYS, max(SHOT_MIN_RAYS * reach, SHOT_SHARE * float(np.sum(gather_rays))
                                   * min(1.0, share / SHOT_FULL_SHARE)))
        n = np.maximum(np.ceil(total * ps / ps.sum()), _MIN_RAYS).astype(np.int64)
        self.entries, self.n = e, n
        self.rows[1 + e] = n / area[e]
        # Each point's hat area: a third of each triangle around it (of ``tris``).
        hat = np.bincount(sp.corner, weights=np.repeat(scene.area[tris] / 3.0, 3), minlength=len(sp))
        # Each side's corner luminance: where on the face its rays leave from (see _trace).
        corner_lum = [luminance(np.asarray(refl, np.float64)[p2t])]
        if two_sided:
            rb = np.asarray(refl_back, np.float64)[p2t]
            corner_lum.append(luminance(rb) if rb.ndim == 3 else np.repeat(luminance(rb)[:, None], 3, axis=1))
        self.corner_lum = np.vstack(corner_lum)            # (rows - 1, 3)
        origins = self._trace(seed, meter)
        q = self._shrink(hat)
        if origins is not None:
            self._direct_at_origins(*origins, seed, meter)
        self.hat = hat / q ** 2                       # the shrunk hat's area
        self.k = self.hat / np.maximum(np.asarray(gather_rays, np.float64), 1.0)

    def __bool__(self):
        return len(self.entries) > 0

    def sides(self, n_triangles):
        """((T,) bool, (T,) bool): the triangles whose front, and whose back, is shot."""
        p2t, e = self.caster.prim_to_tri, self.entries
        front = np.zeros(n_triangles, bool)
        back = np.zeros(n_triangles, bool)
        front[p2t[e[e < self.n_prim]]] = True
        back[p2t[e[e >= self.n_prim] - self.n_prim]] = True
        return front, back

    def _landing_share(self, e, power, seed):
        """(len(e),) the share of each face side's cosine rays (from uniform points on it)
        that land on a front of the baked faces, from _PILOT_RAYS rays in proportion to
        ``power`` (at least 4 each); (landed + 1/2) / (rays + 1), so that no side gets 0."""
        scene = self.scene
        m = np.maximum(np.ceil(_PILOT_RAYS * power / power.sum()), 4).astype(np.int64)
        owner = np.repeat(np.arange(len(e)), m)
        u = np.random.default_rng(seed).random((len(owner), 4))
        _, _, d, org, _ = self._starts(e, m, _uniform_bary(u), u[:, 2], u[:, 3])
        prim, _, _ = self.caster.intersect_uv(org.astype(np.float32), d.astype(np.float32))
        hit = np.flatnonzero(prim >= 0)
        t = self.caster.prim_to_tri[prim[hit]]
        ok = (np.einsum("ij,ij->i", d[hit], scene.normal[t]) < 0) & (self.where[t] >= 0)
        landed = np.bincount(owner[hit[ok]], minlength=len(e))
        return (landed + 0.5) / (m + 1.0)

    def _starts(self, e, n, bary, u1, u2):
        """Rays from the face sides ``e``, ``n`` (len(e),) each, consecutive: at the points
        of barycentric ``bary`` (R,3), cosine-weighted by (u1, u2) about the side's normal:
        (P, nrm, d, org, (len(e),3,3) the sides' vertices).  Each face's ray offset is
        taken at its largest vertex (a point's own is at most that), per face, not per ray."""
        scene, n_prim = self.scene, self.n_prim
        tri_e = self.caster.prim_to_tri[e % n_prim]
        nrm_e = scene.normal[tri_e] * np.where(e >= n_prim, -1.0, 1.0)[:, None]
        tv_e = scene.tri_vertices[tri_e]
        P = bary[:, :1] * np.repeat(tv_e[:, 0], n, axis=0)
        P += bary[:, 1:2] * np.repeat(tv_e[:, 1], n, axis=0)
        P += bary[:, 2:] * np.repeat(tv_e[:, 2], n, axis=0)
        nrm = np.repeat(nrm_e, n, axis=0)
        d = _cosine_directions(nrm, u1, u2)
        eps_e = np.max([scene.ray_epsilon(tv_e[:, i], nrm_e, tri_e) for i in range(3)], axis=0)
        org = P + np.repeat(eps_e, n)[:, None] * nrm
        return P, nrm, d, org, tv_e

    def _trace(self, seed, meter):
        """Shoot: per ray its entry (bright face side) and the (point, weight) it lands
        on, weight = blend weight x the shading normal's cosine over the face's.  Returns
        what :meth:`_direct_at_origins` takes after the landings are known (None without
        sources)."""
        caster, e, n = self.caster, self.entries, self.n
        owner = np.repeat(np.arange(len(e)), n)
        R = len(owner)
        sources = self.sources
        # The rays of a face leave from origins shared by g consecutive rays, so that the
        # light samples at the origins stay about SHOT_DIRECT_RAYS in all.
        g = max(1, -(-R * len(sources) // SHOT_DIRECT_RAYS)) if sources else 1
        start = np.cumsum(n) - n
        local = np.arange(R) - start[owner]
        first = start[owner] + (local // g) * g           # each ray's group's first ray
        if meter is not None:
            meter.step("bright faces", R)
        rng = np.random.default_rng(seed)
        u = rng.random((R, 4))
        bary = _uniform_bary(u)
        self.origin_w = np.ones(R)
        if sources:
            bary = self._origins_by_light(bary, owner, rng)
        bary = bary[first]
        if sources:
            self.origin_w = self.origin_w[first]
        P, nrm, d, org, tv_e = self._starts(e, n, bary, u[:, 2], u[:, 3])
        # A ray that lands nearer than its face's size (x the gather's near factor) is a
        # near hit for the gather, which reads the light at such hits itself (NearHits):
        # the shot ray then counts 0, the gather's hit all.
        edge = np.max(np.stack([np.linalg.norm(tv_e[:, (i + 1) % 3] - tv_e[:, i], axis=1)
                                for i in range(3)], axis=1), axis=1)
        near = np.repeat(self.near_factor * edge, n)
        bounds = list(range(0, R, _CHUNK)) + [R]
        chunks = list(zip(bounds[:-1], bounds[1:]))

        def run(k):
            a, b = chunks[k]
            out = self._land(org[a:b], d[a:b], near[a:b])
            out = (out[0] + a,) + out[1:]
            if meter is not None:
                meter.add(b - a)
            return out

        parts = caster.map(run, list(range(len(chunks))))
        self.bary = bary.astype(np.float32)
        self.ray_owner_all = owner
        self.ray = np.concatenate([p[0] for p in parts])
        self.point = np.concatenate([p[1] for p in parts])
        self.blend = np.concatenate([p[2] for p in parts])      # the corner's blend weight
        self.cos_ratio = np.concatenate([p[3] for p in parts])  # shading over face cosine
        self.far = np.concatenate([p[4] for p in parts])
        self.dist = np.concatenate([p[5] for p in parts])       # the ray's length
        # The direct light at the origins: after the shot, at the landed rays' origins.
        tri = np.repeat(caster.prim_to_tri[e % self.n_prim], n)
        return (P, nrm, bary, tri, first) if sources else None

    def _origins_by_light(self, bary, owner, rng):
        """(R,3) barycentric origins drawn half uniformly, half in proportion to the blend
        of the face's corner luminance (a corner's share: Dirichlet(2,1,1) about it), and
        ``origin_w`` 1 / their density against uniform: near a lamp a face's light changes
        several times across it, and the shot power, the light at each origin, varies as
        much from ray to ray; more origins go where it is bright.  (The defensive half
        keeps the weights bounded where the corners miss a hot spot.)"""
        cl = np.repeat(np.maximum(self.corner_lum[self.entries], 0.0), self.n, axis=0)   # (R,3)
        tot = cl.sum(axis=1)
        R = len(owner)
        lin = (rng.random(R) < 0.5) & (tot > 0)
        k = np.flatnonzero(lin)
        if len(k):
            c = (rng.random(len(k))[:, None] * tot[k, None] > np.cumsum(cl[k], axis=1)).sum(axis=1)
            c = np.minimum(c, 2)
            g = rng.exponential(size=(len(k), 3))
            g[np.arange(len(k)), c] += rng.exponential(size=len(k))       # Gamma(2) there
            bary = bary.copy()
            bary[k] = g / g.sum(axis=1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            lin_pdf = np.where(tot > 0, 3.0 * (bary * cl).sum(axis=1) / np.maximum(tot, 1e-300), 1.0)
        self.origin_w = 1.0 / (0.5 + 0.5 * lin_pdf)
        return bary

    def _direct_at_origins(self, P, nrm, bary, tri, first, seed, meter):
        """``direct_L`` (U,3): the reflected radiance of the direct light at the origin
        of each shot ray that landed (``landed``), from light samples there (one per
        source and origin).  The corners' blend misses a lamp's hot spot between them --
        a 2 x 2 panel 3 cm over a point lamp read the floor below it 21 % dark -- where
        the light at the origins does not: the face's shot power is then the light it
        really reflects.  Only the landed rays' origins take samples: most rays of the
        ceiling over the Cornell box's light end on the light's back (the 16-quad box's
        shot took 0.29 of its 1.27 s, half of it there)."""
        from .direct import direct_irradiance
        from .reconstruct import shading_normals

        scene = self.scene
        grp = first[self.landed]                          # each landed ray's origin ray
        orig = np.unique(grp)
        if meter is not None:
            meter.expect_more(len(orig) * len(self.sources))
        to = tri[orig]
        sn = shading_normals(scene, to).reshape(-1, 3, 3)
        Ns = np.einsum("nk,nkc->nc", bary[orig], sn) * np.sign(
            np.einsum("nc,nc->n", nrm[orig], scene.normal[to]))[:, None]
        ln = np.linalg.norm(Ns, axis=1, keepdims=True)
        Ns = np.where(ln > 1e-9, Ns / np.maximum(ln, 1e-30), nrm[orig])
        E = direct_irradiance(scene, self.caster, P[orig], Ns, self.sources, samples=1,
                              seed=seed + seeds.SHADE_BRIGHT_DIRECT - seeds.SHADE_BRIGHT,
                              meter=meter, tris=to, geometric=nrm[orig], offset=nrm[orig])
        self.direct_L = (E * (scene.reflectance[to] / np.pi))[np.searchsorted(orig, grp)]

    def _shrink(self, hat):
        """(P,) each point's kernel shrink q (see KERNEL_SHRINK), and ``weight``: each
        landing's weight on the shrunk hat times the cosine ratio."""
        P = len(hat)
        inv = np.bincount(self.point, weights=self.blend / np.maximum(self.dist, 1e-12), minlength=P)
        wsum = np.bincount(self.point, weights=self.blend, minlength=P)
        d = np.where(inv > 0, wsum / np.maximum(inv, 1e-300), np.inf)     # harmonic mean
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.sqrt(hat) / (KERNEL_REACH * d)
        q = np.clip(np.nan_to_num(q, nan=KERNEL_SHRINK, posinf=KERNEL_MAX_SHRINK),
                    KERNEL_SHRINK, KERNEL_MAX_SHRINK)
        qp = q[self.point]
        w = np.maximum(qp * (self.blend - (1.0 - 1.0 / qp)), 0.0) * self.cos_ratio
        keep = w > 0
        self.ray, self.point, self.far = self.ray[keep], self.point[keep], self.far[keep]
        self.weight = w[keep]
        # The rays that landed on a point, once each, and each landing's index among them.
        self.landed, self.ray_at = np.unique(self.ray, return_inverse=True)
        del self.blend, self.cos_ratio, self.dist
        return q

    def _land(self, org, d, near):
        scene, sp = self.scene, self.sp
        prim, hu, hv = self.caster.intersect_uv(org.astype(np.float32), d.astype(np.float32))
        h = np.flatnonzero(prim >= 0)
        t = self.caster.prim_to_tri[prim[h]]
        cos_f = -np.einsum("ij,ij->i", d[h], scene.normal[t])
        f = self.where[t]
        ok = (cos_f > 0) & (f >= 0)                        # fronts of the baked faces
        h, t, f, cos_f = h[ok], t[ok], f[ok], cos_f[ok]
        dist = np.abs(np.einsum("ij,ij->i", scene.tri_vertices[t, 0] - org[h], scene.normal[t])) / cos_f
        far = np.ones(len(h), bool)
        if self.near_factor > 0:
            far = dist >= near[h]
        bu, bv = hu[h].astype(np.float64), hv[h].astype(np.float64)
        w = np.stack([1 - bu - bv, bu, bv], axis=1)
        pts = sp.corner.reshape(-1, 3)[f]                  # (h, 3)
        cos_s = -np.matmul(sp.N[pts], d[h][:, :, None])[..., 0]
        c = np.maximum(cos_s, 0.0) / cos_f[:, None]
        keep = (w > 0) & (c > 0)
        ray = np.repeat(np.arange(len(org))[h], 3)[keep.ravel()]
        rep = lambda x: np.repeat(x, 3)[keep.ravel()]  # noqa: E731
        return (ray, pts[keep], w[keep], c[keep], rep(far), rep(dist))

    def _radiance(self, refl, refl_back, bubble):
        """(U,3) the reflected radiance at the origins of the shot rays that landed
        (``landed``): the corners' blend (plus the bubble 27 u v w), what a gather ray that
        lands there reads.  (Most of the rays of a ceiling over a panel hung a hair below
        it end on the panel's back: they need none.)  The last call's value is kept: a
        pass asks twice with the same fields (corner_table, irradiance)."""
        key = (refl, refl_back, bubble)        # held, so that no other array takes their ids
        if self._memo is not None and all(a is b for a, b in zip(self._memo[0], key)):
            return self._memo[1]
        p2t, n_prim, e = self.caster.prim_to_tri, self.n_prim, self.entries
        rays = self.landed
        owner = self.ray_owner_all[rays]
        tri = p2t[e % n_prim][owner]
        back = (e >= n_prim)[owner]
        b = self.bary[rays].astype(np.float64)
        f = np.flatnonzero(~back)
        if self.valid is not None:
            # A shot face with a buried corner (the ceiling over a panel hung a hair
            # below it): the blend of its readable corners only, renormalized, as the
            # gather's hits read it (direct._Gather._readable_weights; all buried: all).
            b[f] = readable_blend(b[f], self.valid[tri[f]])
        L = np.zeros((len(owner), 3))
        L[f] = np.einsum("nk,nkc->nc", b[f], np.asarray(refl, np.float64)[tri[f]])
        if bubble is not None:
            L[f] += (27.0 * b[f].prod(axis=1))[:, None] * np.asarray(bubble, np.float64)[tri[f]]
            np.maximum(L[f], 0.0, out=L[f])
        g = np.flatnonzero(back)
        if len(g):
            rb = np.asarray(refl_back, np.float64)[tri[g]]
            L[g] = np.einsum("nk,nkc->nc", b[g], rb) if rb.ndim == 3 else rb
        if self.direct_L is not None:
            L += self.direct_L                    # (aligned with ``landed``)
        if len(f):
            # A ray leaves with the light of the texel under its origin, not of the face's
            # mean reflectance (a floor face's bright strip beside a wall, Cycles).
            if self._detail is None:
                b0 = self.bary[rays[f]].astype(np.float64)
                d = texture_detail(self.scene, tri[f], b0[:, 1], b0[:, 2], exact=True)
                self._detail = False if d is None else d
            if self._detail is not False:
                L[f] *= self._detail
        cut = self.scene.alpha
        if cut is not None and len(owner):
            # A cut-out's origins in its clear texels are not there: the rays leave with
            # the alpha under their origin (the gather's hits, which only land where it is
            # there, read the same on average).  Before, a sunlit leaf quad shot as if
            # whole, with its clear texels' color: a wall beside one was 3x Cycles.
            if self._alpha is None:                  # (only the rays of cut-outs: few)
                t = np.flatnonzero(cut.tested[tri])
                b0 = self.bary[rays[t]].astype(np.float64)
                self._alpha = (t, np.clip(cut.lookup(tri[t], b0[:, 1], b0[:, 2]), 0.0, 1.0)
                               if len(t) else np.zeros(0))
            t, al = self._alpha
            if len(t):
                L[t] *= al[:, None]
        self._memo = (key, L)
        return L

    def irradiance(self, refl, refl_back, merged=True, bubble=None):
        """(P,3) the shot part of the points' irradiance from the bright faces, with their
        reflected radiance of this pass (as for :class:`BrightFaces` itself); with
        ``merged`` False, all of it (no MIS weight)."""
        P = len(self.sp)
        if not self:
            return np.zeros((P, 3))
        p2t, n_prim, e = self.caster.prim_to_tri, self.n_prim, self.entries
        tri = p2t[e % n_prim]
        # Power per ray: pi L A / n (L at its origin, times the origin's weight), split
        # over the corners it lands on by the blend weights.
        L = self._radiance(refl, refl_back, bubble)
        lw = self.landed
        per_ray = L * (self.origin_w[lw] * (np.pi * self.scene.area[tri] / self.n)[self.ray_owner_all[lw]])[:, None]
        owner = self.ray_owner_all[self.ray]
        s = self.rows[1 + e][owner]
        # Merging's weight; 0 for a ray that lands near its face (the gather's near hit).
        ws = np.where(self.far, s * self.k[self.point] / (1.0 + s * self.k[self.point]), 0.0) if merged else 1.0
        E = bincount_rows(self.point, per_ray[self.ray_at] * (self.weight * ws)[:, None], P)
        E /= np.maximum(self.hat, 1e-300)[:, None]
        # No surface receives more than pi times the brightest radiance the shot rays
        # that reach it carry (all of its hemisphere filled with it): a point with a tiny
        # hat (a corner on a 4e-5 m^2 triangle) that one shot ray lands on must not read
        # more.  Per point, over the rays that landed on it: the bound over all the shot
        # rays (the brightest face of the scene) let a corner at the bottom of one of
        # Sponza's arch valleys read 18 where its face's shot light is 0.39 x pi -- one
        # ray on a 1e-3 m^2 shrunk hat -- and the near hits beside it read that.
        if len(L):
            top = np.zeros((P, 3))
            Lr = L[self.ray_at]
            for c in range(3):
                np.maximum.at(top[:, c], self.point, Lr[:, c])
            np.minimum(E, np.pi * top, out=E)
        return E

    def corner_table(self, refl, refl_back, tris, bubble=None):
        """(n_prim, 9) float32: all the shot irradiance / pi at the corners of every Embree
        primitive (0 off the baked faces ``tris``): what a near hit's one more bounce
        reads instead of landing on a bright face (:class:`direct.NearHits`)."""
        T = self.scene.n_triangles
        full = np.zeros((T, 3, 3))
        full[tris] = self.sp.to_corners(self.irradiance(refl, refl_back, merged=False, bubble=bubble) / np.pi)
        return full[self.caster.prim_to_tri].reshape(-1, 9).astype(np.float32)
