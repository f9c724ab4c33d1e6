"""The share of a Principled BSDF's base color that its diffuse lobe shows and passes on.

Inputs, in this order everywhere (``values``): metallic, transmission, roughness, IOR,
specular IOR level, coat weight, coat roughness, coat IOR.  :func:`factors` takes floats
(a material with constant inputs), :func:`factor_array` arrays (inputs driven by
textures, read per corner or face); both give the same numbers.

- *transport*, the light passed on to the rest of the scene: what the diffuse base keeps
  under the specular layer (GLOSS_KEEP) times the base color, plus the layer's own
  reflection, white (GLOSS): Cycles' path tracer carries both to the next surface, and
  its Diffuse bake there counts both.  A metal passes its base color on as gloss; glass
  passes nothing on.
- *display*, what Cycles' bake shows: what metallic, transmission, the specular layer
  seen from the normal and the coat leave of the diffuse base.
"""
from __future__ import annotations

import numpy as np

__all__ = ["KEEP", "KEEP_F0", "KEEP_ROUGHNESS", "GLOSS", "GLOSS_KEEP", "f0", "f0_array",
           "specular_keep", "specular_keep_array", "transport_layer", "transport_layer_array",
           "factors", "factor_array", "lobe", "LOBE"]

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


#: What a Principled BSDF passes on to the rest of the scene, per unit of incident light
#: spread over the hemisphere (as the light a surface receives from a room is): the
#: specular layer's own reflection, GLOSS (white; the cosine-weighted mean of its
#: directional albedo), plus GLOSS_KEEP times the base color (the diffuse base under the
#: layer).  On the KEEP grid (roughness x F0).  Measured with Cycles' own bake (5.0): a
#: closed box whose walls emit 1 and reflect, its Diffuse pass (direct + indirect, no
#: color) the incident radiance L = 1 / (1 - R), so R = 1 - 1 / L; base colors 0.0005
#: and 0.5 give the two terms (base 0.15 agrees within 1 %).  A dark material's gloss is
#: much of what it passes on: base 0.15 at the defaults (roughness 0.5, F0 0.04) passes
#: on 0.188, not 0.15 -- the walls of a sunlit room of it got 2.2x the bounced light in
#: Cycles with the specular layer as without, and the add-on, which passed the base
#: color on, baked them 10 % dark.
GLOSS = np.array([
    (0.00000, 0.03094, 0.04887, 0.07925, 0.13392, 0.23837, 0.45569, 1.00000),
    (0.00000, 0.03094, 0.04887, 0.07926, 0.13392, 0.23839, 0.45573, 1.00000),
    (0.00000, 0.03095, 0.04889, 0.07928, 0.13398, 0.23848, 0.45596, 1.00000),
    (0.00000, 0.03098, 0.04895, 0.07942, 0.13426, 0.24445, 0.45857, 1.00000),
    (0.00000, 0.03103, 0.04905, 0.07966, 0.13478, 0.24613, 0.48065, 1.00000),
    (0.00000, 0.03110, 0.04922, 0.08000, 0.13599, 0.24925, 0.48870, 1.00000),
    (0.00000, 0.03119, 0.04943, 0.08049, 0.13743, 0.25413, 0.50554, 1.00000),
    (0.00000, 0.03128, 0.04968, 0.08117, 0.13984, 0.25970, 0.53398, 1.00000),
    (0.00000, 0.02862, 0.04618, 0.07705, 0.13494, 0.25711, 0.52096, 1.00000),
    (0.00000, 0.02266, 0.03762, 0.06488, 0.11661, 0.22922, 0.50895, 1.00000),
    (0.00000, 0.01802, 0.03068, 0.05409, 0.09921, 0.20170, 0.46115, 1.00000),
    (0.00000, 0.01433, 0.02481, 0.04458, 0.08346, 0.16881, 0.40718, 1.00000),])
