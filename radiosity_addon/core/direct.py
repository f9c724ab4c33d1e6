"""Direct light at arbitrary receiving points: stratified samples on every source and
shadow rays through Embree.  Used at patch level inside the solve (lights and sky) and at
mesh corners for the final colors (all sources, emissive patches included)."""
from __future__ import annotations

import numpy as np

from .lights import EmitterLight, SkyLight
from .sampling import R4_STARTS, frames_of, r4_windows, r_sequence

__all__ = ["light_sources", "coarse_cause", "direct_irradiance", "patch_points", "points_per_patch", "corner_gather",
           "HitLight", "NearHits"]

_RAYS_PER_CHUNK = 1 << 17
_LUMINANCE = (0.2126, 0.7152, 0.0722)

#: Small batches are still cut into this many chunks (of 64 points or more), so that a
#: small scene keeps up to 8 cores busy (4 chunks a thread).
_MIN_CHUNKS = 32


def _chunks(M, samples, threads=None):
    """Point ranges of about equal size: at most _RAYS_PER_CHUNK rays each, and at least
    _MIN_CHUNKS (of 64 points or more).  They depend on ``M`` and ``samples`` only, never
    on the thread count (``threads`` is ignored): each chunk draws its own random starts,
    so the chunks fix the sample set and a seed gives the same colors on any machine."""
    n = max(-(-M * samples // _RAYS_PER_CHUNK), min(_MIN_CHUNKS, -(-M // 64)), 1)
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
                      meter=None, adaptive=False, tris=None):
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
    count per point (each a multiple of 4 is best).
    ``tris`` (M,): the triangle each point lies on, when known (its ray offset).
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
    S = int(counts.max())
    eps = scene.ray_epsilon(X, N, tris)               # (M,): each point's own precision
    rng = np.random.default_rng(seed)
    chunks = [(0, M)] if serial else _chunks(M, S, caster.threads)
    starts = [(rng.random(b - a) * R4_STARTS).astype(np.int64) for a, b in chunks for _ in sources]
    raw = r4_windows(S, raw=True)                     # (starts, S, 4): the sample points
    rows = r4_windows(S)                              # the same, as [1, b, c, x, y, z]

    def shoot(src, Xp, Np, start, lo, hi, org, ep):
        """Samples lo..hi-1 of each point's window (``org`` the nudged origins, ``ep`` the
        offsets): (sum of contributions (m,3), shadow rays that reached the source (m,),
        rays cast (m,))."""
        m, n = len(Xp), hi - lo
        out = np.zeros((m, 3))
        if m == 0 or n <= 0:
            return out, np.zeros(m), np.zeros(m)
        org_all = np.repeat(org, n, axis=0)
        if isinstance(src, SkyLight):
            # Cosine-weighted directions in the point's frame; every sample counts.
            d = np.matmul(rows[start][:, lo:hi, 3:], frames_of(Np)).reshape(-1, 3)
            blocked = caster.occluded(org_all, d, np.full(len(d), 1e30), serial=True)
            vis = n - blocked.reshape(m, n).sum(axis=1)   # a point's samples are consecutive
            out += vis[:, None] * (np.pi * src.radiance)[None, :]
            return out, vis, np.full(m, n)
        u = raw[start][:, lo:hi].reshape(-1, 4)
        Xr, Nr = np.repeat(Xp, n, axis=0), np.repeat(Np, n, axis=0)
        if hasattr(src, "sample_g"):                # one color: one channel to sum
            d, dist, g, color = src.sample_g(Xr, Nr, u)
            live = np.flatnonzero(g > 0)
        else:
            d, dist, contrib = src.sample(Xr, Nr, u)
            live = np.flatnonzero(contrib.max(axis=1) > 0)
        cast = np.bincount(live // n, minlength=m)
        if len(live) == 0:
            return out, np.zeros(m), cast
        dl, dirs, orgs = dist[live], d[live], org_all[live]
        fin = np.flatnonzero(np.isfinite(dl))
        if len(fin):
            # Aim from the nudged origin itself, and stop short of the sample point
            # along that ray.  (Aiming from the surface point and stopping 2 eps short
            # crossed an emitter's plane first when it is seen at a grazing angle --
            # its own triangle then blocked the sample: a lit ceiling beside a glowing
            # panel came out dark.)
            v = Xr[live[fin]] + dirs[fin] * dl[fin, None] - orgs[fin]
            L = np.maximum(np.linalg.norm(v, axis=1), 1e-30)
            dirs[fin] = v / L[:, None]
            dl[fin] = L
        lim = np.where(np.isfinite(dl), dl * (1 - 1e-5) - 2 * ep[live // n], 1e30)
        blocked = caster.occluded(orgs, dirs, np.maximum(lim, 0.0), serial=True)
        vis = live[~blocked]
        if hasattr(src, "sample_g"):
            out += np.bincount(vis // n, weights=g[vis], minlength=m)[:, None] * color[None, :]
        else:
            for c in range(3):
                out[:, c] += np.bincount(vis // n, weights=contrib[vis, c], minlength=m)
        return out, np.bincount(vis // n, minlength=m), cast

    def work(k):
        (a, b), start_k = chunks[k], starts[k * len(sources):(k + 1) * len(sources)]
        m = b - a
        # Shadow-ray origins in float32 (what Embree takes), nudged off the surface.
        org = (X[a:b] + eps[a:b, None] * N[a:b]).astype(np.float32)
        n_pt = counts[a:b]
        out = np.zeros((m, 3))
        rays = 0
        for src, start in zip(sources, start_k):
            if not adaptive:
                tot, _, cast = shoot(src, X[a:b], N[a:b], start, 0, S, org, eps[a:b])
                out += tot / S
                rays += int(cast.sum())
                continue
            first = np.maximum(np.minimum(8, n_pt), n_pt // 4)
            tot = np.zeros((m, 3))
            reached = np.zeros(m)
            cast = np.zeros(m)
            for f in np.unique(first):              # one call per first-round count
                q = np.flatnonzero(first == f)
                tq, rq, cq = shoot(src, X[a:b][q], N[a:b][q], start[q], 0, int(f), org[q], eps[a:b][q])
                tot[q], reached[q], cast[q] = tq, rq, cq
            rays += int(cast.sum())
            # A penumbra: some shadow rays reached the source, some did not.
            more = np.flatnonzero((reached > 0) & (reached < cast) & (n_pt > first))
            used = first.astype(np.float64)
            for nq in np.unique(n_pt[more]):
                q = more[n_pt[more] == nq]
                f = int(first[q[0]])
                tq, _, cq = shoot(src, X[a:b][q], N[a:b][q], start[q], f, int(nq), org[q], eps[a:b][q])
                tot[q] += tq
                used[q] = nq
                rays += int(cq.sum())
            out += tot / used[:, None]
        if meter is not None:
            meter.add(rays)
        return out

    parts = [work(0)] if serial else caster.map(work, list(range(len(chunks))))
    for (a, b), part in zip(chunks, parts):
        E[a:b] = part
    return E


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
    of corners that lie one face-length away (or of the point's own previous estimate):
    the light there changes faster than a face's blend can follow.  Path tracing one bounce
    further, as Cycles does, moves that blend to where it no longer matters (Christensen's
    final gather rule for short rays)."""

    def __init__(self, sources, factor=1.0):
        self.sources = list(sources)
        self.factor = float(factor)


def _cosine_directions(normals, u1, u2):
    """(n,3) cosine-weighted directions about unit ``normals`` from uniform (u1, u2)."""
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - u1, 0.0))], axis=1)
    return np.einsum("nk,nkc->nc", local, frames_of(normals).astype(np.float64))


def _blend_rows(refl_ext, valid_ext, jh, bu, bv):
    """(H,3) the per-corner values of table rows ``jh`` blended at barycentrics (bu, bv),
    over the readable corners only (``valid_ext``; renormalized weights)."""
    w = np.stack([1.0 - bu - bv, bu, bv], axis=1).astype(np.float64)
    if valid_ext is not None:
        w = w * np.take(valid_ext, jh, axis=0)
        sw = w.sum(axis=1, keepdims=True)
        w = np.where(sw > 1e-6, w / np.maximum(sw, 1e-6), np.stack([1.0 - bu - bv, bu, bv], axis=1))
    rows = np.take(refl_ext, jh, axis=0).reshape(-1, 3, 3).astype(np.float64)
    return np.einsum("hk,hkc->hc", w, rows)


def corner_gather(scene, caster, points, normals, reflected=None, emitters=None, samples=256,
                  seed=0, valid_corners=None, back_fraction=False, reflected_back=None,
                  hit_light=None, moments=False, meter=None, tris=None, near=None):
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
    """
    X = np.asarray(points, np.float64)
    N = np.asarray(normals, np.float64)
    M = len(X)
    E_emit = np.zeros((M, 3))
    E_refl = np.zeros((M, 3))
    back = np.zeros(M)
    m2 = np.zeros(M)
    inv_t = np.zeros(M)

    def result():
        return (E_emit, E_refl) + ((back,) if back_fraction else ()) + ((m2, inv_t) if moments else ())

    if M == 0 or (reflected is None and emitters is None):
        return result()
    samples = max(int(samples), 1)
    eps = scene.ray_epsilon(X, N, tris)               # (M,): each point's own precision
    rng = np.random.default_rng(seed)
    chunks = _chunks(M, samples, caster.threads)
    starts = [(rng.random(b - a) * R4_STARTS).astype(np.int64) for a, b in chunks]
    rows_w = r4_windows(samples)          # per point: consecutive R_4 points from a random start
    # Per Embree primitive, float32: normals, the 3 corner values as one row of 9, and
    # whether it emits (one gather per hit instead of several).
    nrm_ext = np.vstack([np.zeros((1, 3), np.float32), caster.prim_normal])
    plane_ext = None
    if moments:                       # n . v0 of every primitive's plane
        v0 = scene.tri_vertices[caster.prim_to_tri, 0]
        plane_ext = np.r_[0.0, np.einsum("ij,ij->i", caster.prim_normal.astype(np.float64), v0)]
    # Row 0 of each table is the dummy that misses and back faces read (zeros, False).
    refl_ext = (None if reflected is None else np.vstack([
        np.zeros((1, 9), np.float32),
        np.asarray(reflected, np.float32)[caster.prim_to_tri].reshape(-1, 9)]))
    n_prim = len(caster.prim_to_tri)
    two_sided = reflected_back is not None and refl_ext is not None
    if two_sided:                     # then the back of primitive k is row 1 + n_prim + k
        rb = np.asarray(reflected_back, np.float32)[caster.prim_to_tri]
        refl_ext = np.vstack([refl_ext, np.tile(rb, (1, 3)) if rb.ndim == 2 else rb.reshape(-1, 9)])
    emits_ext = None if emitters is None else np.r_[False, emitters.pdf_area[caster.prim_to_tri] > 0]
    valid_ext = (None if valid_corners is None or refl_ext is None else np.vstack([
        np.ones((1, 3), np.float32), np.asarray(valid_corners, np.float32)[caster.prim_to_tri]]
        + ([np.ones((n_prim, 3), np.float32)] if two_sided else [])))
    partial_ext = None if valid_ext is None else valid_ext.min(axis=1) < 1
    # Next-event estimation at the hits on chosen faces (HitLight), per table row.
    nee_ext = ind_ext = rho_ext = None
    if hit_light is not None and refl_ext is not None:
        p2t = caster.prim_to_tri
        sides = 2 if two_sided else 1
        nee_ext = np.r_[False, hit_light.front[p2t],
                        hit_light.back[p2t] if two_sided else np.zeros(0, bool)]
        ind_rows = [np.asarray(hit_light.indirect, np.float32)[p2t].reshape(-1, 9)]
        if two_sided:
            ind_rows.append(np.asarray(hit_light.back_indirect, np.float32)[p2t].reshape(-1, 9))
        ind_ext = np.vstack([np.zeros((1, 9), np.float32)] + ind_rows)
        rho_ext = np.vstack([np.zeros((1, 3))] + [scene.reflectance[p2t] / np.pi] * sides)
        if not nee_ext.any():
            nee_ext = None
    Le = scene.emission
    # Near hits (NearHits): per table row, the face's longest edge and its reflectance.
    size_ext = rho_near = None
    if near is not None and refl_ext is not None:
        p2t = caster.prim_to_tri
        tv = scene.tri_vertices[p2t]
        edge = np.max(np.stack([np.linalg.norm(tv[:, (i + 1) % 3] - tv[:, i], axis=1)
                                for i in range(3)], axis=1), axis=1) * near.factor
        size_ext = np.r_[0.0, edge, edge if two_sided else np.zeros(0)]
        rho_near = np.vstack([np.zeros((1, 3))] + [scene.reflectance[p2t]] * (2 if two_sided else 1))
        if plane_ext is None:
            v0 = scene.tri_vertices[p2t, 0]
            plane_ext = np.r_[0.0, np.einsum("ij,ij->i", caster.prim_normal.astype(np.float64), v0)]

    def near_values(k, hq, jq, org, d, hu, hv, prim):
        """(Q,3) reflected radiance at near hits ``hq`` (table rows ``jq``): the direct
        light at the hit point plus one more cosine bounce that reads the table."""
        tq = caster.prim_to_tri[prim[hq]]
        uq, vq = hu[hq].astype(np.float64), hv[hq].astype(np.float64)
        tv = scene.tri_vertices[tq]
        P = (1 - uq - vq)[:, None] * tv[:, 0] + uq[:, None] * tv[:, 1] + vq[:, None] * tv[:, 2]
        side = np.where(jq > n_prim, -1.0, 1.0)
        nq = scene.normal[tq] * side[:, None]
        Ed = direct_irradiance(scene, caster, P, nq, near.sources, samples=1,
                               seed=seed + 7 * k + 3, serial=True, tris=tq)
        rng_k = np.random.default_rng(seed + 7 * k + 5)
        d2 = _cosine_directions(nq, rng_k.random(len(hq)), rng_k.random(len(hq)))
        o2 = P + scene.ray_epsilon(P, nq, tq)[:, None] * nq
        prim2, u2, v2 = caster.intersect_uv(o2.astype(np.float32), d2.astype(np.float32))
        j2 = prim2.astype(np.int64) + 1
        cos2 = -(d2 * np.take(nrm_ext, j2, axis=0, mode="clip")).sum(axis=1)
        read = (prim2 >= 0) & ((cos2 > 0) | two_sided)
        L2 = np.zeros((len(hq), 3))
        r = np.flatnonzero(read)
        if len(r):
            jr = j2[r].copy()
            if two_sided:
                jr[cos2[r] <= 0] += n_prim
            L2[r] = _blend_rows(refl_ext, valid_ext, jr, u2[r], v2[r])
        if meter is not None:
            meter.add(len(hq))
        rho = np.take(rho_near, jq, axis=0)
        return rho / np.pi * Ed + rho * L2

    def work(k):
        (a, b), start = chunks[k], starts[k]
        m = b - a
        d = np.matmul(rows_w[start][..., 3:], frames_of(N[a:b])).reshape(-1, 3)
        org = np.repeat((X[a:b] + eps[a:b, None] * N[a:b]).astype(np.float32), samples, axis=0)
        prim, hu, hv = caster.intersect_uv(org, d)
        # Embree's numbering + 1: row 0 is a miss, with normal 0 (so it is no front hit).
        j = prim.astype(np.int64)
        j += 1
        nh = np.take(nrm_ext, j, axis=0, mode="clip")
        cos_y_all = d[:, 0] * nh[:, 0]                    # (component-wise: faster than einsum)
        cos_y_all += d[:, 1] * nh[:, 1]
        cos_y_all += d[:, 2] * nh[:, 2]
        np.negative(cos_y_all, out=cos_y_all)
        front = cos_y_all > 0                             # back faces absorb
        out_e = np.zeros((m, 3))
        out_r = np.zeros((m, 3))
        out_m2 = out_inv_t = 0.0
        if moments:
            # 1 / hit distance of the hits (fronts and backs), from the hit triangle's
            # plane |n.o - n.v0| / |cos_y|: their harmonic mean tells how near other
            # surfaces are.
            hf = np.flatnonzero(prim >= 0)
            jf = j[hf]
            no = np.abs((nh[hf] * org[hf]).sum(axis=1) - np.take(plane_ext, jf, mode="clip"))
            inv_t = np.abs(cos_y_all[hf]) / np.maximum(no, 1e-30)
            out_inv_t = (np.bincount(hf // samples, weights=inv_t, minlength=m)
                         / np.maximum(np.bincount(hf // samples, minlength=m), 1))
        if reflected is not None:
            # Reflected radiance at the hit point: barycentric blend of the hit triangle's
            # corner values (smooth where the patch solution is smooth), one channel at a
            # time on 1-D arrays (a (H,3) blend runs NumPy's inner loop over 3 elements:
            # 2.5x slower).
            if two_sided:                                 # backs read their back row
                h = np.flatnonzero(prim >= 0)
                jh = j[h]
                jh[~front[h]] += n_prim
            else:
                h = np.flatnonzero(front)
                jh = j[h]
            rows = np.take(refl_ext, jh, axis=0, mode="clip")           # (H, 9)
            bu, bv = hu[h], hv[h]
            w0 = np.subtract(1.0, bu, dtype=np.float32)
            w0 -= bv
            if valid_ext is not None:
                q = np.flatnonzero(np.take(partial_ext, jh, mode="clip"))  # hits on a buried
                if len(q):                                                 # corner's triangle
                    # Blend only the readable corners: renormalized barycentric weights.
                    wq = np.take(valid_ext, jh[q], axis=0) * np.stack([w0[q], bu[q], bv[q]], axis=1)
                    sw = wq.sum(axis=1)
                    ok = sw > 1e-6
                    wq = wq[ok] / sw[ok, None]
                    q = q[ok]
                    w0[q], bu[q], bv[q] = wq[:, 0], wq[:, 1], wq[:, 2]
            ih = h // samples                                 # a point's rays are consecutive
            q = None if nee_ext is None else np.flatnonzero(np.take(nee_ext, jh, mode="clip"))
            if q is not None and len(q):
                # Faces whose corners miss their light (a big face next to a lamp): the
                # direct light at the hit point itself, plus the interpolated indirect.
                hq = h[q]
                tq = caster.prim_to_tri[prim[hq]]
                uq, vq = hu[hq].astype(np.float64), hv[hq].astype(np.float64)
                tv = scene.tri_vertices[tq]
                P = (1 - uq - vq)[:, None] * tv[:, 0] + uq[:, None] * tv[:, 1] + vq[:, None] * tv[:, 2]
                side = np.where(jh[q] > n_prim, -1.0, 1.0)
                Eq = direct_irradiance(scene, caster, P, scene.normal[tq] * side[:, None],
                                       hit_light.sources, samples=1, seed=seed + 7 * k + 1,
                                       serial=True, tris=tq)
                ind = np.take(ind_ext, jh[q], axis=0)
                wq3 = np.stack([w0[q], bu[q], bv[q]], axis=1).astype(np.float64)
                fixed = np.take(rho_ext, jh[q], axis=0) * Eq + np.einsum(
                    "qk,qkc->qc", wq3, ind.reshape(-1, 3, 3))
            qn = None
            if size_ext is not None and len(h):
                # Hits right beside the point (nearer than their face's size).
                dist_h = (np.abs((nh[h] * org[h]).sum(axis=1) - np.take(plane_ext, j[h], mode="clip"))
                          / np.maximum(np.abs(cos_y_all[h]), 1e-12))
                qn = np.flatnonzero(dist_h < np.take(size_ext, jh, mode="clip"))
                if len(qn):
                    near_val = near_values(k, h[qn], jh[qn], org, d, hu, hv, prim)
                else:
                    qn = None
            at = np.empty(len(h), np.float32)
            tmp = np.empty(len(h), np.float32)
            lum = np.zeros(len(h), np.float32) if moments else None
            for c in range(3):
                np.multiply(rows[:, c], w0, out=at)
                at += np.multiply(rows[:, 3 + c], bu, out=tmp)
                at += np.multiply(rows[:, 6 + c], bv, out=tmp)
                if q is not None and len(q):
                    at[q] = fixed[:, c]
                if qn is not None:
                    at[qn] = near_val[:, c]
                out_r[:, c] = np.bincount(ih, weights=at, minlength=m)
                if moments:
                    lum += _LUMINANCE[c] * at
            if moments:
                out_m2 = np.bincount(ih, weights=np.square(lum, out=lum), minlength=m) * (np.pi ** 2 / samples)
        if emitters is not None:
            em = np.take(emits_ext, j, mode="clip")
            if emitters.side == "front":
                em &= front
            else:                                         # emitters seen from behind count
                em &= cos_y_all != 0
                if emitters.side == "back":
                    em &= cos_y_all < 0
            he = np.flatnonzero(em)
            if len(he):
                te = caster.prim_to_tri[prim[he]]
                cy = np.abs(cos_y_all[he]).astype(np.float64)
                # Hit distance from the triangle's plane (the ray hits that triangle).
                v0 = scene.tri_vertices[te, 0]
                dist = np.abs(np.einsum("ij,ij->i", v0 - org[he], scene.normal[te])) / cy
                p_l = emitters.pdf_area[te] * dist ** 2 / cy
                # (n_b / n_l) p_b against p_l: the counts of the two techniques.
                pe = he // samples
                p_b = emitters.mis_ratio * np.einsum("ij,ij->i", d[he], N[a:b][pe]) / np.pi
                w = p_b * p_b / (p_b * p_b + p_l * p_l)       # Veach's power heuristic
                for c in range(3):
                    out_e[:, c] = np.bincount(pe, weights=Le[te, c] * w, minlength=m)
        n_back = ((prim >= 0) & ~front).reshape(m, samples).sum(axis=1) / samples
        if meter is not None:
            meter.add(len(d))
        return out_e * (np.pi / samples), out_r * (np.pi / samples), n_back, out_m2, out_inv_t

    for (a, b), (pe, pr, nb, mm, it) in zip(chunks, caster.map(work, list(range(len(chunks))))):
        E_emit[a:b] = pe
        E_refl[a:b] = pr
        back[a:b] = nb
        m2[a:b] = mm
        inv_t[a:b] = it
    return result()
