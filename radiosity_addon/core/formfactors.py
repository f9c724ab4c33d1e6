"""Form factors by ray casting: Monte Carlo (Nusselt analogy) and the hemicube.

Both methods turn a set of shooting patches and a ray count per patch into rays with
weights that sum to one per patch; a ray that hits the front of patch j adds its weight
to F_ij.  ``shooting_rays`` is shared by ``form_factor_rows`` (explicit rows of F) and by
the progressive solver, which never stores F.
"""
from __future__ import annotations

import math

import numpy as np

from .raycast import RayCaster
from .sampling import R4_STARTS, hemicube_cells, r4_table, r4_windows, tangent_frames

__all__ = ["Shooter", "shooting_rays", "trace_front_hits", "front_hit_prims", "form_factor_rows", "form_factor_matrix",
           "default_hemicube_resolution", "SceneTooLarge", "MATRIX_MEMORY_LIMIT",
           "matrix_bytes", "matrix_fits"]

METHODS = ("montecarlo", "hemicube")
#: Largest N x N float64 array the matrix code will allocate (bytes).
MATRIX_MEMORY_LIMIT = 4 * 1024 ** 3


def matrix_bytes(n: int) -> int:
    """Bytes the matrix solvers hold for ``n`` patches: the dense (n, n) form-factor
    matrix of doubles and its compacted copy."""
    return int(n) * int(n) * 16


def matrix_fits(n: int) -> bool:
    """Whether :func:`matrix_bytes` of ``n`` patches is within MATRIX_MEMORY_LIMIT."""
    return matrix_bytes(n) <= MATRIX_MEMORY_LIMIT


class SceneTooLarge(ValueError):
    """The request would need more memory than the solver allows."""


def default_hemicube_resolution(rays_per_patch: int) -> int:
    """Even R in [8, 64] with 3 R^2 cells, leaving about 256 hemicube positions per patch.

    Area-to-area factors need many positions on the patch (the point-to-area factor
    varies strongly near shared edges); the random rotation of each hemicube about
    the normal removes the aliasing of a coarse cell grid on average.
    """
    r = int(np.sqrt(max(rays_per_patch, 12) / (3.0 * 256)))
    r -= r % 2
    return int(min(max(r, 8), 64))


def _check_method(method):
    if method not in METHODS:
        raise ValueError(f"form_factors must be one of {METHODS}, got {method!r}")


