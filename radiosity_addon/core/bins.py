"""Sums by group, one column at a time (``np.bincount`` takes 1-D weights)."""
from __future__ import annotations

import numpy as np

__all__ = ["bincount_rows", "unique_rows"]


def bincount_rows(index, values, n):
    """(n, C) the sums of the rows of ``values`` (M, C) per group ``index`` (M,): one
    ``np.bincount`` per column."""
    values = np.asarray(values)
    out = np.empty((n, values.shape[1]))
    for c in range(values.shape[1]):
        out[:, c] = np.bincount(index, weights=values[:, c], minlength=n)
    return out


def unique_rows(a, return_inverse=False):
    """``np.unique(a, axis=0)`` for an (n, k) array (the same rows, in the same
    lexicographic order, and the same inverse): integer rows whose ranges fit by one
    int64 key per row, other rows by one ``np.lexsort`` over their columns.  NumPy's
    axis path sorts the rows as structured records, 4-5x slower on the millions of edges
    of a big scene (3M edges: 3.7 -> 0.76 s; the 1M-triangle atrium's shading points
    14.8 -> 9.6 s)."""
    a = np.asarray(a)
    if a.ndim != 2:
        raise ValueError("unique_rows: a must be 2-D")
    n = len(a)
    if n == 0:
        out = a[:0]
        return (out, np.zeros(0, np.int64)) if return_inverse else out
    if a.dtype.kind in "iu" and a.shape[1] > 0:
        # Integers whose ranges fit: one int64 key per row, column 0 most significant.
        lo = a.min(axis=0).astype(np.int64)
        span = a.max(axis=0).astype(np.int64) - lo + 1
        if float(np.prod(span.astype(np.float64))) < 2.0 ** 62:
            key = np.zeros(n, np.int64)
            for c in range(a.shape[1]):
                key *= span[c]
                key += a[:, c].astype(np.int64) - lo[c]
            _, first, inv = np.unique(key, return_index=True, return_inverse=True)
            uniq = a[first]
            return (uniq, inv.ravel().astype(np.int64)) if return_inverse else uniq
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.empty(n, bool)
    new[0] = True
    np.any(s[1:] != s[:-1], axis=1, out=new[1:])
    uniq = s[new]
    if not return_inverse:
        return uniq
    inv = np.empty(n, np.int64)
    inv[order] = np.cumsum(new) - 1
    return uniq, inv
