"""Direct light at arbitrary receiving points: stratified samples on every source and
shadow rays through Embree.  Used at patch level inside the solve (lights and sky) and at
mesh corners for the final colors (all sources, emissive patches included)."""
from __future__ import annotations

import numpy as np

from . import seeds
from .bins import bincount_rows
from .color import LUMINANCE
from .lights import AreaLight, EmitterLight, SkyLight
from .sampling import R4_STARTS, frames_of, r4_windows, r_sequence
from .textures import texture_detail

__all__ = ["light_sources", "coarse_cause", "direct_irradiance", "patch_points", "points_per_patch", "corner_gather",
           "HitLight", "NearHits"]

_RAYS_PER_CHUNK = 1 << 17
_LUMINANCE = tuple(LUMINANCE.tolist())     # Python floats: float32 stays float32

#: Small batches are still cut into this many chunks (of _MIN_CHUNK_RAYS rays or more),
#: so that a small scene keeps up to 8 cores busy (4 chunks a thread).  A chunk's fixed
#: cost (its NumPy calls, its Embree call, a thread hand-off) is about a millisecond: in
#: chunks of 64 points (4k gather rays) the 16-quad Cornell box's bake spent a third of
#: its time on it (1.0 s; in chunks of 16k rays or more, 0.7 s).
_MIN_CHUNKS = 32
_MIN_CHUNK_RAYS = 1 << 14


