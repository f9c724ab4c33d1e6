"""Material terms and scalar expressions (as ``blender/materials.py`` reads them from
node trees), evaluated on arrays of samples: no bpy.

A term is ``(coef (3,), sources)``: the product of an RGB constant and the sources'
values; a term list is their sum.  A scalar expression is ``("CONST", v)``,
``("CHAN", terms, channel 0..2 or "LUM")``, ``("ALPHA", image source)`` or
``("MATH", operation, a, b, clamp)``.  What a source is, and how it is sampled, is the
caller's (``sample`` and ``sample_alpha``).
"""
from __future__ import annotations

import numpy as np

from .color import LUMINANCE

__all__ = ["evaluate", "evaluate_scalar"]


def evaluate(terms, n, sample) -> np.ndarray:
    """(n, 3) values of a term list; ``sample(source)`` returns (n, 3) source values."""
    out = np.zeros((n, 3))
    for coef, sources in terms:
        val = np.broadcast_to(coef, (n, 3))
        for src in sources:
            val = val * sample(src)
        out += val
    return out


def evaluate_scalar(expr, n, sample, sample_alpha) -> np.ndarray:
    """(n,) values of a scalar expression; ``sample`` as in :func:`evaluate`,
    ``sample_alpha(image source)`` (n,) alpha values."""
    kind = expr[0]
    if kind == "CONST":
        return np.full(n, expr[1])
    if kind == "ALPHA":
        return sample_alpha(expr[1])
    if kind == "CHAN":
        rgb = evaluate(expr[1], n, sample)
        return rgb @ LUMINANCE if expr[2] == "LUM" else rgb[:, expr[2]]
    _, op, a, b, clamp = expr
    a = evaluate_scalar(a, n, sample, sample_alpha)
    b = evaluate_scalar(b, n, sample, sample_alpha)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = {"ADD": lambda: a + b, "SUBTRACT": lambda: a - b, "MULTIPLY": lambda: a * b,
             "DIVIDE": lambda: np.where(b != 0, a / np.where(b != 0, b, 1), 0.0),
             "MINIMUM": lambda: np.minimum(a, b), "MAXIMUM": lambda: np.maximum(a, b),
             "POWER": lambda: np.nan_to_num(np.power(a, b)),
             "LESS_THAN": lambda: (a < b).astype(np.float64),
             "GREATER_THAN": lambda: (a > b).astype(np.float64)}[op]()
    return np.clip(v, 0.0, 1.0) if clamp else v
