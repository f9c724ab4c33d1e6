"""Batched, threaded ray queries over Embree (embreex).  The only module that talks to Embree."""
from __future__ import annotations

import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["AlphaCutout", "RayCaster"]

_MIN_RAYS_PER_THREAD = 32768
#: At most this many transparent surfaces a ray passes through (Cycles' default
#: transparent bounces: 8; a stack of leaves needs more).
MAX_ALPHA_PASSES = 64


class AlphaCutout:
    """Alpha-tested triangles of a PatchScene (``PatchScene(..., alpha=...)``).

    ``tested``: (T,) bool, the triangles whose material has an alpha below 1 somewhere;
    ``lookup(tri, u, v)``: (n,) alpha in [0, 1] at the points (1-u-v) p0 + u p1 + v p2
    of triangles ``tri`` (PatchScene numbering), NumPy only (it runs on tracer threads).
    A ray that hits a tested triangle passes it with probability 1 - alpha (Cycles'
    stochastic transparency), for every query of :class:`RayCaster`; the random number
    is a hash of the ray and the hit, so the result does not depend on batching or
    threads.
    """

    def __init__(self, tested, lookup):
        self.tested = np.asarray(tested, bool)
        self.lookup = lookup
        self._coverage = None

    def coverage(self, k: int = 8) -> np.ndarray:
        """(T,) the mean alpha over each triangle (1 where not tested), from k*k points
        spread evenly over it: the share of a patch that is there to reflect light."""
        if self._coverage is None:
            cov = np.ones(len(self.tested))
            tris = np.flatnonzero(self.tested)
            if len(tris):
                from .textures import grid_points

                P = grid_points(k)                   # the k*k sub-triangles' centroids
                u, v, m = P[:, 1], P[:, 2], len(P)
                for a in range(0, len(tris), 4096):
                    t = tris[a:a + 4096]
                    al = self.lookup(np.repeat(t, m), np.tile(u, len(t)), np.tile(v, len(t)))
                    cov[t] = np.clip(al, 0.0, 1.0).reshape(len(t), m).mean(axis=1)
            self._coverage = cov
        return self._coverage


def _uniform(o, d, prim, k):
    """(n,) numbers in [0, 1) from a hash of the rays' float32 bits, the primitive hit
    and the pass number ``k``: the same ray meets the same random number in any batch."""
    bits = np.concatenate([np.ascontiguousarray(o, np.float32).view(np.uint32),
                           np.ascontiguousarray(d, np.float32).view(np.uint32),
                           np.asarray(prim, np.int64).astype(np.uint32)[:, None]], axis=1)
    h = np.full(len(bits), 0x9E3779B97F4A7C15 ^ (k * 0xD1B54A32D192ED03 & 0xFFFFFFFFFFFFFFFF),
                np.uint64)
    for c in range(bits.shape[1]):
        h ^= bits[:, c].astype(np.uint64)
        h ^= h >> np.uint64(30)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(27)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def _import_embree():
    try:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except Exception as exc:  # ImportError, or a broken binary wheel
        raise RuntimeError(
            "The Embree ray tracer (Python package 'embreex') could not be loaded: "
            f"{exc}. Install embreex 4.4 for this Python, or use the extension zip "
            "built for your platform, which bundles it.") from exc
    return rtcore_scene, TriangleMesh


def _rays(x):
    """(M,3) float32 for embreex: rows may be strided (embreex reads any row stride, so
    origins and directions can be views into one (M,6) array), the 3 values of a row not."""
    x = np.asarray(x)
    if x.dtype == np.float32 and x.ndim == 2 and x.strides[-1] == 4:
        return x
    return np.ascontiguousarray(x, dtype=np.float32)


class _Done:
    """A finished ``submit``."""

    def __init__(self, value):
        self._value = value

    def result(self):
        return self._value

    def done(self):
        return True