class Shooter:
    """Per-patch frames in float32, precomputed once, that turn (patch, count) lists into rays.

    Monte Carlo: a shot of n rays takes n consecutive points of Roberts' R_4 sequence
    from a random start in a shared table (``r4_windows``: a Cranley-Patterson shifted
    stratified set for position, radius and azimuth), already turned into barycentric
    weights and local cosine directions, so a ray costs one 6x6 product (origin and
    direction at once).  Hemicube: every position carries a whole hemicube, rotated by a
    random angle about the normal, one ray per cell center.
    """

    def __init__(self, scene):
        # (Triangles too large to trace are never shot: zeros, not a float32 overflow.)
        tri = np.where(scene.traceable[:, None, None], scene.tri_vertices, 0.0)
        n = scene.normal
        t, b = tangent_frames(tri, n) if len(tri) else (n, n)
        f32 = np.float32
        self.scene = scene
        # Per patch: its own offset (PatchScene.ray_epsilon: each triangle's precision).
        self.eps = scene.tri_epsilon.astype(f32)
        # Per patch: origin map rows [v0 + eps n; e1; e2] and frame rows [t; b; n], and
        # both as one block-diagonal 6x6 map: [1, b, c, x, y, z] -> [origin, direction].
        self.ray_map = np.zeros((len(tri), 6, 6), np.float32)
        self.ray_map[:, :3, :3] = np.stack([tri[:, 0] + scene.tri_epsilon[:, None] * n, tri[:, 1] - tri[:, 0],
                                            tri[:, 2] - tri[:, 0]], axis=1)
        self.ray_map[:, 3:, 3:] = np.stack([t, b, n], axis=1)
        self.origin_map = self.ray_map[:, :3, :3]          # views, no copies
        self.frame = self.ray_map[:, 3:, 3:]

    def add_backs(self, triangles):
        """Append the back sides of ``triangles`` as rows ``T, T + 1, ...``: the same points
        nudged the other way, directions about -n (frame [t; -b; -n])."""
        tri = np.asarray(triangles, np.int64)
        back = self.ray_map[tri].copy()
        n = self.ray_map[tri, 5, 3:]
        back[:, 0, :3] -= 2 * self.eps[tri, None] * n
        back[:, 4:, 3:] *= -1
        self.ray_map = np.concatenate([self.ray_map, back])
        self.origin_map = self.ray_map[:, :3, :3]
        self.frame = self.ray_map[:, 3:, 3:]

    @staticmethod
    def round_counts(counts):
        """Round ray counts up to a few values per octave (at most 12.5% more rays).

        Patches with equal counts are shot as one broadcast block with no per-ray gathers.
        """
        c = np.maximum(np.asarray(counts, np.int64), 1)
        step = np.maximum(1, 2 ** np.maximum(np.floor(np.log2(c)).astype(np.int64) - 3, 0))
        return -(-c // step) * step

    def rays(self, patches, counts, shift, method="montecarlo", hemicube_resolution=None):
        """origins (M,3) f32, directions (M,3) f32, owner (M,) into ``patches``, weight (M,) f32.

        ``shift`` (P,4) in [0,1): the per-patch random shift (fixes the sample set).
        Rays come grouped by count: the order of ``owner`` is not that of ``patches``.
        """
        patches = np.asarray(patches, np.int64)
        counts = np.maximum(np.asarray(counts, np.int64), 1)
        _check_method(method)
        if method == "montecarlo":
            return self._mc_rays(patches, counts, shift)
        res = hemicube_resolution or default_hemicube_resolution(int(counts.max(initial=1)))
        cell_dir, cell_w, _ = hemicube_cells(res)
        npts = np.maximum(counts // len(cell_dir), 1)
        base, cos_t, sin_t = r4_table(int(npts.max(initial=1)))
        out = []
        order = np.argsort(npts, kind="stable")
        sorted_n = npts[order]
        cuts = np.flatnonzero(np.diff(sorted_n)) + 1
        for grp in np.split(order, cuts):
            n = int(npts[grp[0]])
            out.append(self._block(patches[grp], grp, n, shift[grp], base[:n], cos_t[:n], sin_t[:n],
                                   cell_dir, cell_w))
        if len(out) == 1:
            return out[0]
        return tuple(np.concatenate(x) for x in zip(*out))

    def _mc_rays(self, patches, counts, shift):
        """Monte Carlo rays: per count, one block copy of n consecutive R_4 points from a
        random start per patch (a shifted stratified set: see r4_windows), then one 6x6
        product per ray, [1, b, c, x, y, z] @ blockdiag([v0 + eps n; e1; e2], [t; b; n]):
        origin and direction at once, views into the (M, 6) result.  A long shot is
        multiplied in blocks of at most 4096 rows: a larger BLAS call would start BLAS's
        own threads, which then fight the tracer threads for the cores (2x slower solves
        measured).  Few NumPy calls per count: small shots are made in many counts."""
        f32 = np.float32
        k0 = (shift[:, 0] * R4_STARTS).astype(np.int64)
        if counts.min() == counts.max():
            order, edges = None, [0, len(counts)]
        else:
            order = np.argsort(counts, kind="stable")
            sc = counts[order]
            edges = [0, *(np.flatnonzero(sc[1:] != sc[:-1]) + 1).tolist(), len(order)]
        parts = []
        for a, b in zip(edges[:-1], edges[1:]):
            grp = slice(a, b) if order is None else order[a:b]
            n = int(counts[grp][0])
            c = n if n <= 4096 else math.gcd(n, 4096)   # rows per product (gcd(18, 4096)
            #                                            = 2 rows: 4x slower per ray)
            L = r4_windows(n)[k0[grp]]                                     # (P, n, 6)
            parts.append(np.matmul(L.reshape(b - a, n // c, c, 6),
                                   np.take(self.ray_map, patches[grp], axis=0)[:, None]))
        if order is None:
            n = int(counts[0])
            od = parts[0].reshape(-1, 6)
            owner = np.repeat(np.arange(len(counts), dtype=np.int32), n)
            w = np.ndarray((len(od),), f32, np.full(1, 1.0 / n, f32), strides=(0,))  # one value
        else:
            od = np.concatenate([x.reshape(-1, 6) for x in parts])
            n = counts[order]
            owner = np.repeat(order.astype(np.int32), n)
            w = np.repeat((1.0 / n).astype(f32), n)
        return od[:, :3], od[:, 3:], owner, w

    def _block(self, pat, owner_ids, n, shift, base, cos_t, sin_t, cell_dir, cell_w):
        """Hemicube rays of patches that all shoot n positions: (P, n) broadcasting."""
        f32 = np.float32
        P = len(pat)
        sh = shift.astype(f32)
        u = base[None, :, 0] + sh[:, None, 0]
        u -= u >= 1
        v = base[None, :, 1] + sh[:, None, 1]
        v -= v >= 1
        su = np.sqrt(u, out=u)
        # Origins: [1, b, c] @ [v0 + eps n; e1; e2] per patch (one batched matmul).
        L = np.empty((P, n, 3), f32)
        L[..., 0] = 1.0
        np.subtract(su, np.multiply(su, v, out=v), out=L[..., 1])
        L[..., 2] = v
        org = np.matmul(L, np.take(self.origin_map, pat, axis=0))
        frame = np.take(self.frame, pat, axis=0)                 # (P,3,3) rows t, b, n
        # Hemicube: n positions per patch, each with a whole hemicube rotated about the normal.
        w2 = base[None, :, 2] + sh[:, None, 2]
        w2 -= w2 >= 1
        ang = 2 * np.pi * w2
        ca, sa = np.cos(ang)[..., None], np.sin(ang)[..., None]          # (P,n,1)
        tp, bp, nrm = frame[:, None, 0], frame[:, None, 1], frame[:, None, 2]
        fr = np.empty((P, n, 3, 3), f32)                                   # rows t', b', n
        fr[:, :, 0] = ca * tp + sa * bp
        fr[:, :, 1] = ca * bp - sa * tp
        fr[:, :, 2] = nrm
        cd = cell_dir.astype(f32)
        C = len(cd)
        d = np.matmul(cd[None, None], fr)                                  # (P,n,C,3)
        org = np.broadcast_to(org[:, :, None, :], (P, n, C, 3))
        owner = np.repeat(owner_ids.astype(np.int32), n * C)
        w = np.broadcast_to((cell_w / n).astype(f32), (P, n, C))
        return org.reshape(-1, 3), d.reshape(-1, 3), owner, w.reshape(-1)


def shooting_rays(scene, patches, counts, method, rng, hemicube_resolution=None, shooter=None):
    """Rays leaving ``patches`` with about ``counts`` rays each (see :class:`Shooter`).

    Returns origins (M,3) float32, directions (M,3) float32, owner (M,) position in
    ``patches``, and weight (M,) that sums to 1 per patch.
    """
    _check_method(method)
    shooter = shooter or Shooter(scene)
    shift = rng.random((len(patches), 4))
    return shooter.rays(patches, counts, shift, method, hemicube_resolution)


def trace_front_hits(caster: RayCaster, scene, origins, directions, serial=False):
    """Patch hit by each ray, -1 for a miss or a hit on a patch's back side (absorbed)."""
    prim = front_hit_prims(caster, origins, directions, serial)
    hit = np.full(len(prim), -1, np.int64)
    ok = prim >= 0
    hit[ok] = caster.prim_to_tri[prim[ok]]
    return hit


def front_hit_prims(caster: RayCaster, origins, directions, serial=False):
    """Like trace_front_hits, in Embree's numbering: the rank among the valid patches."""
    prim = caster.intersect_prims(origins, directions, serial)
    if len(caster.prim_normal) == 0:
        return prim
    nrm = np.take(caster.prim_normal, np.maximum(prim, 0), axis=0)
    prim[np.einsum("ij,ij->i", directions, nrm) >= 0.0] = -1     # misses stay -1
    return prim


def form_factor_rows(scene, patches, form_factors="montecarlo", rays_per_patch=4096, seed=0,
                     hemicube_resolution=None, caster=None, max_rays_per_call=1 << 21):
    """Dense rows F[patches, :] (len(patches), T) by ray casting."""
    _check_method(form_factors)
    patches = np.asarray(patches, np.int64)
    T = scene.n_triangles
    if len(patches) * T * 8 > MATRIX_MEMORY_LIMIT:
        raise SceneTooLarge(f"{len(patches)} form-factor rows of {T} patches need "
                            f"{len(patches) * T * 8 / 1e9:.1f} GB (limit "
                            f"{MATRIX_MEMORY_LIMIT / 1e9:.1f} GB)")
    own = caster is None
    caster = caster or RayCaster(scene)
    rng = np.random.default_rng(seed)
    shooter = Shooter(scene)
    rows = np.zeros((len(patches), T))
    try:
        per_chunk = max(1, max_rays_per_call // max(int(rays_per_patch), 1))
        for a in range(0, len(patches), per_chunk):
            chunk = patches[a:a + per_chunk]
            good = scene.valid[chunk]
            if not np.any(good):
                continue
            sel = np.flatnonzero(good)
            org, dirs, owner, w = shooting_rays(scene, chunk[sel], np.full(len(sel), rays_per_patch),
                                                form_factors, rng, hemicube_resolution, shooter)
            hit = trace_front_hits(caster, scene, org, dirs)
            m = hit >= 0
            flat = (a + sel[owner[m]]) * T + hit[m]
            acc = np.bincount(flat - a * T, weights=w[m], minlength=len(chunk) * T)
            rows[a:a + len(chunk)] += acc.reshape(len(chunk), T)
    finally:
        if own:
            caster.close()
    return rows


def form_factor_matrix(scene, form_factors="montecarlo", rays_per_patch=4096, seed=0,
                       hemicube_resolution=None, caster=None):
    """The full (T, T) form-factor matrix F_ij (fraction of i's power reaching j's front).

    Rows and columns of degenerate triangles are zero.  For small scenes: refuses with
    ``SceneTooLarge`` when T x T doubles exceed MATRIX_MEMORY_LIMIT.
    """
    return form_factor_rows(scene, np.arange(scene.n_triangles), form_factors, rays_per_patch,
                            seed, hemicube_resolution, caster)