GLOSS_KEEP = np.array([
    (1.00000, 0.90449, 0.87744, 0.83790, 0.77682, 0.65665, 0.39278, 0.00000),
    (1.00000, 0.90537, 0.87820, 0.83888, 0.77773, 0.65744, 0.39349, 0.00000),
    (1.00000, 0.90772, 0.88061, 0.84081, 0.77953, 0.65947, 0.39445, 0.00000),
    (1.00000, 0.91698, 0.88973, 0.84968, 0.78744, 0.65526, 0.39629, 0.00000),
    (1.00000, 0.92851, 0.90166, 0.86260, 0.79887, 0.66385, 0.36994, 0.00000),
    (1.00000, 0.94044, 0.91507, 0.87566, 0.81198, 0.67552, 0.38745, 0.00000),
    (1.00000, 0.95075, 0.92701, 0.88945, 0.82585, 0.68937, 0.40375, 0.00000),
    (1.00000, 0.95985, 0.93879, 0.90381, 0.84124, 0.71113, 0.41458, 0.00000),
    (1.00000, 0.96826, 0.95068, 0.91970, 0.86370, 0.74141, 0.51630, 0.00000),
    (1.00000, 0.97519, 0.96017, 0.93256, 0.88210, 0.76866, 0.50758, 0.00000),
    (1.00000, 0.98045, 0.96729, 0.94418, 0.90042, 0.79699, 0.55644, 0.00000),
    (1.00000, 0.98426, 0.97237, 0.95343, 0.91591, 0.83367, 0.61511, 0.00000),])


def _bilinear(table, roughness, f0):
    """Bilinear lookup of ``table`` on the KEEP grid (floats)."""
    return float(_bilinear_array(table, np.array([roughness], np.float64), np.array([f0], np.float64))[0])


def _bilinear_array(table, roughness, f0):
    """Bilinear lookup of ``table`` on the KEEP grid, (n,) arrays."""
    r = np.clip(np.asarray(roughness, np.float64), 0.0, 1.0)
    f = np.clip(np.asarray(f0, np.float64), 0.0, 1.0)
    table = np.asarray(table, np.float64)
    i = np.clip(np.searchsorted(KEEP_ROUGHNESS, r, side="right") - 1, 0, len(KEEP_ROUGHNESS) - 2)
    w = (r - KEEP_ROUGHNESS[i]) / (KEEP_ROUGHNESS[i + 1] - KEEP_ROUGHNESS[i])
    j = np.clip(np.searchsorted(KEEP_F0, f, side="right") - 1, 0, len(KEEP_F0) - 2)
    x = (f - KEEP_F0[j]) / (KEEP_F0[j + 1] - KEEP_F0[j])
    # (Four table entries a sample: a lookup per grid row costs 12 passes over the samples,
    # and a ray hit on a textured Principled face reads four of these.)
    lo = table[i, j] * (1.0 - x) + table[i, j + 1] * x
    hi = table[i + 1, j] * (1.0 - x) + table[i + 1, j + 1] * x
    return lo * (1.0 - w) + hi * w


def transport_layer(roughness, f0):
    """(keep, gloss) of a specular layer for the light passed on (GLOSS_KEEP, GLOSS);
    keep + gloss at most 1 (a white base passes on no more than it receives: the
    furnace's noise near F0 0.64 measured up to 1.037)."""
    g = _bilinear(GLOSS, roughness, f0)
    return min(_bilinear(GLOSS_KEEP, roughness, f0), 1.0 - g), g


def transport_layer_array(roughness, f0):
    """:func:`transport_layer` for arrays."""
    g = _bilinear_array(GLOSS, roughness, f0)
    return np.minimum(_bilinear_array(GLOSS_KEEP, roughness, f0), 1.0 - g), g


def specular_keep(roughness, f0):
    """Bilinear lookup in KEEP (floats)."""
    return _bilinear(KEEP, roughness, f0)