class RayCaster:
    """Embree scene built once from the valid triangles of a PatchScene.

    ``intersect`` returns the index (into the PatchScene's triangles) of the first
    triangle hit, -1 for a miss; ``occluded`` tells whether anything lies within a
    distance.  Large batches are split across threads (embreex releases the GIL);
    ``submit`` traces on a worker thread while the caller goes on.
    ``seconds`` accumulates the CPU time threads spent inside Embree calls, building the
    scene included (``time.thread_time`` of the calling thread: a thread the OS pauses
    mid-call does not count), so ``seconds / (cores * wall)`` is the share of the
    machine's time that Embree had.  ``wall_seconds`` is the wall-clock time during which
    at least one Embree call was running (on any thread), so ``wall_seconds / wall`` is
    the share of wall time spent inside Embree calls.
    """

    def __init__(self, scene, threads: int | None = None):
        rtcore_scene, TriangleMesh = _import_embree()
        self.scene = scene
        self.prim_to_tri = np.flatnonzero(scene.valid).astype(np.int64)
        # Alpha cut-outs: their triangles last, in an Embree scene of their own (below).
        tested_tri = None
        if scene.alpha is not None and len(self.prim_to_tri):
            tested_tri = np.asarray(scene.alpha.tested, bool)
            t = tested_tri[self.prim_to_tri]
            if t.any():
                self.prim_to_tri = np.concatenate([self.prim_to_tri[~t], self.prim_to_tri[t]])
            else:
                tested_tri = None
        self.normal32 = scene.normal.astype(np.float32)
        self.prim_normal = self.normal32[self.prim_to_tri]
        self.threads = max(1, int(threads or os.cpu_count() or 1))
        self.rays = 0
        self._lock = threading.Lock()
        self._active = 0              # Embree calls running now; since when (wall clock)
        self._since = 0.0
        # Building the Embree scene counts as time inside Embree (not the NumPy before it).
        w0, t0 = time.perf_counter(), time.thread_time()
        self._embree = rtcore_scene.EmbreeScene()
        self.seconds = time.thread_time() - t0
        self.wall_seconds = time.perf_counter() - w0
        # The opaque primitives (all, without cut-outs) and the alpha-tested ones.
        self._n_opaque = len(self.prim_to_tri)
        if tested_tri is not None:
            self._n_opaque = int(np.count_nonzero(~tested_tri[self.prim_to_tri]))
        self._mesh = self._alpha_mesh = None
        self._embree_alpha = None
        self._empty = True
        if len(self.prim_to_tri):
            # Indexed (shared vertices): embreex copies them element by element, so this
            # is twice as fast as three vertices per triangle.
            verts = np.ascontiguousarray(scene.vertices, np.float32)
            w0, t0 = time.perf_counter(), time.thread_time()
            if self._n_opaque:
                idx = np.ascontiguousarray(scene.triangles[self.prim_to_tri[:self._n_opaque]], np.int32)
                self._mesh = TriangleMesh(self._embree, verts, idx)
            if tested_tri is not None:
                self._embree_alpha = rtcore_scene.EmbreeScene()
                idx = np.ascontiguousarray(scene.triangles[self.prim_to_tri[self._n_opaque:]], np.int32)
                self._alpha_mesh = TriangleMesh(self._embree_alpha, verts, idx)
            self.seconds += time.thread_time() - t0
            self.wall_seconds += time.perf_counter() - w0
            self._empty = False
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self._tracer = None
        # Alpha cut-outs: Embree primitive -> tested; None when the scene has none (then
        # every query is the plain Embree call).
        self._alpha = scene.alpha
        self._prim_tested = None
        if tested_tri is not None:
            self._prim_tested = tested_tri[self.prim_to_tri]
            self._eps = float(scene.ray_epsilon())

    def close(self):
        for pool in (self._pool, self._tracer):
            if pool is not None:
                pool.shutdown(wait=True)
        self._pool = self._tracer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------- queries
    def _run(self, origins, directions, dists, query, serial=False):
        n = len(origins)
        if n == 0:
            return np.zeros(0, np.int32)
        o, d = _rays(origins), _rays(directions)
        dd = None if dists is None else np.ascontiguousarray(dists, dtype=np.float32)
        if self._empty:
            out = np.full(n, -1, np.int32)
        elif serial or self._pool is None or n < 2 * _MIN_RAYS_PER_THREAD:
            out = self._traced(o, d, dd, query)
        else:
            parts = min(self.threads, n // _MIN_RAYS_PER_THREAD)
            bounds = np.linspace(0, n, parts + 1).astype(np.int64)
            out = np.empty(n, np.int32)

            def work(k):
                a, b = bounds[k], bounds[k + 1]
                out[a:b] = self._traced(o[a:b], d[a:b], None if dd is None else dd[a:b], query)

            list(self._pool.map(work, range(parts)))
        return np.asarray(out)

    def _traced(self, o, d, dd, query, output=0):
        """One query on this thread: an embreex call (more where rays pass alpha cut-outs)."""
        if self._prim_tested is not None:
            return self._traced_alpha(o, d, dd, query, output)
        return self._embree_call(o, d, dd, query, output)

    def _traced_alpha(self, o, d, dd, query, output):
        """A query through alpha-tested triangles: the opaque scene first (an occlusion
        test is then Embree's any-hit query), then the cut-outs' own small scene, up to
        the opaque hit: a ray that hits a cut-out passes it with probability 1 - alpha
        and goes on from just behind the hit.  Same results as ``_embree_call``.  (One
        scene of all triangles took every shadow ray through a closest-hit query and
        every pass of the walk through the whole level.)"""
        n = len(o)
        far = np.full(n, np.inf) if dd is None else np.asarray(dd, np.float64).copy()
        if self._mesh is None:
            with self._lock:
                self.rays += n
        if query == "OCCLUDED" and not output:
            blocked = np.zeros(n, bool)
            if self._mesh is not None:
                blocked = np.asarray(self._embree_call(o, d, dd, "OCCLUDED")) != -1
            rest = np.flatnonzero(~blocked)
            if len(rest):
                blocked[rest] = self._alpha_walk(o[rest], d[rest], far[rest])[0] >= 0
            return np.where(blocked, 0, -1).astype(np.int32)
        if self._mesh is not None:
            res = self._embree_call(o, d, dd, "INTERSECT", output=1)
            prim = np.array(res["primID"], np.int64)
            u = np.array(res["u"], np.float32)
            v = np.array(res["v"], np.float32)
            tfar = np.array(res["tfar"], np.float64)
        else:
            prim = np.full(n, -1, np.int64)
            u = np.zeros(n, np.float32)
            v = np.zeros(n, np.float32)
            tfar = far.copy()
        limit = np.where(prim >= 0, tfar, far)
        pa, ua, va, ta = self._alpha_walk(o, d, limit)
        take = pa >= 0
        prim[take], u[take], v[take], tfar[take] = pa[take], ua[take], va[take], ta[take]
        if query == "OCCLUDED":
            return np.where(prim >= 0, 0, -1).astype(np.int32)
        if output:
            return {"primID": prim.astype(np.int32), "u": u, "v": v, "tfar": tfar.astype(np.float32)}
        return prim.astype(np.int32)

    def _alpha_walk(self, o, d, limit):
        """(prim, u, v, t) per ray: the first cut-out hit nearer than ``limit`` that the
        ray does not pass (-1: none), in the global numbering, t from ``o``."""
        n = len(o)
        prim = np.full(n, -1, np.int64)
        u = np.zeros(n, np.float32)
        v = np.zeros(n, np.float32)
        t = np.zeros(n, np.float64)
        if n == 0 or self._alpha_mesh is None:
            return prim, u, v, t
        o32 = np.ascontiguousarray(o, np.float32)
        d32 = np.ascontiguousarray(d, np.float32)
        # Every ray once through the cut-outs' scene; the walk's state only for the few
        # that meet one (a whole-batch state cost more than the cut-outs' own query).
        act = np.flatnonzero(limit > 0)
        if not len(act):
            return prim, u, v, t
        whole = len(act) == n                           # (no copies of the batch)
        lim = limit if whole else limit[act]
        res = self._embree_alpha_call(o32 if whole else o32[act], d32 if whole else d32[act],
                                      np.where(np.isfinite(lim), lim, 3.0e38).astype(np.float32))
        pk = np.asarray(res["primID"], np.int64)
        h = pk >= 0
        if not h.any():
            return prim, u, v, t
        g = act[h]                                      # the rays that met a cut-out
        uk = np.asarray(res["u"], np.float32)[h]
        vk = np.asarray(res["v"], np.float32)[h]
        tk = np.asarray(res["tfar"], np.float64)[h]
        pk = pk[h] + self._n_opaque
        O, D, L = o32[g], d32[g], limit[g]
        cur = O.copy()
        inv_len = 1.0 / np.maximum(np.sqrt(np.einsum("ij,ij->i", D, D, dtype=np.float64)), 1e-30)
        done = np.zeros(len(g), np.float64)             # the distance walked so far
        live = np.arange(len(g))
        for k in range(MAX_ALPHA_PASSES + 1):
            if k:
                rem = L[live] - done[live]
                dd = np.where(np.isfinite(rem), rem, 3.0e38).astype(np.float32)
                res = self._embree_alpha_call(cur[live], D[live], dd)
                pk = np.asarray(res["primID"], np.int64)
                h = pk >= 0
                live, pk = live[h], pk[h] + self._n_opaque
                if not len(live):
                    break
                uk = np.asarray(res["u"], np.float32)[h]
                vk = np.asarray(res["v"], np.float32)[h]
                tk = np.asarray(res["tfar"], np.float64)[h]
            alpha = np.clip(self._alpha.lookup(self.prim_to_tri[pk], uk, vk), 0.0, 1.0)
            passes = _uniform(O[live], D[live], pk, k) >= alpha
            if k == MAX_ALPHA_PASSES:
                passes[:] = False
            stop = ~passes
            s_ = live[stop]
            gs = g[s_]
            prim[gs], u[gs], v[gs] = pk[stop], uk[stop], vk[stop]
            t[gs] = done[s_] + tk[stop]
            go = live[passes]
            step = tk[passes] + self._eps * inv_len[go]
            cur[go] += D[go] * step[:, None].astype(np.float32)
            done[go] += step
            live = go[done[go] < L[go]]
            if not len(live):
                break
        return prim, u, v, t

    def _embree_alpha_call(self, o, d, dd):
        """One closest-hit query on the cut-outs' scene (its time counted like
        _embree_call's; its rays are those of the query that walks them, counted once)."""
        return self._embree_call(o, d, dd, "INTERSECT", output=1, scene=self._embree_alpha,
                                 count=False)

    def _embree_call(self, o, d, dd, query, output=0, scene=None, count=True):
        """One embreex call on this thread, its CPU time, wall-clock cover and rays counted."""
        with self._lock:
            if not self._active:
                self._since = time.perf_counter()
            self._active += 1
        t0 = time.thread_time()
        if dd is not None:
            # Embree writes each ray's tfar back into the distances: on the caller's own
            # array, a query through alpha cut-outs then took the first hit's distance
            # for the ray's length, and every shadow ray that passed one transparent
            # leaf was unblocked (sunlight through Sponza's potted plants).
            dd = np.array(dd, np.float32)
        try:
            res = (scene or self._embree).run(o, d, dists=dd, query=query, output=output)
        finally:
            dt = time.thread_time() - t0
            with self._lock:
                self._active -= 1
                if not self._active:
                    self.wall_seconds += time.perf_counter() - self._since
                self.seconds += dt
                if count:                 # (not the cut-outs' passes of a ray counted once)
                    self.rays += len(o)
        return res

    def submit(self, origins, directions):
        """Queue rays for tracing (like ``intersect_prims``) on the ``threads - 1`` tracer
        threads, while the caller, the remaining thread, goes on; returns an object with
        ``done()`` and ``result()`` (the primitive ids).  With one thread it traces now."""
        o, d = _rays(origins), _rays(directions)
        if self.threads < 2 or self._empty or len(o) == 0:
            return _Done(self._run(o, d, None, "INTERSECT", serial=True))
        if self._tracer is None:
            self._tracer = ThreadPoolExecutor(self.threads - 1)
        return self._tracer.submit(self._traced, o, d, None, "INTERSECT")

    def map(self, func, items):
        """Run ``func`` over ``items`` on the caster's threads (in order, results in order).

        For work that generates rays, traces them with ``serial=True`` and reduces the
        hits itself, so NumPy work runs on all cores too.
        """
        if self._pool is None or len(items) < 2:
            return [func(it) for it in items]
        return list(self._pool.map(func, items))

    def intersect_prims(self, origins, directions, serial=False):
        """Embree primitive id per ray (-1 on miss): the rank among the valid triangles,
        i.e. ``prim_to_tri[id]`` is the PatchScene triangle."""
        return self._run(origins, directions, None, "INTERSECT", serial)

    def intersect_uv(self, origins, directions):
        """On the calling thread: (Embree primitive id or -1, u, v) per ray, in Embree's
        numbering (``prim_to_tri[id]`` is the PatchScene triangle); the hit point is
        (1-u-v) p0 + u p1 + v p2 of that triangle."""
        n = len(origins)
        if n == 0 or self._empty:
            return np.full(n, -1, np.int32), np.zeros(n, np.float32), np.zeros(n, np.float32)
        res = self._traced(_rays(origins), _rays(directions), None, "INTERSECT", output=1)
        return np.asarray(res["primID"]), np.asarray(res["u"]), np.asarray(res["v"])

    def intersect(self, origins, directions, serial=False):
        """Index of the first triangle hit by each ray (PatchScene numbering), -1 on miss.

        ``serial``: trace on the calling thread only (the caller is already one of several).
        """
        prim = self._run(origins, directions, None, "INTERSECT", serial).astype(np.int64)
        hit = prim >= 0
        out = np.full(len(prim), -1, np.int64)
        out[hit] = self.prim_to_tri[prim[hit]]
        return out

    def occluded(self, origins, directions, dists, serial=False):
        """True where something blocks the ray before ``dists``."""
        res = self._run(origins, directions, dists, "OCCLUDED", serial)
        return res != -1
