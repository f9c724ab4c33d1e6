"""The share of a Principled BSDF's base color that its diffuse lobe shows and passes on.

Inputs, in this order everywhere (``values``): metallic, transmission, roughness, IOR,
specular IOR level, coat weight, coat roughness, coat IOR.  :func:`factors` takes floats
(a material with constant inputs), :func:`factor_array` arrays (inputs driven by
textures, read per corner or face); both give the same numbers.

- *transport*, the light passed on to the rest of the scene: the base color itself
  (times 1 - transmission), standing in for the diffuse lobe plus the gloss; a metal
  passes its base color on as gloss.
- *display*, what Cycles' bake shows: what metallic, transmission, the specular layer
  seen from the normal and the coat leave of the diffuse base.
"""
from __future__ import annotations

import numpy as np

__all__ = ["KEEP", "KEEP_F0", "KEEP_ROUGHNESS", "f0", "f0_array", "specular_keep",
           "specular_keep_array", "factors", "factor_array"]

#: The share of a Principled BSDF's light that its diffuse base keeps under the specular
#: layer, as Cycles bakes it (it weights the diffuse lobe by the layer's albedo seen from
#: the surface normal, whatever the light's direction).  Measured with Cycles' own bake
#: (a white plane under a sun, 4.2 and 5.0 agree) over roughness x F0, where
#: F0 = ((IOR - 1) / (IOR + 1))^2 * 2 * Specular IOR Level.
KEEP_ROUGHNESS = np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
KEEP_F0 = np.array([0.0, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.0])
KEEP = np.array([
    (1.00000, 0.98000, 0.96000, 0.92000, 0.84000, 0.68000, 0.36000, 0.00000),
    (1.00000, 0.98000, 0.96000, 0.92000, 0.84000, 0.68000, 0.36000, 0.00000),
    (1.00000, 0.98000, 0.96000, 0.92001, 0.84001, 0.68002, 0.36002, 0.00000),
    (1.00000, 0.98002, 0.96004, 0.92010, 0.84020, 0.68037, 0.36041, 0.00000),
    (1.00000, 0.98011, 0.96025, 0.92054, 0.84111, 0.68201, 0.36222, 0.00000),
    (1.00000, 0.98043, 0.96094, 0.92197, 0.84394, 0.68701, 0.36783, 0.00000),
    (1.00000, 0.98125, 0.96262, 0.92535, 0.85051, 0.69858, 0.38111, 0.00000),
    (1.00000, 0.98283, 0.96579, 0.93163, 0.86253, 0.71976, 0.40639, 0.00000),
    (1.00000, 0.98520, 0.97048, 0.94079, 0.87998, 0.75088, 0.44574, 0.00000),
    (1.00000, 0.98801, 0.97601, 0.95158, 0.90063, 0.78854, 0.49724, 0.00000),
    (1.00000, 0.99080, 0.98149, 0.96228, 0.92134, 0.82747, 0.55605, 0.00000),
    (1.00000, 0.99320, 0.98621, 0.97159, 0.93969, 0.86329, 0.61682, 0.00000)])


def specular_keep(roughness, f0):
    """Bilinear lookup in KEEP (floats)."""
    r = float(np.clip(roughness, 0.0, 1.0))
    f = float(np.clip(f0, 0.0, 1.0))
    by_f0 = np.array([np.interp(f, KEEP_F0, row) for row in KEEP])
    return float(np.interp(r, KEEP_ROUGHNESS, by_f0))


def specular_keep_array(roughness, f0):
    """:func:`specular_keep` for arrays (bilinear in the same table)."""
    r = np.clip(np.asarray(roughness, np.float64), 0.0, 1.0)
    f = np.clip(np.asarray(f0, np.float64), 0.0, 1.0)
    by_f0 = np.stack([np.interp(f, KEEP_F0, row) for row in KEEP])          # (R, n)
    i = np.clip(np.searchsorted(KEEP_ROUGHNESS, r, side="right") - 1, 0, len(KEEP_ROUGHNESS) - 2)
    w = (r - KEEP_ROUGHNESS[i]) / (KEEP_ROUGHNESS[i + 1] - KEEP_ROUGHNESS[i])
    cols = np.arange(len(r))
    return by_f0[i, cols] * (1.0 - w) + by_f0[i + 1, cols] * w


def f0(ior, level=0.5):
    """Normal-incidence reflectance of the specular layer: ((IOR - 1) / (IOR + 1))^2 x 2 x
    Specular IOR Level, at most 1 (floats)."""
    ior = max(float(ior), 1.0)
    return min(((ior - 1.0) / (ior + 1.0)) ** 2 * 2.0 * max(float(level), 0.0), 1.0)


def f0_array(ior, level):
    """:func:`f0` for arrays."""
    ior = np.maximum(ior, 1.0)
    return np.minimum(((ior - 1.0) / (ior + 1.0)) ** 2 * 2.0 * np.maximum(level, 0.0), 1.0)


def factors(values):
    """(transport, display) factors (floats) on the base color, from the eight input
    values (floats)."""
    metallic, transmission, roughness, ior, level, coat, coat_rough, coat_ior = values
    metallic = min(max(metallic, 0.0), 1.0)
    transmission = min(max(transmission, 0.0), 1.0)
    dielectric = (1.0 - metallic) * (1.0 - transmission)
    keep = specular_keep(roughness, f0(ior, level))
    coat = min(max(coat, 0.0), 1.0)
    if coat > 0:
        keep *= 1.0 - coat * (1.0 - specular_keep(coat_rough, f0(coat_ior)))
    return dielectric + metallic * (1.0 - transmission), dielectric * keep


def factor_array(which, values):
    """(n,) ``which`` ("transport" or "display") factor from the eight input values, (n,)
    arrays each: :func:`factors` per sample."""
    metallic, transmission, roughness, ior, level, coat, coat_rough, coat_ior = values
    metallic = np.clip(metallic, 0.0, 1.0)
    transmission = np.clip(transmission, 0.0, 1.0)
    dielectric = (1.0 - metallic) * (1.0 - transmission)
    if which == "transport":
        return dielectric + metallic * (1.0 - transmission)
    keep = specular_keep_array(roughness, f0_array(ior, level))
    coat = np.clip(coat, 0.0, 1.0)
    keep = keep * (1.0 - coat * (1.0 - specular_keep_array(coat_rough, f0_array(coat_ior, 0.5))))
    return dielectric * keep