def specular_keep_array(roughness, f0):
    """:func:`specular_keep` for arrays (bilinear in the same table)."""
    return _bilinear_array(KEEP, roughness, f0)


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
    """(transport, display, gloss) from the eight input values (floats): the transport
    and display factors on the base color, and the white gloss passed on besides (the
    light passed on is transport x base + gloss)."""
    metallic, transmission, roughness, ior, level, coat, coat_rough, coat_ior = values
    metallic = min(max(metallic, 0.0), 1.0)
    transmission = min(max(transmission, 0.0), 1.0)
    dielectric = (1.0 - metallic) * (1.0 - transmission)
    keep = specular_keep(roughness, f0(ior, level))
    t_keep, t_gloss = transport_layer(roughness, f0(ior, level))
    coat = min(max(coat, 0.0), 1.0)
    c_keep, c_gloss = 1.0, 0.0
    if coat > 0:
        keep *= 1.0 - coat * (1.0 - specular_keep(coat_rough, f0(coat_ior)))
        ck, cg = transport_layer(coat_rough, f0(coat_ior))
        c_keep, c_gloss = 1.0 - coat * (1.0 - ck), coat * cg
    transport = (dielectric * t_keep + metallic * (1.0 - transmission)) * c_keep
    return transport, dielectric * keep, dielectric * t_gloss * c_keep + c_gloss


#: The sources of a layer's lobe (core.gloss), terms of one color channel each: the
#: dielectric layer's weight w, (w + m) x roughness, w x F0 and the metal's weight m
#: (mixed shaders mix them; the export divides).  The metal's color is m x base.
LOBE = ("lobe_w", "lobe_wr", "lobe_wf", "lobe_m")


def lobe(values):
    """(w, roughness, F0, m) of the specular lobes (floats): w the dielectric layer's
    weight, m the metal's (what metallic, transmission and a coat leave of them;
    core.gloss)."""
    metallic, transmission, roughness, ior, level, coat, coat_rough, coat_ior = values
    metallic = min(max(metallic, 0.0), 1.0)
    transmission = min(max(transmission, 0.0), 1.0)
    coat = min(max(coat, 0.0), 1.0)
    c_keep = 1.0 - coat * (1.0 - transport_layer(coat_rough, f0(coat_ior))[0]) if coat > 0 else 1.0
    return ((1.0 - metallic) * (1.0 - transmission) * c_keep, min(max(float(roughness), 0.0), 1.0),
            f0(ior, level), metallic * (1.0 - transmission) * c_keep)


def factor_array(which, values, memo=None):
    """(n,) ``which`` ("transport", "display" or "gloss") from the eight input values, (n,)
    arrays each: :func:`factors` per sample.  ``memo`` (dict): the layers' table lookups,
    kept for another ``which`` of the same values."""
    metallic, transmission, roughness, ior, level, coat, coat_rough, coat_ior = values
    metallic = np.clip(metallic, 0.0, 1.0)
    transmission = np.clip(transmission, 0.0, 1.0)
    dielectric = (1.0 - metallic) * (1.0 - transmission)
    coat = np.clip(coat, 0.0, 1.0)
    if which in LOBE:
        ck = transport_layer_array(coat_rough, f0_array(coat_ior, 0.5))[0] if np.any(coat > 0) else 0.0
        c_keep = 1.0 - coat * (1.0 - ck)
        w = dielectric * c_keep
        m = metallic * (1.0 - transmission) * c_keep
        if which == "lobe_w":
            return w
        if which == "lobe_wr":
            return (w + m) * np.clip(roughness, 0.0, 1.0)
        if which == "lobe_m":
            return m
        return w * f0_array(ior, level)
    if which in ("transport", "gloss"):
        memo = {} if memo is None else memo
        if "layers" not in memo:
            t_keep, t_gloss = transport_layer_array(roughness, f0_array(ior, level))
            if np.any(coat > 0):
                ck, cg = transport_layer_array(coat_rough, f0_array(coat_ior, 0.5))
            else:                         # (no coat: nothing of it to look up)
                ck = cg = 0.0
            memo["layers"] = (t_keep, t_gloss, ck, cg)
        t_keep, t_gloss, ck, cg = memo["layers"]
        c_keep = 1.0 - coat * (1.0 - ck)
        if which == "transport":
            return (dielectric * t_keep + metallic * (1.0 - transmission)) * c_keep
        return dielectric * t_gloss * c_keep + coat * cg
    keep = specular_keep_array(roughness, f0_array(ior, level))
    keep = keep * (1.0 - coat * (1.0 - specular_keep_array(coat_rough, f0_array(coat_ior, 0.5))))
    return dielectric * keep
