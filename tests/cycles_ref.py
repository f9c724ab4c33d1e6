"""Cycles' own bake of the current scene, as an oracle for the add-on's colors.

    from cycles_ref import cycles_bake, rel_rmse
    ref = cycles_bake(bpy, [floor], samples=256)        # {name: (N,3)} per vertex

The recipe (measured on a 2-core machine with the bpy 4.2/5.0/5.3 wheels): Cycles on the
CPU, ``bake(type='COMBINED', target='VERTEX_COLORS', pass_filter={'EMIT', 'DIRECT',
'INDIRECT', 'DIFFUSE'})`` on every target at once (each needs an active color attribute),
adaptive sampling, denoising and both clamps off, 32 bounces of every kind.  No camera is
needed.  A 10x10 plane under one light takes ~0.03 s at 64 samples; Cycles evaluates one
path per sample at each corner's vertex position, and a POINT attribute gets the mean of
the corners.  Materials should be Diffuse BSDFs (a Principled BSDF's specular layer takes
energy from its diffuse lobe; the add-on reads its base color as the albedo).
"""

from __future__ import annotations

import time

import numpy as np

PASSES = {"EMIT", "DIRECT", "INDIRECT", "DIFFUSE"}


def configure(bpy, samples=256, seed=0, bounces=32):
    """Set the scene's Cycles settings for an unbiased, unclamped, undenoised bake."""
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    c = sc.cycles
    c.device = "CPU"
    c.samples = int(samples)
    c.seed = int(seed)
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.sample_clamp_direct = 0.0
    c.sample_clamp_indirect = 0.0
    c.max_bounces = bounces
    c.diffuse_bounces = bounces
    c.glossy_bounces = bounces
    c.transmission_bounces = bounces
    c.transparent_max_bounces = bounces
    c.volume_bounces = 0
    c.caustics_reflective = True
    c.caustics_refractive = True
    if hasattr(c, "use_light_tree"):
        c.use_light_tree = True
    if hasattr(sc.render, "threads_mode"):
        sc.render.threads_mode = "AUTO"
    return sc


def cycles_bake(bpy, objects, *, samples=256, seed=0, domain="POINT", bounces=32,
                name="_CyclesRef", timing=None, bake_type="COMBINED", pass_filter=None):
    """Bake ``objects`` (mesh objects) with Cycles; {object name: (N, 3) float64}.

    ``domain`` POINT gives one value per vertex (Cycles' mean of the corners), CORNER one
    per face corner.  The temporary attribute is removed and each mesh's active color
    attribute restored afterwards.  ``timing``: a list that receives the bake's seconds.
    """
    sc = configure(bpy, samples, seed, bounces)
    vl = bpy.context.view_layer
    saved = []
    for ob in objects:
        ca = ob.data.color_attributes
        saved.append(ca.active_color_name)
        if ca.get(name) is not None:
            ca.remove(ca[name])
        ca.new(name, "FLOAT_COLOR", domain)
        ca.active_color_name = name
    for ob in sc.objects:
        ob.select_set(False)
    for ob in objects:
        ob.select_set(True)
    vl.objects.active = objects[0]
    t0 = time.perf_counter()
    bpy.ops.object.bake(type=bake_type, target="VERTEX_COLORS",
                        pass_filter=PASSES if pass_filter is None else set(pass_filter))
    if timing is not None:
        timing.append(time.perf_counter() - t0)
    out = {}
    for ob, active in zip(objects, saved):
        ca = ob.data.color_attributes
        attr = ca[name]
        buf = np.empty(len(attr.data) * 4, np.float32)
        attr.data.foreach_get("color", buf)
        out[ob.name] = buf.reshape(-1, 4)[:, :3].astype(np.float64)
        ca.remove(attr)
        if active and ca.get(active) is not None:
            ca.active_color_name = active
    return out


def rel_rmse(x, ref):
    """sqrt(mean((x - ref)^2)) / mean(ref) over all values."""
    x = np.asarray(x, np.float64)
    ref = np.asarray(ref, np.float64)
    return float(np.sqrt(np.mean((x - ref) ** 2)) / np.mean(ref))


def noise_estimate(bpy, objects, *, samples, **kw):
    """Relative RMSE noise of one Cycles bake, from two bakes with different seeds."""
    a = cycles_bake(bpy, objects, samples=samples, seed=1, **kw)
    b = cycles_bake(bpy, objects, samples=samples, seed=2, **kw)
    A = np.concatenate([a[o.name] for o in objects])
    B = np.concatenate([b[o.name] for o in objects])
    return rel_rmse(A, B) / np.sqrt(2.0)
