"""Issue 16: no silent wrong bakes, no lost edits, the same colors on every machine.

Fault injection through the core, the CLI (a subprocess with the venv's Python) and the
operator: each case asserts the exit status or error, the message, the input file's bytes
and any existing attribute.  Core tests run without bpy; the others skip without it.
"""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, color_array, cornell_box, emission, grid_mesh

from radiosity_addon.core import PatchScene, PointLight, corner_radiance, solve
from radiosity_addon.core.raycast import RayCaster, embree_available
from radiosity_addon.core.scenes import room_with_boxes

needs_embree = pytest.mark.skipif(not embree_available(), reason="embreex is not installed")


# ---------------------------------------------------------------- helpers
def run_cli(*args, timeout=180, env=None):
    cmd = [sys.executable, "-m", "radiosity_addon.cli"] + [str(a) for a in args]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout,
                          env=env)


def digest(path):
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def last_line(res):
    return res.stderr.strip().splitlines()[-1] if res.stderr.strip() else ""


# ---------------------------------------------------------------- 4. thread count
def _open_room():
    """Lights, an emissive panel, a sky (the room has no ceiling) and two-sided faces."""
    ps = room_with_boxes(1200, seed=1)
    keep = ps.centroid[:, 2] < 2.99                      # drop the ceiling: the sky comes in
    keep |= ps.emission.max(axis=1) > 0
    t = ps.triangles[keep]
    return PatchScene(ps.vertices, t, ps.reflectance[keep], ps.emission[keep],
                      lights=[PointLight(position=[5.0, 4.0, 2.0], power=[300.0, 250.0, 200.0])],
                      sky=[0.2, 0.3, 0.4], two_sided=True, two_sided_emission=True)


@needs_embree
def test_colors_do_not_depend_on_thread_count():
    """The same scene, settings and seed give bit-identical patch radiosity and corner
    colors with 1, 2, 3 and 8 threads (lights, sky, emitters, two-sided, final gather)."""
    ps = _open_room()
    ref = None
    for threads in (1, 2, 3, 8):
        sol = solve(ps, seed=3, threads=threads, rays_per_patch=32, tolerance=0.05)
        with RayCaster(ps, threads) as caster:
            L = corner_radiance(ps, sol, 30.0, samples=4, seed=3, caster=caster,
                                final_gather=2, gather_samples=8)
        assert np.isfinite(L).all() and L.max() > 0
        if ref is None:
            ref = (sol.radiosity, L)
            continue
        np.testing.assert_array_equal(sol.radiosity, ref[0], err_msg=f"{threads} threads: radiosity")
        np.testing.assert_array_equal(L, ref[1], err_msg=f"{threads} threads: corner colors")


def _lit_open_box(bpy, n=8):
    """The Cornell box without its front wall, a point lamp and a blue-grey World."""
    obs = cornell_box(bpy, n=n)
    bpy.data.objects.remove(obs.pop("Front"))
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy = 40.0
    lamp.location = (0.3, -0.2, 1.2)
    bpy.context.scene.collection.objects.link(lamp)
    world = bpy.data.worlds.new("Sky")
    world.color = (0.2, 0.25, 0.3)
    bpy.context.scene.world = world
    return obs


@pytest.mark.blender
def test_bake_threads_setting_gives_identical_colors(bpy_clean):
    from radiosity_addon.blender.pipeline import BakeError, BakeSettings, bake

    bpy = bpy_clean
    obs = _lit_open_box(bpy)
    scene = bpy.context.scene
    ref = None
    for threads in (1, 2, 3, 8):
        st = BakeSettings.from_scene(scene, rays_per_patch=32, tolerance=0.05, direct_samples=8,
                                     gather_samples=16, show_in_viewport=False, threads=threads)
        bake(scene, settings=st)
        got = {n: color_array(ob.data, "Radiosity").copy() for n, ob in obs.items()}
        if ref is None:
            ref = got
        for n in ref:
            np.testing.assert_array_equal(got[n], ref[n], err_msg=f"{n}, {threads} threads")
    assert hasattr(scene.radiosity, "threads") and scene.radiosity.threads == 0
    with pytest.raises(BakeError, match=r"threads must lie in \[0, 1024\]"):
        BakeSettings.from_scene(scene, threads=-1).validate()
