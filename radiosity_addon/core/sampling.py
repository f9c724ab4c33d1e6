"""Sample generation: R_4 ray windows (stratified points on triangles and Nusselt (cosine)
directions in one table), tangent frames, hemicube cells.

All functions are vectorized over rays.  Stratification uses Roberts' R_d low-discrepancy
sequence with a random (seeded) Cranley-Patterson shift per patch, which stratifies any
number of samples per patch without a Python loop.
"""
from __future__ import annotations

import threading

import numpy as np

__all__ = ["r_sequence", "tangent_frames", "hemicube_cells", "r4_table", "r4_windows",
           "frames_of"]


def _phi(d: int) -> float:
    x = 2.0
    for _ in range(64):
        x = (1.0 + x) ** (1.0 / (d + 1))
    return x


_ALPHA = {d: (1.0 / _phi(d)) ** np.arange(1, d + 1) for d in (2, 4)}


def r_sequence(index, shift, dim: int = 4) -> np.ndarray:
    """Points k of the R_dim sequence, shifted (mod 1) per row: index (N,), shift (N, dim)."""
    k = np.asarray(index, np.float64)[:, None] + 1.0
    x = shift + k * _ALPHA[dim][None, :]
    x -= np.floor(x)
    return x


def tangent_frames(tri: np.ndarray, normal: np.ndarray):
    """Orthonormal (t, b) completing each normal, t along the first edge."""
    t = tri[:, 1] - tri[:, 0]
    t = t - np.einsum("ij,ij->i", t, normal)[:, None] * normal
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    b = np.cross(normal, t)
    return t, b


