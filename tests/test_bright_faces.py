"""Light reflected by a small, very bright face onto a coarse surface, against Cycles
(issue 17: lights up close and what they light).

A 0.4 m white panel (8 x 8 quads) hangs 0.4 m over a floor of 1 m cells, a point lamp
3 cm under it: the panel's underside is a "bright face" (core/bright.py), shot onto the
floor's vertices as well as gathered.  A shot ray counts on a vertex's hat function; the
whole hat of a 1 m cell read the mean of the panel's light over a metre, and the vertex
under the panel baked 17 % dark, its neighbours 30-70 % off (68 % per vertex).  The hat
is now shrunk about the vertex to about 0.15 x the distance the shot rays came from
(core.bright.KERNEL_REACH).  Per vertex against two Cycles bakes (seeds 1 and 2),
noise-corrected: sqrt(mean((X - R1)(X - R2))) / mean(R).

    pytest -s tests/test_bright_faces.py     # prints the numbers
"""

import numpy as np
import pytest

from conftest import color_array, diffuse, grid_mesh

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from cycles_ref import cycles_bake  # noqa: E402


def _panel_over_coarse_floor(bpy, quads=8):
    sc = bpy.context.scene
    sc.world = bpy.data.worlds.new("Black")
    white = diffuse(bpy, "White", (0.8, 0.8, 0.8))
    floor = grid_mesh(bpy, "Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), n=4, material=white)
    grid_mesh(bpy, "Panel", (-0.2, -0.2, 0.4), (0, 0.4, 0), (0.4, 0, 0), n=quads, material=white)
    ld = bpy.data.lights.new("Lamp", "POINT")
    ld.energy, ld.shadow_soft_size = 100.0, 0.0
    lo = bpy.data.objects.new("Lamp", ld)
    lo.location = (0.05, 0.0, 0.37)
    sc.collection.objects.link(lo)
    return sc, floor


@pytest.mark.parametrize("quads", [8, 2])
def test_bright_panel_lights_a_coarse_floor_per_vertex(bpy_clean, quads):
    """``quads`` 2: the panel itself coarse, the lamp's hot spot 3 cm under it between
    its corners.  The light it shoots was the corners' blend: 21 % of it was missing on
    the floor (mean 0.79); it is now the light at each shot ray's origin."""
    bpy = bpy_clean
    sc, floor = _panel_over_coarse_floor(bpy, quads)
    r1 = cycles_bake(bpy, [floor], samples=2048, seed=1)["Floor"]
    r2 = cycles_bake(bpy, [floor], samples=2048, seed=2)["Floor"]
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    # Three seeds' mean: nearly all of the per-vertex error is the vertex under the panel
    # (32x the others'), whose own spread from seed to seed is 2-3 % (12 seeds); one seed
    # passed or failed the 10 % below by the luck of its sample pattern.
    X = 0
    for seed in range(3):
        st = BakeSettings.from_scene(sc, domain="POINT", show_in_viewport=False)
        st.seed = seed
        bake(sc, settings=st)
        X = X + color_array(floor.data, st.attribute_name)[:, :3].astype(np.float64) / 3
    R = 0.5 * (r1 + r2)
    err = float(np.sqrt(max(np.mean((X - r1) * (X - r2)), 0.0)) / R.mean())
    ratio = float(X.mean() / R.mean())
    P = np.array([floor.matrix_world @ v.co for v in floor.data.vertices])
    c = int(np.argmin(np.linalg.norm(P, axis=1)))           # the vertex under the panel
    under = float(X[c].sum() / R[c].sum())
    print(f"\n[bright faces] {quads} x {quads} panel over a coarse floor: noise-corrected RMSE {err:.4f}, "
          f"add-on/Cycles {ratio:.4f}, vertex under the panel {under:.4f}")
    assert err < 0.10, err
    assert abs(ratio - 1) < 0.03, ratio
    assert abs(under - 1) < 0.05, under