def _chunks(M, samples, threads=None):
    """Point ranges of about equal size: at most _RAYS_PER_CHUNK rays each, and at least
    _MIN_CHUNKS (of _MIN_CHUNK_RAYS rays or more).  They depend on ``M`` and ``samples``
    only, never on the thread count (``threads`` is ignored): each chunk draws its own
    random starts, so the chunks fix the sample set and a seed gives the same colors on
    any machine."""
    rays = M * max(int(samples), 1)
    n = max(-(-rays // _RAYS_PER_CHUNK), min(_MIN_CHUNKS, rays // _MIN_CHUNK_RAYS), 1)
    bounds = np.linspace(0, M, n + 1).astype(np.int64)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def light_sources(scene, emitters=True):
    """The scene's sources: its lights, the sky, and (optionally) its emissive patches."""
    out = [light for light in scene.lights if light.emits()]
    if scene.sky is not None and np.any(scene.sky > 0):
        out.append(SkyLight(scene.sky))
    if emitters:
        em = EmitterLight(scene)
        if em.emits():
            out.append(em)
    return out


def coarse_cause(scene):
    """What makes a face too large for the light on it in this scene, in words, from the
    kinds of source it has (for the bake's warning): a lamp beside it, a glowing face,
    sun shadows or the sky's light changing across it."""
    from .lights import AreaLight, PointLight, SunLight
    kinds = []
    lights = [lt for lt in scene.lights if lt.emits()]
    if any(isinstance(lt, (PointLight, AreaLight)) for lt in lights):
        kinds.append("a lamp close to a big face")
    if EmitterLight(scene).emits():
        kinds.append("a glowing face close to a big face")
    if any(isinstance(lt, SunLight) for lt in lights):
        kinds.append("sun shadows crossing big faces")
    if scene.sky is not None and np.any(scene.sky > 0):
        kinds.append("the sky's light changing across big faces")
    return " or ".join(kinds) or "the light changing across big faces"


def direct_irradiance(scene, caster, points, normals, sources, samples=64, seed=0, serial=False,
                      meter=None, adaptive=False, tris=None, geometric=None, offset=None,
                      neighbours=None, lift=None, sky_face=None):
    """(M,3) direct irradiance at ``points`` facing ``normals`` from ``sources``.

    Each point takes ``samples`` stratified samples of every source (consecutive points of
    Roberts' R_4 sequence from a random start per point and source, ``r4_windows``); a
    sample counts when its shadow ray reaches the source.  The sky's cosine-weighted
    directions come from the shared table, turned into each point's frame.  ``serial``:
    all on the calling thread (a caller that is already one of the caster's workers).

    ``adaptive``: each point first takes the first quarter of its samples of a source
    (at least 8; themselves stratified); only a point whose shadow rays disagree there
    (some reach the source, some do not: a penumbra) takes the rest.  A point that sees
    all of a source, or none of it, is done: the cost of a sharp sun shadow is then in its
    edge, not in the lit or shadowed area around it.  ``samples`` may then also be one
    count per point (each a multiple of 4 is best).  ``neighbours`` (K,3): the points of
    each triangle they shade.  With it, a point takes the rest when its *neighbours'*
    first rounds disagree (one of them in a penumbra, or some fully lit and some fully
    shadowed), not its own: a decision made from the point's own samples biased its
    estimate toward half-lit (the penumbra on the short block's top of the Cornell box came
    out 24 % too bright); one made from others' samples leaves it unbiased.
    ``tris`` (M,): the triangle each point lies on, when known (its ray offset).
    ``geometric`` (M,3): the normal of the face each point lies on, when it differs from
    its shading normal: light from below that face counts 0 (Cycles' rule for smooth
    shading: the top corners of a welded, smooth box get no light from under the top).
    ``offset`` (M,3): the normals the shadow rays' origins are moved along (default
    ``geometric``, else ``normals``): the face's own, so that a shading normal leaning
    into a wall does not start the rays behind it.
    ``lift`` (M,3): Cycles' shadow-terminator offset of points inside smooth faces
    (:func:`terminator_lift`), added to a shadow ray's origin by Cycles' share for its
    direction (:func:`_terminator_share`).
    ``sky_face`` (M,3): the face normals below which the *sky* counts 0 (default
    ``geometric``).  Cycles does not sample a uniform World as a light ("Background MIS
    has been disabled", scene/light.cpp, when the World's shader does not vary over
    directions): only its diffuse BSDF's own rays find it, and bsdf_diffuse_sample
    rejects those below the face (dot(Ng, wo) <= 0).  A lamp's light from below the face
    it counts (its light samples' BSDF evaluation does not test the face).
    """
    X = np.asarray(points, np.float64)
    N = np.asarray(normals, np.float64)
    M = len(X)
    E = np.zeros((M, 3))
    if M == 0 or not sources:
        return E
    counts = np.broadcast_to(np.maximum(np.asarray(samples, np.int64), 1), (M,))
    if not adaptive and np.any(counts != counts[0]):
        raise ValueError("per-point sample counts need adaptive=True")
    rays = _ShadowRays(scene, caster, X, N, sources, counts, seed, serial, adaptive, meter, tris,
                       geometric, offset, lift, sky_face)
    ks = list(range(len(rays.chunks)))
    run = (lambda f: [f(0)]) if serial else (lambda f: caster.map(f, ks))
    if adaptive and neighbours is not None and len(neighbours):
        first = run(rays.first_round)
        more = [_penumbra_near(np.concatenate([f[j][1] for f in first]),
                               np.concatenate([f[j][2] for f in first]), neighbours)
                for j in range(len(sources))]
        # Glowing faces and area lamps vary across their area even where nothing
        # shadows them (a big panel right beside the point): every point takes all of
        # their samples, not only those next to a penumbra.
        more = [np.ones(M, bool) if isinstance(src, _WHOLE_SAMPLES) else m
                for src, m in zip(sources, more)]
        rays.more = [m & (counts > rays.first) for m in more]
        rest = run(rays.rest_round)
        for (a, b), f, r in zip(rays.chunks, first, rest):
            for j in range(len(sources)):
                E[a:b] += (f[j][0] + r[j][0]) / r[j][1][:, None]
        return E
    parts = run(rays.chunk)
    for (a, b), part in zip(rays.chunks, parts):
        E[a:b] = part
    return E


#: Sources whose every point takes all its samples (see direct_irradiance's adaptive rule).
_WHOLE_SAMPLES = (EmitterLight, AreaLight)


def _penumbra_near(reached, cast, neighbours):
    """(M,) bool: points next to a penumbra -- one of the other points of a triangle they
    share saw the source in part, or those points disagree (some saw all of it, some
    none).  The point's own samples do not count (that would bias its estimate)."""
    M = len(reached)
    state = np.where(reached <= 0, 0, np.where(reached >= cast, 1, 2))   # none, all, part
    t = np.asarray(neighbours, np.int64)
    flags = np.zeros((M, 3), bool)                   # a neighbour in part / none / all
    for k in range(3):
        for o in ((k + 1) % 3, (k + 2) % 3):
            so = state[t[:, o]]
            for c, code in ((0, 2), (1, 0), (2, 1)):
                np.logical_or.at(flags[:, c], t[:, k][so == code], True)
    return flags[:, 0] | (flags[:, 1] & flags[:, 2])


class _ShadowRays:
    """:func:`direct_irradiance`'s samples, one chunk of points at a time (:meth:`chunk`,
    run on the caster's threads)."""

    def __init__(self, scene, caster, X, N, sources, counts, seed, serial, adaptive, meter, tris,
                 geometric=None, offset=None, lift=None, sky_face=None):
        self.caster, self.X, self.N, self.sources = caster, X, N, sources
        self.G = None if geometric is None else np.asarray(geometric, np.float64)
        self.sky_G = self.G if sky_face is None else np.asarray(sky_face, np.float64)
        self.counts, self.adaptive, self.meter = counts, adaptive, meter
        M = len(X)
        self.S = int(counts.max())
        # Rays leave off the face itself (its geometric normal, when known), as Cycles'.
        self.off = (np.asarray(offset, np.float64) if offset is not None
                    else N if self.G is None else self.G)
        self.eps = scene.ray_epsilon(X, self.off, tris)   # (M,): each point's own precision
        self.lift = None if lift is None else np.asarray(lift, np.float64)
        rng = np.random.default_rng(seed)
        self.chunks = [(0, M)] if serial else _chunks(M, self.S, caster.threads)
        self.starts = [(rng.random(b - a) * R4_STARTS).astype(np.int64)
                       for a, b in self.chunks for _ in sources]
        self.raw = r4_windows(self.S, raw=True)       # (starts, S, 4): the sample points
        self.rows = r4_windows(self.S)                # the same, as [1, b, c, x, y, z]
        # The adaptive first round's count per point (at least 8, a quarter of them).
        self.first = np.maximum(np.minimum(8, counts), counts // 4)
        self.more = None                              # per source: (M,) points taking the rest

    def _faces(self, src, a, b):
        """The face normals of points a..b-1 whose light from below counts 0 for ``src``
        (None: all counts)."""
        G = self.sky_G if isinstance(src, SkyLight) else self.G
        return None if G is None else G[a:b]

    def _chunk_args(self, k):
        (a, b), ns = self.chunks[k], len(self.sources)
        return a, b, self.starts[k * ns:(k + 1) * ns], self._origins(a, b)

    def _origins(self, a, b):
        """(m,3) float32 the shadow rays' origins of points a..b-1, nudged off the surface;
        with ``lift``, (m,9): the origins, the lifts and the offset normals, which
        :meth:`shoot` turns into each ray's origin (the rows stay with their points)."""
        org = (self.X[a:b] + self.eps[a:b, None] * self.off[a:b]).astype(np.float32)
        if self.lift is None:
            return org
        return np.hstack([org, self.lift[a:b].astype(np.float32), self.off[a:b].astype(np.float32)])

    def first_round(self, k):
        """Per source, for the points of chunk ``k``: (sum of contributions (m,3), shadow
        rays that reached it (m,), rays cast (m,)) of the first round."""
        a, b, start_k, org = self._chunk_args(k)
        X, N, ep, first = self.X[a:b], self.N[a:b], self.eps[a:b], self.first[a:b]
        out, rays = [], 0
        for src, start in zip(self.sources, start_k):
            G = self._faces(src, a, b)
            m = b - a
            tot, reached, cast = np.zeros((m, 3)), np.zeros(m), np.zeros(m)
            for f in np.unique(first):
                q = np.flatnonzero(first == f)
                tot[q], reached[q], cast[q] = self.shoot(src, X[q], N[q], start[q], 0, int(f),
                                                         org[q], ep[q], None if G is None else G[q])
            out.append((tot, reached, cast))
            rays += int(cast.sum())
        if self.meter is not None:
            self.meter.add(rays)
        return out

    def rest_round(self, k):
        """Per source, for chunk ``k``: (sum of the rest's contributions (m,3), samples
        used per point (m,)): the rest of each point's samples where ``self.more``."""
        a, b, start_k, org = self._chunk_args(k)
        X, N, ep = self.X[a:b], self.N[a:b], self.eps[a:b]
        n_pt, first = self.counts[a:b], self.first[a:b]
        out, rays = [], 0
        for j, (src, start) in enumerate(zip(self.sources, start_k)):
            G = self._faces(src, a, b)
            more = np.flatnonzero(self.more[j][a:b])
            tot, used = np.zeros((b - a, 3)), first.astype(np.float64)
            for nq in np.unique(n_pt[more]):
                for f in np.unique(first[more][n_pt[more] == nq]):
                    q = more[(n_pt[more] == nq) & (first[more] == f)]
                    tq, _, cq = self.shoot(src, X[q], N[q], start[q], int(f), int(nq), org[q], ep[q],
                                           None if G is None else G[q])
                    tot[q] += tq
                    used[q] = nq
                    rays += int(cq.sum())
            out.append((tot, used))
        if self.meter is not None:
            self.meter.add(rays)
        return out

    def chunk(self, k):
        """(m,3) the direct irradiance at the points of chunk ``k``."""
        (a, b), ns = self.chunks[k], len(self.sources)
        start_k = self.starts[k * ns:(k + 1) * ns]
        X, N, ep = self.X[a:b], self.N[a:b], self.eps[a:b]
        # Shadow-ray origins in float32 (what Embree takes), nudged off the surface.
        org = self._origins(a, b)
        out = np.zeros((b - a, 3))
        rays = 0
        for src, start in zip(self.sources, start_k):
            G = self._faces(src, a, b)
            if self.adaptive:
                e, cast = self._adaptive(src, X, N, start, org, ep, self.counts[a:b], G)
            else:
                tot, _, c = self.shoot(src, X, N, start, 0, self.S, org, ep, G)
                e, cast = tot / self.S, int(c.sum())
            out += e
            rays += cast
        if self.meter is not None:
            self.meter.add(rays)
        return out

    def _adaptive(self, src, X, N, start, org, ep, n_pt, G=None):
        """(m,3) the mean contribution of ``src`` and the rays cast: a first quarter of
        each point's samples (at least 8), the rest only in a penumbra."""
        m = len(X)
        first = np.maximum(np.minimum(8, n_pt), n_pt // 4)
        tot = np.zeros((m, 3))
        reached = np.zeros(m)
        cast = np.zeros(m)
        for f in np.unique(first):              # one call per first-round count
            q = np.flatnonzero(first == f)
            tot[q], reached[q], cast[q] = self.shoot(src, X[q], N[q], start[q], 0, int(f), org[q], ep[q],
                                                     None if G is None else G[q])
        rays = int(cast.sum())
        # A penumbra: some shadow rays reached the source, some did not.
        more = np.flatnonzero((reached > 0) & (reached < cast) & (n_pt > first))
        used = first.astype(np.float64)
        for nq in np.unique(n_pt[more]):
            q = more[n_pt[more] == nq]
            f = int(first[q[0]])
            tq, _, cq = self.shoot(src, X[q], N[q], start[q], f, int(nq), org[q], ep[q],
                                   None if G is None else G[q])
            tot[q] += tq
            used[q] = nq
            rays += int(cq.sum())
        return tot / used[:, None], rays

    def shoot(self, src, Xp, Np, start, lo, hi, org, ep, Gp=None):
        """Samples lo..hi-1 of each point's window (``org`` the nudged origins, ``ep`` the
        offsets, ``Gp`` the face normals or None): (sum of contributions (m,3), shadow
        rays that reached the source (m,), rays cast (m,))."""
        m, n = len(Xp), hi - lo
        if m == 0 or n <= 0:
            return np.zeros((m, 3)), np.zeros(m), np.zeros(m)
        org_all = np.repeat(org, n, axis=0)
        if isinstance(src, SkyLight):
            return self._shoot_sky(src, Np, start, lo, hi, org_all, Gp)
        u = self.raw[start][:, lo:hi].reshape(-1, 4)
        Xr, Nr = np.repeat(Xp, n, axis=0), np.repeat(Np, n, axis=0)
        if hasattr(src, "sample_g"):                # one color: one channel to sum
            d, dist, g, color = src.sample_g(Xr, Nr, u)
            live = g > 0
        else:
            d, dist, contrib = src.sample(Xr, Nr, u)
            live = contrib.max(axis=1) > 0
        org_all = _lifted(org_all, d, Nr)
        if Gp is not None:                          # from below the face: nothing
            live &= np.matmul(d.reshape(m, n, 3), np.asarray(Gp, np.float64)[:, :, None]).ravel() > 0
        live = np.flatnonzero(live)
        cast = np.bincount(live // n, minlength=m)
        out = np.zeros((m, 3))
        if len(live) == 0:
            return out, np.zeros(m), cast
        vis = live[~self._shadowed(Xr[live], d[live], dist[live], org_all[live], ep[live // n])]
        if hasattr(src, "sample_g"):
            out += np.bincount(vis // n, weights=g[vis], minlength=m)[:, None] * color[None, :]
        else:
            out += bincount_rows(vis // n, contrib[vis], m)
        return out, np.bincount(vis // n, minlength=m), cast

    def _shoot_sky(self, src, Np, start, lo, hi, org_all, Gp=None):
        """The sky: cosine-weighted directions in the point's frame; every sample counts
        (but those from below the face, ``Gp``).  From the point itself, without the
        terminator lift: in Cycles a uniform sky is found by the BSDF's rays, which start
        on the face (the lift is the shadow rays')."""
        m, n = len(Np), hi - lo
        d = np.matmul(self.rows[start][:, lo:hi, 3:], frames_of(Np)).reshape(-1, 3)
        org_all = np.ascontiguousarray(org_all[:, :3])
        blocked = self.caster.occluded(org_all, d, np.full(len(d), 1e30), serial=True)
        if Gp is not None:
            blocked |= np.matmul(d.reshape(m, n, 3), np.asarray(Gp, np.float64)[:, :, None]).ravel() <= 0
        vis = n - blocked.reshape(m, n).sum(axis=1)   # a point's samples are consecutive
        out = np.zeros((m, 3))
        out += vis[:, None] * (np.pi * src.radiance)[None, :]
        return out, vis, np.full(m, n)

    def _shadowed(self, Xr, dirs, dl, orgs, ep):
        """(r,) bool: the shadow rays from ``orgs`` toward the samples (direction ``dirs``
        and distance ``dl`` from the surface points ``Xr``; inf: a distant light) that
        something blocks."""
        finite = np.isfinite(dl)
        fin = slice(None) if finite.all() else np.flatnonzero(finite)
        if finite.any():
            # Aim from the nudged origin itself, and stop short of the sample point
            # along that ray.  (Aiming from the surface point and stopping 2 eps short
            # crossed an emitter's plane first when it is seen at a grazing angle --
            # its own triangle then blocked the sample: a lit ceiling beside a glowing
            # panel came out dark.)
            v = Xr[fin] + dirs[fin] * dl[fin, None]
            v -= orgs[fin]
            L = np.maximum(np.sqrt(np.einsum("ij,ij->i", v, v)), 1e-30)
            v /= L[:, None]
            dirs[fin] = v
            dl[fin] = L
        lim = np.where(finite, dl * (1 - 1e-5) - 2 * ep, 1e30)
        return self.caster.occluded(orgs, dirs, np.maximum(lim, 0.0), serial=True)


#: Cycles' "Shadow Terminator > Geometry Offset" (an object setting, 0.1 by default).
TERMINATOR_CUTOFF = 0.1


def _terminator_share(NL, NgL, cutoff=TERMINATOR_CUTOFF):
    """(r,) the share of a point's terminator lift that Cycles adds to a shadow ray's
    origin (``shadow_ray_offset``), from the ray's cosines with the shading normal
    ``NL`` and the face normal ``NgL``: all of it for light below the face, none well
    above it (NgL >= cutoff), a ramp between."""
    NL = np.abs(NL)
    return np.where(NL < cutoff, np.clip(2.0 - (NgL + NL) / cutoff, 0.0, 1.0),
                    np.clip(1.0 - NgL / cutoff, 0.0, 1.0))


def _lifted(org_all, d, Nr):
    """The rays' origins (r,3) from :meth:`_ShadowRays._origins`' rows repeated per ray
    (r,3) or (r,9): with a lift, each origin moved by its direction's share of it."""
    if org_all.shape[1] == 3:
        return org_all
    share = _terminator_share(np.einsum("ij,ij->i", d, Nr), np.einsum("ij,ij->i", d, org_all[:, 6:9]))
    return np.ascontiguousarray(org_all[:, :3] + share[:, None].astype(np.float32) * org_all[:, 3:6])


def _tangent_envelope(V, Nc, P, side):
    """(M,) Cycles' linear envelope of the tangent planes of the vertices ``V`` (M,3,3)
    with normals ``Nc`` at ``P`` (M,3): min over the vertices i of max(side (V_i - P).N_i
    + max(0, max over the others j of side (V_j - V_i).N_i), 0)."""
    out = None
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        Ni = Nc[:, i]
        reach = np.maximum(np.maximum(side * np.einsum("ij,ij->i", V[:, j] - V[:, i], Ni),
                                      side * np.einsum("ij,ij->i", V[:, k] - V[:, i], Ni)), 0.0)
        hi = np.maximum(side * np.einsum("ij,ij->i", V[:, i] - P, Ni) + reach, 0.0)
        out = hi if out is None else np.minimum(out, hi)
    return out


def terminator_lift(scene, tris, P):
    """(M,3) Cycles' shadow-terminator offset at points ``P`` (M,3) inside triangles
    ``tris`` (M,) (``shadow_ray_smooth_surface_offset``, after Hanika 2021): the smooth
    surface that the corner normals describe (a parabola through them, at least the
    vertices' tangent planes' envelope) over the flat face, along the interpolated
    normal; 0 on flat faces and at the vertices (in a concave region too Cycles lifts by
    the tangent planes' envelope).
    Cycles starts the shadow rays of a smooth face from there (by
    :func:`_terminator_share`): a corner a millimetre down the side of a smooth, low-poly
    stand's top edge sees a lamp above it past the edge, from the face itself the lamp is
    behind the top."""
    tris = np.asarray(tris, np.int64)
    P = np.asarray(P, np.float64)
    out = np.zeros((len(tris), 3))
    cn = getattr(scene, "corner_normal", None)
    if cn is None or len(tris) == 0:
        return out
    # Flat faces (every corner normal the face's, to float32 precision) lift by 0: only
    # the smooth ones are computed (the million-triangle atrium: 5.1 -> 2.7 s).
    smooth = _smooth_rows(scene, tris)
    if not smooth.all():
        k = np.flatnonzero(smooth)
        if len(k):
            out[k] = terminator_lift(scene, tris[k], P[k])
        return out
    V = scene.tri_vertices[tris]
    Nc = np.asarray(cn[tris], np.float64)
    Nc = Nc / np.maximum(np.linalg.norm(Nc, axis=2, keepdims=True), 1e-30)
    fn = scene.normal[tris]
    # Barycentric weights (u, v, w) of V0, V1, V2.
    e1, e2, r = V[:, 1] - V[:, 0], V[:, 2] - V[:, 0], P - V[:, 0]
    d11, d12, d22 = (np.einsum("ij,ij->i", a, b) for a, b in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("ij,ij->i", r, e1), np.einsum("ij,ij->i", r, e2)
    den = d11 * d22 - d12 * d12
    ok = den > 0
    den = np.where(ok, den, 1.0)
    v = (d22 * r1 - d12 * r2) / den
    w = (d11 * r2 - d12 * r1) / den
    u = 1.0 - v - w
    n = u[:, None] * Nc[:, 0] + v[:, None] * Nc[:, 1] + w[:, None] * Nc[:, 2]
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)
    N0, N1, N2 = Nc[:, 0], Nc[:, 1], Nc[:, 2]
    V0, V1, V2 = V[:, 0], V[:, 1], V[:, 2]
    a = dot(N2 - N0, V0 - V2)
    b = dot(N2 - N1, V1 - V2)
    c = dot(N1 - N0, V1 - V0)
    h = a * u * (u - 1) + (a + b + c) * u * v + b * v * (v - 1)
    up = dot(n, fn) > 0
    # The local linear envelope of the vertices' tangent planes: above the face where the
    # interpolated normal faces its side, below it where it is flipped.
    env_up, env_dn = (_tangent_envelope(V, Nc, P, side) for side in (1.0, -1.0))
    h = np.where(up, np.maximum(env_up, 0.5 * h), np.minimum(-env_dn, 0.5 * h))
    out = n * np.where(ok, h, 0.0)[:, None]
    return out


def _smooth_rows(scene, tris):
    """(n,) bool: the triangles with a corner normal off their face normal (by more than
    float32 rounding), per triangle of the scene, cached."""
    sm = getattr(scene, "_smooth_tris", None)
    if sm is None:
        cn = np.asarray(scene.corner_normal, np.float64)
        ln = np.maximum(np.linalg.norm(cn, axis=2), 1e-30)
        cos = np.einsum("tkc,tc->tk", cn, scene.normal) / ln
        sm = scene._smooth_tris = (cos < 1.0 - 1e-6).any(axis=1)
    return sm[tris]


def points_per_patch(area, base, reference):
    """Points per patch for patch-level direct light: ``base``, and more on patches
    larger than the median of ``reference`` areas (by the square root of the ratio, at
    most 16x): a big face next to a lamp is otherwise as noisy as its few points."""
    ref = float(np.median(reference)) if len(reference) else 1.0
    r = np.sqrt(np.asarray(area) / max(ref, 1e-300))
    return np.clip(np.rint(base * r), base, 16 * base).astype(np.int64)


def patch_points(scene, patches, per_patch, seed=0):
    """Stratified points on ``patches``, ``per_patch`` each (an int, or one count per
    patch): (points, 3) and the owner of each point."""
    rng = np.random.default_rng(seed)
    P = len(patches)
    counts = np.broadcast_to(np.asarray(per_patch, np.int64), (P,))
    owner = np.repeat(np.arange(P), counts)
    k = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    s = r_sequence(k, rng.random((P, 2))[owner], 2)
    tri = scene.tri_vertices[patches][owner]
    su = np.sqrt(s[:, 0])
    pts = ((1 - su)[:, None] * tri[:, 0] + (su * (1 - s[:, 1]))[:, None] * tri[:, 1]
           + (su * s[:, 1])[:, None] * tri[:, 2])
    return pts, owner


class HitLight:
    """For :func:`corner_gather`: faces whose hits take the direct light at the hit point
    itself (one shadow ray per source) instead of the interpolated corner values.

    ``front`` / ``back`` (T,) bool: the faces (sides); ``indirect`` / ``back_indirect``
    (T,3,3): the reflected radiance of their indirect light per corner, interpolated;
    ``sources``: the lights, sky and emissive faces to sample."""

    def __init__(self, sources, front, indirect, back=None, back_indirect=None):
        self.sources = sources
        self.front = np.asarray(front, bool)
        self.indirect = indirect
        self.back = np.zeros_like(self.front) if back is None else np.asarray(back, bool)
        self.back_indirect = np.zeros_like(indirect) if back_indirect is None else back_indirect


class NearHits:
    """For :func:`corner_gather`: hits nearer to the ray's origin than ``factor`` times the
    longest edge of the face they land on take a local estimate instead of the face's
    interpolated corner values: the direct light at the hit point itself (one shadow ray
    per source in ``sources``: lights, sky and glowing faces) plus one more cosine-weighted
    bounce from there, which reads the interpolated values where it lands.

    Why: the rays of a point in a room's corner, at an object's foot or in a narrow gap
    land on the neighbouring faces right beside it, where those faces' values are a blend
    of corners one face-length away (or of the point's own previous estimate): the light
    there changes faster than a face's blend can follow.  Tracing one bounce further, as
    Cycles does, moves the blend to where it no longer matters (the short-ray rule of
    photon-map final gathering).

    ``sources``: the lights and the sky; ``scene``: its glowing faces, if any, are the
    light half of a MIS pair with the bounce ray (one sample each, power heuristic): a
    hit in the corner beside a glowing wall is then not capped like a light sample alone."""

    def __init__(self, sources, scene=None, factor=1.0):
        self.sources = [s for s in sources if not isinstance(s, EmitterLight)]
        # The uniform sky is read by the bounce ray (it escapes: pi L cos / pdf = L per
        # ray), the other sources by a shadow ray each.
        sky = [s.radiance for s in self.sources if isinstance(s, SkyLight)]
        self.sky = np.sum(sky, axis=0) if sky else None
        self.emitters = None
        if scene is not None:
            em = EmitterLight(scene)
            if em.emits():
                em.mis, em.mis_ratio = True, 1.0
                self.emitters = em
                self.sources.append(em)
        self.shadowed = [s for s in self.sources if not isinstance(s, SkyLight)]
        self.factor = float(factor)


def _cosine_directions(normals, u1, u2):
    """(n,3) cosine-weighted directions about unit ``normals`` from uniform (u1, u2)."""
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    f = frames_of(normals)
    # Row by row (the same bits as an einsum over the (n,3,3) frames, 1.4x faster).
    d = (r * np.cos(phi))[:, None] * f[:, 0]
    d += (r * np.sin(phi))[:, None] * f[:, 1]
    d += np.sqrt(np.maximum(1.0 - u1, 0.0))[:, None] * f[:, 2]
    return d


def readable_blend(w, valid):
    """(n,3) barycentric weights ``w`` over a triangle's readable corners only (``valid``
    (n,3), bool or 0/1), renormalized; rows with no readable corner keep ``w``.  What a hit
    on a face with a buried corner reads (``_Gather``), and the bright faces' shot
    (core.bright)."""
    wv = w * valid
    sw = wv.sum(axis=1)
    ok = sw > 1e-6
    out = np.array(w, copy=True)
    out[ok] = wv[ok] / sw[ok, None]
    return out


def corner_gather(scene, caster, points, normals, reflected=None, emitters=None, samples=256,
                  seed=0, valid_corners=None, back_fraction=False, reflected_back=None,
                  hit_light=None, moments=False, meter=None, tris=None, near=None, geometric=None,
                  reflected_bubble=None, bright=None, open_backs=None, emitted_below=False,
                  groups=None, close_reach=None, escapes=False, lobe=None):
    """Cosine-weighted gather rays from ``points``: (E_emit, E_refl), each (M,3).

    E_refl: the final gather, pi/n * sum of the reflected radiance at the hit points,
    interpolated from ``reflected`` (T,3,3) per-corner values (None: skipped).  E_emit: the emitting patches seen along the
    rays, with the power-heuristic weight that pairs them with the ``emitters`` light
    samples (EmitterLight with ``mis`` set) -- robust both for small lights (found by
    light sampling) and for large emitters next to the point (found by the rays).

    ``valid_corners`` (T,3) bool: corners whose values may be read; a hit blends only
    those (a floor corner that a wall standing on it buries is dark, and would darken
    the lit floor beside the wall).  ``back_fraction``: also return, per point, the
    fraction of its rays that hit the back of a face (1: the point is buried inside a
    closed object).  ``reflected_back`` (T,3,3) per corner or (T,3) per triangle: the
    reflected radiance of the back sides (two-sided scenes; 0 where there is none), which
    a ray that hits the back of a face reads; else a back absorbs.  ``moments``: also
    return, per point, the mean square of the rays' luminance samples of E_refl (for the
    estimate's variance) and the mean of 1 / hit distance over the rays that hit something
    (0 when none does), the last two values returned.  ``meter``: a progress.Meter that
    counts the rays of every finished chunk (and cancels).  ``tris`` (M,): the
    triangle each point lies on, when known (its ray offset).  ``near``: a
    :class:`NearHits` (hits right beside the point take a local estimate).
    ``geometric`` (M,3): each point's face normal, when it differs from its shading
    normal: rays below that face read nothing (as :func:`direct_irradiance` with
    ``geometric``); with ``emitted_below`` the emitters they see still count (the MIS pair
    of :func:`direct_irradiance` without ``geometric``, whose light samples count light
    from below the face: both halves must weigh the same directions, else the result
    depends on their ratio).
    ``reflected_bubble`` (T,3): added to ``reflected``'s blend at a hit, times 27 u v w of
    its barycentric coordinates (the value at the face's centre less its corners' mean).
    ``open_backs`` (T,) bool: backs that are surfaces of their own (two-sided back
    patches): a hit there does not count toward the back fraction.
    ``bright`` (rows, k): hits on the bright faces that are also shot onto the points
    (:mod:`.bright`) count with the gather's MIS weight 1 / (1 + rows[row] k[point]).
    ``groups`` (M,) int, with ``geometric``: points with the same id share their rays (see
    :func:`ray_groups`): one vertex of a smooth, low-poly column is several points, one
    per face plane around it (light from below a face counts 0 for its corners), with
    the same position and shading normal; each keeps the rays above its own plane.
    ``close_reach`` (M,), with ``emitters`` and without ``groups``: also return, last,
    per point the fraction of its rays that meet an emitter nearer than that.
    ``escapes``: also return, last, per point the fraction of its rays that leave the
    scene (above its face, through cut-outs' clear texels): cosine-weighted samples of
    the sky, as the direct light's are.
    ``lobe``: a core.gloss.HitLobe: hits on glossy faces add the suns' light their lobe
    reflects toward the ray's origin (``reflected`` holds only the diffuse share of it).
    """
    X = np.asarray(points, np.float64)
    N = np.asarray(normals, np.float64)
    M = len(X)
    out = [np.zeros((M, 3)), np.zeros((M, 3)), np.zeros(M), np.zeros(M), np.zeros(M), np.zeros(M)]
    if M > 0 and (reflected is not None or emitters is not None):
        plan = None if groups is None or geometric is None else ray_groups(groups, N, geometric)
        if plan is None:
            g = _Gather(scene, caster, X, N, reflected, emitters, max(int(samples), 1), seed,
                        valid_corners, reflected_back, hit_light, moments, meter, tris, near,
                        geometric, reflected_bubble, bright, open_backs, emitted_below)
            g.set_lobe(lobe)
            if close_reach is not None:
                g.close_reach = np.asarray(close_reach, np.float64)
                g.close = np.zeros(M)
            at = slice(None)
        else:
            rep, slot_of, slot_g, off = plan
            gi = slot_of[0]
            if bright is not None:
                ks = np.zeros((len(rep), slot_g.shape[1]))
                ks[gi, slot_of[1]] = np.asarray(bright[1], np.float64)
                bright = (bright[0], ks) + tuple(bright[2:])
            g = _Gather(scene, caster, X[rep], N[rep], reflected, emitters, max(int(samples), 1),
                        seed, valid_corners, reflected_back, hit_light, moments, meter,
                        None if tris is None else np.asarray(tris)[rep], near, slot_g,
                        reflected_bubble, bright, open_backs, emitted_below, offset=off)
            g.set_lobe(lobe)
            at = gi * slot_g.shape[1] + slot_of[1]
        S = g.S
        full = [np.zeros((len(g.X) * S, 3)), np.zeros((len(g.X) * S, 3)), np.zeros(len(g.X) * S),
                np.zeros(len(g.X) * S), np.zeros(len(g.X) * S), np.zeros(len(g.X) * S)]
        for (a, b), parts in zip(g.chunks, caster.map(g.chunk, list(range(len(g.chunks))))):
            for o, p in zip(full, parts):
                o[a * S:b * S] = p
        out = [o[at] for o in full]
        close = getattr(g, "close", None)
    else:
        close = np.zeros(M)
    E_emit, E_refl, back, m2, inv_t, esc = out
    return ((E_emit, E_refl) + ((back,) if back_fraction else ()) + ((m2, inv_t) if moments else ())
            + ((close if close is not None else np.zeros(M),) if close_reach is not None else ())
            + ((esc,) if escapes else ()))


#: Ray groups (:func:`ray_groups`): at most this many points share one set of rays; they
#: share it only if their shading normals agree to this cosine and each one's face lies
#: within acos(_GROUP_MIN_COS) of it (the rays start above every member's plane).
_GROUP_SLOTS = 6
_GROUP_COS_N = 0.9995
_GROUP_MIN_COS = 0.3


def _ranks(gid):
    """(M,) each item's place among those of its group ``gid`` (M,) (0, 1, ... in order)."""
    order = np.argsort(gid, kind="stable")
    rank = np.empty(len(gid), np.int64)
    rank[order] = np.arange(len(gid)) - np.searchsorted(gid[order], gid[order])
    return rank


def ray_groups(groups, N, G):
    """The points that share their gather rays, or None when none do: (rep (Mg,) the point
    whose position, normal and triangle the rays of each group start from, (group, slot)
    (M,) each point's place, (Mg, S, 3) the face normal of each slot (0: empty), (Mg, 3)
    the rays' offset direction: a single point's face normal, or for a group its shading
    normal scaled so that the origin lies an epsilon above every member's plane).

    Points share when ``groups`` gives them the same id, their normals ``N`` agree and
    each member's face normal ``G`` is within reach of the group's normal; the others
    keep rays of their own."""
    groups = np.asarray(groups, np.int64)
    N = np.asarray(N, np.float64)
    G = np.asarray(G, np.float64)
    M = len(groups)
    gid = np.unique(groups, return_inverse=True)[1].ravel()
    if gid.max() + 1 == M:
        return None
    idx = np.arange(M)
    for _ in range(2):
        first = np.full(gid.max() + 1, M)
        np.minimum.at(first, gid, idx)
        r = first[gid]
        ok = ((np.einsum("ij,ij->i", N, N[r]) > _GROUP_COS_N)
              & (np.einsum("ij,ij->i", N[r], G) > _GROUP_MIN_COS)
              & (np.einsum("ij,ij->i", N[r], G[r]) > _GROUP_MIN_COS))
        rank = _ranks(gid)
        alone = ~ok | (rank >= _GROUP_SLOTS)
        if not alone.any():
            break
        gid = np.where(alone, gid.max() + 1 + idx, gid)
        gid = np.unique(gid, return_inverse=True)[1].ravel()
    Mg = int(gid.max()) + 1
    if Mg == M:
        return None
    first = np.full(Mg, M)
    np.minimum.at(first, gid, idx)
    rank = _ranks(gid)
    S = int(rank.max()) + 1
    slot_g = np.zeros((Mg, S, 3), np.float32)
    slot_g[gid, rank] = G
    size = np.bincount(gid, minlength=Mg)
    c = np.full(Mg, np.inf)
    np.minimum.at(c, gid, np.einsum("ij,ij->i", N[first[gid]], G))
    off = np.where((size > 1)[:, None], N[first] / np.maximum(c, _GROUP_MIN_COS)[:, None], G[first])
    return first, (gid, rank), slot_g, off


def _hit_channel(at, tmp, c, rows, w0, bu, bv, bub, bw, q, fixed, qn, near_val, spec=None):
    """Channel ``c`` of the reflected radiance at the hits, into ``at`` (``tmp``: scratch):
    the blend of the hit face's corner values (``rows`` (H, 9), weights ``w0, bu, bv``),
    plus the bubble (``bub`` x ``bw``) and the suns' gloss toward the ray ``spec`` (hits,
    (q,3) values), with the light-at-hit values ``fixed`` at the hits ``q`` and the near
    estimates ``near_val`` at ``qn`` (None: none)."""
    np.multiply(rows[:, c], w0, out=at)
    at += np.multiply(rows[:, 3 + c], bu, out=tmp)
    at += np.multiply(rows[:, 6 + c], bv, out=tmp)
    if bub is not None:
        at += np.multiply(bub[:, c], bw, out=tmp)
        np.maximum(at, 0.0, out=at)
    if spec is not None:
        at[spec[0]] += spec[1][:, c]
    if fixed is not None:
        at[q] = fixed[:, c]
    if qn is not None:
        at[qn] = near_val[:, c]


class _Gather:
    """:func:`corner_gather`'s rays, one chunk of points at a time (:meth:`chunk`, run on
    the caster's threads).  Per Embree primitive (row 0 of each table is the dummy that
    misses and back faces read: zeros, False; the back of primitive k is row 1 + n_prim + k
    in two-sided tables), float32: normals, the 3 corner values as one row of 9, and
    whether it emits (one gather per hit instead of several)."""

    def __init__(self, scene, caster, X, N, reflected, emitters, samples, seed, valid_corners,
                 reflected_back, hit_light, moments, meter, tris, near=None, geometric=None,
                 reflected_bubble=None, bright=None, open_backs=None, emitted_below=False,
                 offset=None):
        self.scene, self.caster, self.X, self.N = scene, caster, X, N
        self.emitted_below = bool(emitted_below)
        self.close_reach = self.close = None       # (corner_gather's close_reach)
        self.open_ext = (None if open_backs is None
                         else np.r_[False, np.asarray(open_backs, bool)[caster.prim_to_tri]])
        self.bright = None
        self.shot_ext = None
        if bright is not None and reflected is not None:
            self.bright = (np.asarray(bright[0], np.float64), np.asarray(bright[1], np.float64))
            if len(bright) > 2 and bright[2] is not None:
                self.shot_ext = np.vstack([np.zeros((1, 9), np.float32), bright[2]])
                self.shot_front = np.asarray(bright[3], bool)        # (T,) the baked faces
        self.emitters, self.samples, self.seed = emitters, samples, seed
        self.moments, self.meter, self.hit_light = moments, meter, hit_light
        self.G = None if geometric is None else np.asarray(geometric, np.float32)
        # (M, S, 3): ray groups (:func:`ray_groups`), each slot a point with its own face.
        self.S = 1 if self.G is None or self.G.ndim == 2 else self.G.shape[1]
        # Rays leave off the face itself (its geometric normal, when known), as Cycles'.
        self.off = (np.asarray(offset, np.float64) if offset is not None
                    else N if geometric is None else np.asarray(geometric, np.float64))
        ln = np.linalg.norm(self.off, axis=1, keepdims=True)
        self.eps = scene.ray_epsilon(X, self.off / np.maximum(ln, 1e-30), tris)   # (M,): each point's own precision
        rng = np.random.default_rng(seed)
        self.chunks = _chunks(len(X), samples, caster.threads)
        self.starts = [(rng.random(b - a) * R4_STARTS).astype(np.int64) for a, b in self.chunks]
        self.rows_w = r4_windows(samples)   # per point: consecutive R_4 points from a random start
        p2t = caster.prim_to_tri
        self.n_prim = len(p2t)
        self.nrm_ext = np.vstack([np.zeros((1, 3), np.float32), caster.prim_normal])
        self.plane_ext = None
        if moments:                       # n . v0 of every primitive's plane
            v0 = scene.tri_vertices[p2t, 0]
            self.plane_ext = np.r_[0.0, np.einsum("ij,ij->i", caster.prim_normal.astype(np.float64), v0)]
        self._reflected_tables(reflected, reflected_back, valid_corners)
        self.bub_ext = None
        if reflected_bubble is not None and self.refl_ext is not None:
            self.bub_ext = np.zeros((len(self.refl_ext), 3), np.float32)
            self.bub_ext[1:1 + self.n_prim] = np.asarray(reflected_bubble, np.float32)[p2t]
        self.emits_ext = None if emitters is None else np.r_[False, emitters.pdf_area[p2t] > 0]
        self._hit_light_tables(hit_light)
        self._near_tables(near)
        self._shading_normal_tables()
        self.lobe = self.lobe_ext = self.sun_ext = None        # (set_lobe)

    def _shading_normal_tables(self):
        """``sn_ext`` (n_prim, 3, 3): each primitive's corner shading normals, where a
        smooth face's differ from its face normal (else None): the light taken at a hit
        (near hits, faces too large for their light) is shaded like Cycles shades it, with
        the normal interpolated across the hit face."""
        self.sn_ext = None
        if self.scene.corner_normal is None or (self.nee_ext is None and self.size_ext is None):
            return
        from .reconstruct import shading_normals

        p2t = self.caster.prim_to_tri
        sn = shading_normals(self.scene, p2t).reshape(-1, 3, 3)
        if np.any(np.einsum("pkc,pc->pk", sn, self.scene.normal[p2t]) < 1 - 1e-6):
            self.sn_ext = sn

    def set_lobe(self, lobe):
        """A core.gloss.HitLobe (or None): ``lobe_ext`` per table row, whether a hit there
        adds the suns' gloss toward the ray (fronts only), ``sun_ext`` each sun's corner
        irradiance per primitive row."""
        self.lobe = lobe
        self.lobe_ext = self.sun_ext = None
        if lobe is None or self.refl_ext is None:
            return
        flag, ext = lobe.rows(self.caster.prim_to_tri)
        if not flag.any():
            return
        if self.two_sided:
            flag = np.r_[flag, np.zeros(self.n_prim, bool)]
        self.lobe_ext, self.sun_ext = flag, ext

    def _lobe_light(self, jh, w0, bu, bv, dh, nh_h):
        """(q, (q,3)): the hits (of ``jh``, rows) on glossy, sunlit faces and the suns'
        light their lobe reflects toward the ray (``dh`` the rays' directions, ``nh_h`` the
        hit faces' normals), the suns' irradiance blended from the corners like the rest."""
        ql = np.flatnonzero(np.take(self.lobe_ext, jh, mode="clip"))
        if not len(ql):
            return None
        jl = jh[ql]
        wl = np.stack([w0[ql], bu[ql], bv[ql]], axis=1).astype(np.float64)
        E = []
        for t in self.sun_ext:
            rows = np.take(t, jl, axis=0).astype(np.float64)
            e = np.einsum("hk,hkc->hc", wl, rows[:, :9].reshape(-1, 3, 3))
            if rows.shape[1] > 9:                          # the bubble, 27 u v w
                e = np.maximum(e + rows[:, 9:] * (27.0 * wl[:, 0] * wl[:, 1] * wl[:, 2])[:, None], 0.0)
            E.append(e)
        tri = self.caster.prim_to_tri[jl - 1]
        return ql, self.lobe.at(tri, -dh[ql].astype(np.float64), nh_h[ql].astype(np.float64), E)

    def _hit_normals(self, prim_q, uq, vq, face_n):
        """(q,3) the shading normal at the hits (``face_n``: their face normal, turned to
        the side hit): interpolated from the corners on smooth faces, else ``face_n``."""
        if self.sn_ext is None:
            return face_n
        c = self.sn_ext[prim_q]
        n = ((1 - uq - vq)[:, None] * c[:, 0] + uq[:, None] * c[:, 1] + vq[:, None] * c[:, 2])
        n *= np.sign(np.einsum("ij,ij->i", n, face_n))[:, None]        # the side hit
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        return np.where(ln > 1e-9, n / np.maximum(ln, 1e-30), face_n)

    def _reflected_tables(self, reflected, reflected_back, valid_corners):
        """``refl_ext`` the corner values (fronts, then backs if two-sided); ``valid_ext``
        and ``partial_ext`` the readable corners and the rows with an unreadable one."""
        p2t, n_prim = self.caster.prim_to_tri, self.n_prim
        self.refl_ext = (None if reflected is None else np.vstack([
            np.zeros((1, 9), np.float32), np.asarray(reflected, np.float32)[p2t].reshape(-1, 9)]))
        self.two_sided = two_sided = reflected_back is not None and self.refl_ext is not None
        if two_sided:
            rb = np.asarray(reflected_back, np.float32)[p2t]
            self.refl_ext = np.vstack([self.refl_ext,
                                       np.tile(rb, (1, 3)) if rb.ndim == 2 else rb.reshape(-1, 9)])
        self.valid_ext = (None if valid_corners is None or self.refl_ext is None else np.vstack([
            np.ones((1, 3), np.float32), np.asarray(valid_corners, np.float32)[p2t]]
            + ([np.ones((n_prim, 3), np.float32)] if two_sided else [])))
        self.partial_ext = None if self.valid_ext is None else self.valid_ext.min(axis=1) < 1

    def _hit_light_tables(self, hit_light):
        """Next-event estimation at the hits on chosen faces (HitLight), per table row:
        ``nee_ext`` (None if no face), ``ind_ext`` the indirect part, ``rho_ext``."""
        self.nee_ext = self.ind_ext = self.rho_ext = None
        if hit_light is None or self.refl_ext is None:
            return
        p2t, two_sided = self.caster.prim_to_tri, self.two_sided
        sides = 2 if two_sided else 1
        nee_ext = np.r_[False, hit_light.front[p2t],
                        hit_light.back[p2t] if two_sided else np.zeros(0, bool)]
        ind_rows = [np.asarray(hit_light.indirect, np.float32)[p2t].reshape(-1, 9)]
        if two_sided:
            ind_rows.append(np.asarray(hit_light.back_indirect, np.float32)[p2t].reshape(-1, 9))
        self.ind_ext = np.vstack([np.zeros((1, 9), np.float32)] + ind_rows)
        self.rho_ext = np.vstack([np.zeros((1, 3))] + [self.scene.reflectance[p2t] / np.pi] * sides)
        self.nee_ext = nee_ext if nee_ext.any() else None

    def _near_tables(self, near):
        """For :class:`NearHits`, per table row: ``size_ext`` the distance under which a
        hit is near (factor x the face's longest edge), ``rho_near`` its reflectance."""
        self.near = near
        self.size_ext = self.rho_near = None
        if near is None or self.refl_ext is None:
            return
        p2t, two_sided = self.caster.prim_to_tri, self.two_sided
        tv = self.scene.tri_vertices[p2t]
        edge = near.factor * np.max(np.stack([np.linalg.norm(tv[:, (i + 1) % 3] - tv[:, i], axis=1)
                                              for i in range(3)], axis=1), axis=1)
        self.size_ext = np.r_[0.0, edge, edge if two_sided else np.zeros(0)]
        self.near_emits_ext = (None if near.emitters is None
                               else np.r_[False, near.emitters.pdf_area[p2t] > 0])
        self.rho_near = np.vstack([np.zeros((1, 3))] + [self.scene.reflectance[p2t]] * (2 if two_sided else 1))
        if self.plane_ext is None:
            self.plane_ext = np.r_[0.0, np.einsum("ij,ij->i", self.caster.prim_normal.astype(np.float64),
                                                  tv[:, 0])]

    def chunk(self, k):
        """Chunk ``k``'s (E_emit, E_refl, back fraction, luminance mean square, mean 1 /
        hit distance)."""
        (a, b), start, samples = self.chunks[k], self.starts[k], self.samples
        m = b - a
        N = self.N[a:b]
        d = np.matmul(self.rows_w[start][..., 3:], frames_of(N)).reshape(-1, 3)
        org = np.repeat((self.X[a:b] + self.eps[a:b, None] * self.off[a:b]).astype(np.float32),
                        samples, axis=0)
        prim, hu, hv = self.caster.intersect_uv(org, d)
        prim_e = prim
        miss = prim < 0
        mask = None                                       # (rays, S): rays above each slot's face
        if self.S > 1:                                    # (a batched matmul: 10x an einsum)
            mask = np.matmul(d.reshape(m, samples, 3), self.G[a:b].transpose(0, 2, 1)).reshape(-1, self.S) > 0
        elif self.G is not None:                          # rays below the face: nothing
            above = np.matmul(d.reshape(m, samples, 3), self.G[a:b][:, :, None]).ravel() > 0
            prim = np.where(above, prim, -1)
            miss &= above
        # Embree's numbering + 1: row 0 is a miss, with normal 0 (so it is no front hit).
        j = prim.astype(np.int64)
        j += 1
        nh = np.take(self.nrm_ext, j, axis=0, mode="clip")
        cos_y_all = d[:, 0] * nh[:, 0]                    # (component-wise: faster than einsum)
        cos_y_all += d[:, 1] * nh[:, 1]
        cos_y_all += d[:, 2] * nh[:, 2]
        np.negative(cos_y_all, out=cos_y_all)
        front = cos_y_all > 0                             # back faces absorb
        S = self.S
        out_e = np.zeros((m * S, 3))
        out_r = np.zeros((m * S, 3))
        out_m2 = out_inv_t = 0.0
        if self.moments:
            out_inv_t = self._mean_inverse_distance(
                prim if mask is None else np.where(mask.any(axis=1), prim, -1), j, nh, org, cos_y_all, m)
            if S > 1:
                out_inv_t = np.repeat(out_inv_t, S)
        if self.refl_ext is not None:
            out_r, out_m2 = self._reflected(k, prim, j, hu, hv, front, m, org, nh, cos_y_all, mask, d=d)
        if self.emitters is not None:
            if mask is not None:
                em_mask = (np.repeat(np.abs(self.G[a:b]).sum(axis=2) > 0, samples, axis=0)
                           if self.emitted_below else mask)
                out_e = self._emitted(prim, j, d, org, cos_y_all, front, N, m, em_mask)
            elif self.emitted_below and prim_e is not prim:
                # The emitters below the face count too (see corner_gather).
                je = prim_e.astype(np.int64) + 1
                nh_e = np.take(self.nrm_ext, je, axis=0, mode="clip")
                cy_e = -np.einsum("ij,ij->i", d, nh_e)
                out_e = self._emitted(prim_e, je, d, org, cy_e, cy_e > 0, N, m, a=a)
            else:
                out_e = self._emitted(prim, j, d, org, cos_y_all, front, N, m, a=a)
        hit_back = (prim >= 0) & ~front
        if self.open_ext is not None:                     # a back patch is a surface
            hit_back &= ~np.take(self.open_ext, j, mode="clip")
        if mask is not None:
            n_back = (hit_back[:, None] & mask).reshape(m, samples, S).sum(axis=1).ravel() / samples
            n_esc = (miss[:, None] & mask).reshape(m, samples, S).sum(axis=1).ravel() / samples
        else:
            n_back = hit_back.reshape(m, samples).sum(axis=1) / samples
            n_esc = miss.reshape(m, samples).sum(axis=1) / samples
        if self.meter is not None:
            self.meter.add(len(d))
        return (out_e * (np.pi / samples), out_r * (np.pi / samples), n_back, out_m2, out_inv_t,
                n_esc)

    def _mean_inverse_distance(self, prim, j, nh, org, cos_y_all, m):
        """(m,) the mean 1 / hit distance of the hits (fronts and backs), from the hit
        triangle's plane |n.o - n.v0| / |cos_y|: their harmonic mean tells how near other
        surfaces are."""
        hf = np.flatnonzero(prim >= 0)
        jf = j[hf]
        no = np.abs((nh[hf] * org[hf]).sum(axis=1) - np.take(self.plane_ext, jf, mode="clip"))
        inv_t = np.abs(cos_y_all[hf]) / np.maximum(no, 1e-30)
        return (np.bincount(hf // self.samples, weights=inv_t, minlength=m)
                / np.maximum(np.bincount(hf // self.samples, minlength=m), 1))

    def _reflected(self, k, prim, j, hu, hv, front, m, org, nh, cos_y_all, mask=None, d=None):
        """(m,3) the sum of the reflected radiance the rays read at their hits, and (m,)
        the mean square of its luminance (x pi^2 / n; 0 without moments).  A barycentric
        blend of the hit triangle's corner values (smooth where the patch solution is
        smooth), one channel at a time on 1-D arrays (a (H,3) blend runs NumPy's inner
        loop over 3 elements: 2.5x slower).  ``mask`` (rays, S): ray groups, (m S, 3) and
        (m S,), each hit counted for the slots whose face it lies above."""
        samples, moments = self.samples, self.moments
        if self.two_sided:                                # backs read their back row
            h = np.flatnonzero(prim >= 0)
            jh = j[h]
            jh[~front[h]] += self.n_prim
        else:
            h = np.flatnonzero(front)
            jh = j[h]
        rows = np.take(self.refl_ext, jh, axis=0, mode="clip")          # (H, 9)
        bu, bv = hu[h], hv[h]
        w0 = np.subtract(1.0, bu, dtype=np.float32)
        w0 -= bv
        if self.valid_ext is not None:
            self._readable_weights(jh, w0, bu, bv)
        ih = h // samples                                 # a point's rays are consecutive
        spec = (None if self.lobe_ext is None or d is None or not len(h)
                else self._lobe_light(jh, w0, bu, bv, d[h], nh[h]))
        q = None if self.nee_ext is None else np.flatnonzero(np.take(self.nee_ext, jh, mode="clip"))
        qn = fixed = near_val = None
        if self.size_ext is not None and len(h):
            # Hits right beside the point (nearer than their face's size): a local estimate.
            dist = (np.abs((nh[h] * org[h]).sum(axis=1) - np.take(self.plane_ext, j[h], mode="clip"))
                    / np.maximum(np.abs(cos_y_all[h]), 1e-12))
            qn = np.flatnonzero(dist < np.take(self.size_ext, jh, mode="clip"))
            if len(qn):
                near_val = self._near_values(k, prim, hu, hv, h[qn], jh[qn],
                                             None if d is None else d[h[qn]])
                if q is not None and len(q):      # (the near estimate has the light at the hit)
                    q = np.setdiff1d(q, qn, assume_unique=True)
            else:
                qn = None
        if q is not None and len(q):
            fixed = self._light_at_hits(k, prim, hu, hv, h[q], jh[q], w0[q], bu[q], bv[q],
                                        None if d is None else d[h[q]])
        bub = bw = None
        if self.bub_ext is not None:
            bub = np.take(self.bub_ext, jh, axis=0, mode="clip")
            bw = 27.0 * w0 * bu * bv
        qb = wb = None
        if self.bright is not None and len(h):
            s = np.take(self.bright[0], jh, mode="clip")
            qb = np.flatnonzero(s > 0)
            kb = self.bright[1][self.chunks[k][0] + ih[qb]]          # (Q,) or (Q, S): per slot
            sb = s[qb] if kb.ndim == 1 else s[qb][:, None]
            wb = (1.0 / (1.0 + sb * kb)).astype(np.float32)
        if qb is not None and qn is not None and len(qb):
            is_near = np.zeros(len(h), bool)
            is_near[qn] = True
            wb[is_near[qb]] = 1.0
        if mask is not None:
            return self._reflected_slots(h, ih, mask, rows, w0, bu, bv, bub, bw, q, fixed, qn,
                                         near_val, qb, wb, m, spec)
        out_r = np.zeros((m, 3))
        at = np.empty(len(h), np.float32)
        tmp = np.empty(len(h), np.float32)
        lum = np.zeros(len(h), np.float32) if moments else None
        for c in range(3):
            _hit_channel(at, tmp, c, rows, w0, bu, bv, bub, bw, q, fixed, qn, near_val, spec)
            if qb is not None and len(qb):
                at[qb] *= wb                    # (near hits: all the gather's, wb = 1)
            out_r[:, c] = np.bincount(ih, weights=at, minlength=m)
            if moments:
                lum += _LUMINANCE[c] * at
        if not moments:
            return out_r, 0.0
        return out_r, np.bincount(ih, weights=np.square(lum, out=lum), minlength=m) * (np.pi ** 2 / samples)

    def _reflected_slots(self, h, ih, mask, rows, w0, bu, bv, bub, bw, q, fixed, qn,
                         near_val, qb, wb, m, spec=None):
        """:meth:`_reflected` for ray groups: each hit's value once, summed into every slot
        whose face it lies above (the bright faces' MIS weight per slot: each point has
        its own)."""
        S, moments = self.S, self.moments
        ph, ps = np.nonzero(mask[h])
        pbin = ih[ph] * S + ps
        wpair = None
        if qb is not None and len(qb):
            wfull = np.ones((len(h), S), np.float32)
            wfull[qb] = wb
            wpair = wfull[ph, ps]
        out_r = np.zeros((m * S, 3))
        at = np.empty(len(h), np.float32)
        tmp = np.empty(len(h), np.float32)
        lum = np.zeros(len(h), np.float32) if moments else None
        for c in range(3):
            _hit_channel(at, tmp, c, rows, w0, bu, bv, bub, bw, q, fixed, qn, near_val, spec)
            vals = at[ph] if wpair is None else at[ph] * wpair
            out_r[:, c] = np.bincount(pbin, weights=vals, minlength=m * S)
            if moments:
                lum += _LUMINANCE[c] * at
        if not moments:
            return out_r, 0.0
        lp = lum[ph] if wpair is None else lum[ph] * wpair
        return out_r, np.bincount(pbin, weights=np.square(lp), minlength=m * S) * (np.pi ** 2 / self.samples)

    def _readable_weights(self, jh, w0, bu, bv):
        """Hits on a buried corner's triangle blend only the readable corners:
        renormalized barycentric weights (``w0``, ``bu``, ``bv`` changed in place)."""
        q = np.flatnonzero(np.take(self.partial_ext, jh, mode="clip"))
        if len(q) == 0:
            return
        wq = readable_blend(np.stack([w0[q], bu[q], bv[q]], axis=1), np.take(self.valid_ext, jh[q], axis=0))
        w0[q], bu[q], bv[q] = wq[:, 0], wq[:, 1], wq[:, 2]

    def _light_at_hits(self, k, prim, hu, hv, hq, jq, w0, bu, bv, dq=None):
        """(q,3) the reflected radiance at the hits ``hq`` (rows ``jq``) on faces whose
        corners miss their light (a big face next to a lamp): the direct light at the hit
        point itself (one shadow ray per source), plus the interpolated indirect."""
        scene = self.scene
        tq = self.caster.prim_to_tri[prim[hq]]
        uq, vq = hu[hq].astype(np.float64), hv[hq].astype(np.float64)
        tv = scene.tri_vertices[tq]
        P = (1 - uq - vq)[:, None] * tv[:, 0] + uq[:, None] * tv[:, 1] + vq[:, None] * tv[:, 2]
        side = np.where(jq > self.n_prim, -1.0, 1.0)
        fq = scene.normal[tq] * side[:, None]
        sq = self._hit_normals(prim[hq], uq, vq, fq)
        # The suns apart where their gloss goes along the lobe (core.gloss).
        suns = [] if self.lobe_ext is None or dq is None else self.lobe.suns
        rest = [s for s in self.hit_light.sources if not any(s is u for u in suns)]
        kw = dict(samples=1, serial=True, tris=tq, geometric=None if self.sn_ext is None else fq)
        Eq = (direct_irradiance(scene, self.caster, P, sq, rest,
                                seed=self.seed + seeds.HIT_LIGHT_CHUNK * k + 1, **kw)
              if rest else np.zeros((len(hq), 3)))
        ind = np.take(self.ind_ext, jq, axis=0)
        wq3 = np.stack([w0, bu, bv], axis=1).astype(np.float64)
        rho_pi = np.take(self.rho_ext, jq, axis=0)
        out = rho_pi * Eq + np.einsum("qk,qkc->qc", wq3, ind.reshape(-1, 3, 3))
        if suns:
            Es = [direct_irradiance(scene, self.caster, P, sq, [sun],
                                    seed=self.seed + seeds.HIT_LIGHT_CHUNK * k + seeds.NEAR_SUN + 7919 * (i + 1), **kw)
                  for i, sun in enumerate(suns)]
            out += self._lobe_at_hits(tq, jq, rho_pi * np.pi, dq, sq, Es)
        detail = texture_detail(scene, tq, uq, vq, exact=True)        # the texel where it lands
        return out if detail is None else out * detail

    def _lobe_at_hits(self, tq, jq, rho, dq, sq, Es):
        """(q,3) the suns' light ``Es`` reflected toward the rays ``dq`` at hits on faces
        ``tq`` (rows ``jq``, reflectance ``rho``, shading normals ``sq``): the diffuse share
        (rho - g) / pi, and on the fronts of glossy faces the lobe's."""
        lobe = self.lobe.lobe
        on = ((jq <= self.n_prim) & lobe.on[tq])[:, None]
        diffuse = np.maximum(rho - np.where(on, lobe.g3[tq], 0.0), 0.0) / np.pi
        v = -np.asarray(dq, np.float64)
        return np.sum([diffuse * E + np.where(on, lobe.brdf(tq, l, v, sq), 0.0) * E
                       for l, E in zip(self.lobe.to_sun, Es)], axis=0)

    def _near_values(self, k, prim, hu, hv, hq, jq, dq=None):
        """(q,3) the reflected radiance at the near hits ``hq`` (table rows ``jq``): the
        direct light at the hit point (one shadow ray per source) plus one more cosine
        bounce from there that reads the table where it lands, times the reflectance of
        the texel the hit lands on (``texture_detail(exact=True)``: a wall's top beside a
        big roof face sees a strip a few centimetres wide along the roof's edge, which the
        texture grid's cells, a quarter of the face across, average away; Sponza 8.8 ->
        7.3 %.  Only the hits nearer than a quarter of the face read texels, the others
        their cell's mean: 7.44 % against 7.04 % at seed 0, for 30 % fewer reads)."""
        scene, caster = self.scene, self.caster
        tq = caster.prim_to_tri[prim[hq]]
        uq, vq = hu[hq].astype(np.float64), hv[hq].astype(np.float64)
        tv = scene.tri_vertices[tq]
        P = (1 - uq - vq)[:, None] * tv[:, 0] + uq[:, None] * tv[:, 1] + vq[:, None] * tv[:, 2]
        nq = scene.normal[tq] * np.where(jq > self.n_prim, -1.0, 1.0)[:, None]
        sq = self._hit_normals(prim[hq], uq, vq, nq)
        smooth = self.sn_ext is not None
        # The suns apart where their gloss goes along the lobe (core.gloss).
        suns = [] if self.lobe_ext is None or dq is None else self.lobe.suns
        shadowed = [s for s in self.near.shadowed if not any(s is u for u in suns)]
        kw = dict(samples=1, serial=True, tris=tq, geometric=nq if smooth else None)
        Ed = (direct_irradiance(scene, caster, P, sq, shadowed,
                                seed=self.seed + seeds.HIT_LIGHT_CHUNK * k + seeds.NEAR_LIGHT, **kw)
              if shadowed else np.zeros((len(hq), 3)))
        Es = [direct_irradiance(scene, caster, P, sq, [sun],
                                seed=self.seed + seeds.HIT_LIGHT_CHUNK * k + seeds.NEAR_SUN + 7919 * i, **kw)
              for i, sun in enumerate(suns)]
        rng = np.random.default_rng(self.seed + seeds.HIT_LIGHT_CHUNK * k + seeds.NEAR_BOUNCE)
        d2 = _cosine_directions(sq, rng.random(len(hq)), rng.random(len(hq)))
        o2 = P + scene.ray_epsilon(P, nq, tq)[:, None] * nq
        prim2, u2, v2 = caster.intersect_uv(o2.astype(np.float32), d2.astype(np.float32))
        escaped = prim2 < 0
        if smooth:                               # bounces below the hit face: nothing
            above = np.einsum("ij,ij->i", d2, nq) > 0
            prim2 = np.where(above, prim2, -1)
            escaped &= above
        j2 = prim2.astype(np.int64) + 1
        cos2 = -(d2 * np.take(self.nrm_ext, j2, axis=0, mode="clip")).sum(axis=1)
        r = np.flatnonzero((prim2 >= 0) & ((cos2 > 0) | self.two_sided))
        L2 = np.zeros((len(hq), 3))
        if len(r):
            jr = j2[r]
            if self.two_sided:                          # backs read their back row
                jr = jr + np.where(cos2[r] <= 0, self.n_prim, 0)
            w0 = (1.0 - u2[r] - v2[r]).astype(np.float32)
            bu, bv = u2[r].copy(), v2[r].copy()
            if self.valid_ext is not None:
                self._readable_weights(jr, w0, bu, bv)
            w = np.stack([w0, bu, bv], axis=1).astype(np.float64)
            rows = np.take(self.refl_ext, jr, axis=0).reshape(-1, 3, 3).astype(np.float64)
            L2[r] = np.einsum("hk,hkc->hc", w, rows)
            if self.shot_ext is not None:
                # A bright face's light at a near hit on a front: from the shot rays (the
                # table holds them for the fronts of the baked faces only; elsewhere the
                # bounce keeps what it reads).
                bright_row = np.take(self.bright[0], jr, mode="clip") > 0
                on_front = (jq[r] <= self.n_prim) & np.take(self.shot_front, tq[r])
                L2[r[bright_row & on_front]] = 0.0
        if self.shot_ext is not None:
            fr = np.flatnonzero((jq <= self.n_prim) & np.take(self.shot_front, tq))
            wq = np.stack([1 - uq[fr] - vq[fr], uq[fr], vq[fr]], axis=1)
            L2[fr] += np.einsum("hk,hkc->hc", wq, self.shot_ext[jq[fr]].reshape(-1, 3, 3))
        if self.near_emits_ext is not None:
            L2 += self._near_emitted(prim2, j2, d2, o2, sq, cos2)
        if self.near.sky is not None:
            # The sky, through the bounce ray: cosine-weighted like the sky's own shadow
            # ray (SkyLight.sample_g), so the same estimate, one ray fewer.
            L2[escaped] += self.near.sky
        if self.meter is not None:
            self.meter.add(len(hq))
        rho = np.take(self.rho_near, jq, axis=0)
        detail = texture_detail(scene, tq, uq, vq, exact=True)   # the texel where it lands,
        if detail is not None:                                   # not the face's mean
            rho = np.minimum(rho * detail, 1.0)
        out = rho / np.pi * Ed + rho * L2
        if Es:           # the suns: the diffuse share, and the lobe's toward the ray's origin
            out += self._lobe_at_hits(tq, jq, rho, dq, sq, Es)
        return out

    def _near_emitted(self, prim2, j2, d2, o2, nq, cos2):
        """(q,3) the glowing faces' radiance the near hits' bounce rays see, power-heuristic
        weighted against the one light sample of each (NearHits.emitters)."""
        scene, em = self.scene, self.near.emitters
        hit = np.take(self.near_emits_ext, j2, mode="clip") & (prim2 >= 0)
        hit &= {"front": cos2 > 0, "back": cos2 < 0, "both": cos2 != 0}[em.side]
        out = np.zeros((len(prim2), 3))
        he = np.flatnonzero(hit)
        if len(he) == 0:
            return out
        te = self.caster.prim_to_tri[prim2[he]]
        cy = np.abs(cos2[he])
        dist = np.abs(np.einsum("ij,ij->i", scene.tri_vertices[te, 0] - o2[he], scene.normal[te])) / cy
        p_l = em.light_pdf(o2[he], te, dist, cy)
        p_b = em.mis_ratio * np.einsum("ij,ij->i", d2[he], nq[he]) / np.pi
        out[he] = scene.emission[te] * (p_b * p_b / (p_b * p_b + p_l * p_l))[:, None]
        return out

    def _emitted(self, prim, j, d, org, cos_y_all, front, N, m, mask=None, a=0):
        """(m,3) the sum of the emitters' radiance the rays see, with the power-heuristic
        weight of the MIS pair (and, with ``close_reach``, the fraction of the rays of the
        chunk's points, from point ``a`` on, that meet one within reach, into ``close``)."""
        scene, emitters, out_e = self.scene, self.emitters, np.zeros((m * (1 if mask is None else self.S), 3))
        em = np.take(self.emits_ext, j, mode="clip")
        if emitters.side == "front":
            em &= front
        else:                                         # emitters seen from behind count
            em &= cos_y_all != 0
            if emitters.side == "back":
                em &= cos_y_all < 0
        he = np.flatnonzero(em)
        if len(he) == 0:
            return out_e
        te = self.caster.prim_to_tri[prim[he]]
        cy = np.abs(cos_y_all[he]).astype(np.float64)
        # Hit distance from the triangle's plane (the ray hits that triangle).
        v0 = scene.tri_vertices[te, 0]
        dist = np.abs(np.einsum("ij,ij->i", v0 - org[he], scene.normal[te])) / cy
        p_l = emitters.light_pdf(org[he].astype(np.float64), te, dist, cy)
        # (n_b / n_l) p_b against p_l: the counts of the two techniques.
        pe = he // self.samples
        if self.close is not None and mask is None:
            hit = dist < self.close_reach[a + pe]
            self.close[a:a + m] = np.bincount(pe[hit], minlength=m) / self.samples
        p_b = emitters.mis_ratio * np.einsum("ij,ij->i", d[he], N[pe]) / np.pi
        w = p_b * p_b / (p_b * p_b + p_l * p_l)       # Veach's power heuristic
        if mask is not None:                          # ray groups: per slot
            ph, ps = np.nonzero(mask[he])
            return bincount_rows(pe[ph] * self.S + ps, scene.emission[te[ph]] * w[ph, None], m * self.S)
        return bincount_rows(pe, scene.emission[te] * w[:, None], m)