def hemicube_cells(resolution: int):
    """Cell-center directions (C,3, local frame, unnormalized) and delta form factors (C,).

    Top face z=1 with R x R cells over [-1,1]^2: dF = dA / (pi (x^2+y^2+1)^2).  Four
    side faces of R x R/2 cells over [-1,1] x [0,1]: dF = z dA / (pi (x^2+z^2+1)^2).
    The weights are normalized to sum to 1 (closure); their raw sum is returned too.
    """
    R = int(resolution)
    if R < 2 or R % 2:
        raise ValueError(f"hemicube resolution must be an even integer >= 2, got {resolution}")
    h = 2.0 / R
    c = -1.0 + h * (np.arange(R) + 0.5)
    x, y = np.meshgrid(c, c, indexing="ij")
    x, y = x.ravel(), y.ravel()
    top_dir = np.stack([x, y, np.ones_like(x)], axis=1)
    top_w = h * h / (np.pi * (x * x + y * y + 1.0) ** 2)
    zc = h * (np.arange(R // 2) + 0.5)
    s, z = np.meshgrid(c, zc, indexing="ij")
    s, z = s.ravel(), z.ravel()
    side_w = z * h * h / (np.pi * (s * s + z * z + 1.0) ** 2)
    one = np.ones_like(s)
    sides = [np.stack([one, s, z], 1), np.stack([-one, s, z], 1),
             np.stack([s, one, z], 1), np.stack([s, -one, z], 1)]
    dirs = np.concatenate([top_dir] + sides)
    w = np.concatenate([top_w] + [side_w] * 4)
    raw = float(w.sum())
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True), w / raw, raw


_TABLE = {"data": (0, None, None, None)}
_TABLE_LOCK = threading.Lock()


def r4_table(K: int):
    """The first K points of the unshifted R_4 sequence (float32), and cos / sin of
    2 pi times its last coordinate; cached and grown as needed (shared by all scenes and
    threads: the cache is swapped as one tuple, under a lock)."""
    n, base, cos_t, sin_t = _TABLE["data"]
    if K > n:
        with _TABLE_LOCK:
            n, base, cos_t, sin_t = _TABLE["data"]
            if K > n:
                K2 = max(int(K), 2 * n, 4096)
                b64 = r_sequence(np.arange(K2), np.zeros((K2, 4)), 4)
                n, base = K2, b64.astype(np.float32)
                cos_t = np.cos(2 * np.pi * b64[:, 3]).astype(np.float32)
                sin_t = np.sin(2 * np.pi * b64[:, 3]).astype(np.float32)
                _TABLE["data"] = (n, base, cos_t, sin_t)
    return base, cos_t, sin_t


_ROWS = {"data": None, "views": {}}


#: Number of window starts: fixed, so a shot's rays never depend on how large the table
#: has grown in this process.
R4_STARTS = 1 << 16


def r4_windows(n: int, raw: bool = False):
    """A read-only (R4_STARTS, n, 6) float32 view: window k holds points k .. k + n - 1 of
    the unshifted R_4 sequence as rows [1, b, c, x, y, z] (``raw``: (R4_STARTS, n, 4), the
    points themselves, the same windows).

    (1, b, c) are the barycentric weights of a uniform point on a triangle
    (v0 + b e1 + c e2), (x, y, z) a cosine-weighted direction in a patch's frame.  A
    window at a random start k is the first n points Cranley-Patterson shifted by
    frac(k alpha), a shift that the starts spread evenly over the 4-torus, so a shooter
    takes its n stratified samples with one block copy and no per-ray arithmetic.  The
    tables are cached and grown as needed (swapped under a lock); growing appends rows.
    """
    n = max(int(n), 1)
    view = _ROWS["views"].get((n, raw))
    if view is not None:
        return view
    need = R4_STARTS + n - 1
    data = _ROWS["data"]
    if data is None or len(data[0]) < need:
        with _TABLE_LOCK:
            data = _ROWS["data"]
            if data is None or len(data[0]) < need:
                # At first use, room for shots of up to 32k rays (a solver slice), so a
                # process builds the table once.
                K = max(need, R4_STARTS + (1 << 15), 2 * (0 if data is None else len(data[0])))
                x = r_sequence(np.arange(K), np.zeros((K, 4)), 4)
                su = np.sqrt(x[:, 0])
                r = np.sqrt(x[:, 2])
                phi = 2.0 * np.pi * x[:, 3]
                rows = np.stack([np.ones(K), su * (1.0 - x[:, 1]), su * x[:, 1],
                                 r * np.cos(phi), r * np.sin(phi),
                                 np.sqrt(np.maximum(0.0, 1.0 - x[:, 2]))], axis=1).astype(np.float32)
                pts = np.minimum(x, 1.0 - 2.0 ** -24).astype(np.float32)    # stays below 1
                rows.flags.writeable = pts.flags.writeable = False
                _ROWS["views"] = {}                  # (the views of the old tables go)
                data = _ROWS["data"] = (rows, pts)
    t = data[1] if raw else data[0]
    s0, s1 = t.strides
    view = np.lib.stride_tricks.as_strided(t, shape=(R4_STARTS, n, t.shape[1]),
                                           strides=(s0, s0, s1), writeable=False)
    if data is _ROWS["data"]:
        _ROWS["views"][(n, raw)] = view          # (a dict: safe to share between threads)
    return view


def frames_of(normals: np.ndarray) -> np.ndarray:
    """(M,3,3) float32 rows (t, b, n): an orthonormal frame around each unit normal."""
    n = np.asarray(normals, np.float64)
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    # t = a x n / |a x n| with a = (0,1,0) where |n_x| > 0.9, else (1,0,0); b = n x t.
    # Written out per component (np.cross on (M,3) rows costs 2.5x as much; same bits).
    big = np.abs(nx) > 0.9
    t0, t1, t2 = np.where(big, nz, 0.0), np.where(big, 0.0, -nz), np.where(big, -nx, ny)
    s = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    t0, t1, t2 = t0 / s, t1 / s, t2 / s
    out = np.empty((len(n), 3, 3), np.float32)
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = t0, t1, t2
    out[:, 1, 0] = ny * t2 - nz * t1
    out[:, 1, 1] = nz * t0 - nx * t2
    out[:, 1, 2] = nx * t1 - ny * t0
    out[:, 2] = n
    return out


def morton_keys(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """Z-order (Morton) key per point, ``bits`` per axis over the points' bounding box.

    Sorting shooters by it makes consecutive rays start close together, which keeps
    Embree's traversal in cache (about 1.8x faster at 1M triangles).
    """
    p = np.asarray(points, np.float64)
    if len(p) == 0:
        return np.zeros(0, np.int64)
    lo, hi = p.min(0), p.max(0)
    q = ((p - lo) / np.maximum(hi - lo, 1e-30) * ((1 << bits) - 1)).astype(np.int64)
    key = np.zeros(len(p), np.int64)
    for b in range(bits):                       # a loop over bits, not over points
        for axis in range(3):
            key |= ((q[:, axis] >> b) & 1) << (3 * b + axis)
    return key
