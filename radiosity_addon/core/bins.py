"""Sums by group, one column at a time (``np.bincount`` takes 1-D weights)."""
from __future__ import annotations

import numpy as np

__all__ = ["bincount_rows"]


def bincount_rows(index, values, n):
    """(n, C) the sums of the rows of ``values`` (M, C) per group ``index`` (M,): one
    ``np.bincount`` per column."""
    values = np.asarray(values)
    out = np.empty((n, values.shape[1]))
    for c in range(values.shape[1]):
        out[:, c] = np.bincount(index, weights=values[:, c], minlength=n)
    return out
