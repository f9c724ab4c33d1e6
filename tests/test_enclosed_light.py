"""A lamp inside a closed object, against Cycles (issue 17: light in enclosing geometry).

The sofa of a real interior: a closed, welded base box (its faces look out, as a
modelled object's do) with a point lamp inside it, and a back cushion box cut into the
base.  The cushion's vertices inside the base see only the base's inside -- the backs of
its faces -- and the lamp.  Before, those backs were taken for the inside of a solid (every
ray from there met backs): the base got no back patches, the points inside read nothing
there, and the cushion's inside baked 34 % dark (ratio 0.655, 42 % per vertex; now
0.942 and 8.1 %).  Per vertex against two Cycles bakes
(seeds 1 and 2), noise-corrected: sqrt(mean((X - R1)(X - R2))) / mean(R).

    pytest -s tests/test_enclosed_light.py     # prints the numbers
"""

import numpy as np
import pytest

from conftest import color_array, diffuse, grid_mesh

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from cycles_ref import cycles_bake  # noqa: E402
from test_contact_lines import _bake, _cube, _light, _verts  # noqa: E402

SAMPLES = 1024


def test_lamp_inside_a_closed_box_lights_what_is_inside(bpy_clean):
    bpy = bpy_clean
    floor = grid_mesh(bpy, "Floor", (-1.5, -1.5, 0), (3, 0, 0), (0, 3, 0), 8,
                      diffuse(bpy, "Floor", (0.6, 0.6, 0.6)))
    lo, hi = np.array([-0.6, -0.3, 0.08]), np.array([0.6, 0.3, 0.42])
    base = _cube(bpy, "Base", (lo + hi) / 2, hi - lo, cuts=5, color=(0.7, 0.5, 0.4))
    back = _cube(bpy, "Cushion", (0.0, 0.25, 0.55), (1.2, 0.2, 0.5), cuts=5, color=(0.6, 0.6, 0.7))
    _light(bpy, "POINT", loc=(0.1, -0.05, 0.22), energy=30.0, shadow_soft_size=0.02)
    _light(bpy, "POINT", loc=(0.5, -1.0, 1.8), energy=150.0, shadow_soft_size=0.1)
    objects = [floor, base, back]
    r1 = cycles_bake(bpy, objects, samples=SAMPLES, seed=1)
    r2 = cycles_bake(bpy, objects, samples=SAMPLES, seed=2)
    x = _bake(bpy, objects)
    p = _verts(back)
    inside = np.all((p > lo + 1e-4) & (p < hi - 1e-4), axis=1)
    assert inside.sum() >= 10
    X, A, B = x["Cushion"][inside], r1["Cushion"][inside], r2["Cushion"][inside]
    R = 0.5 * (A + B)
    err = float(np.sqrt(max(np.mean((X - A) * (X - B)), 0.0)) / R.mean())
    ratio = float(X.mean() / R.mean())
    noise = float(np.sqrt(np.mean((A - B) ** 2) / 2) / R.mean())
    print(f"\n[enclosed] cushion inside the base: {inside.sum()} vertices, RMSE {err:.4f}, "
          f"ratio {ratio:.4f} (Cycles noise {noise:.4f})")
    assert abs(ratio - 1) < 0.07 and err < 0.10, (err, ratio)
    # The rest of the scene, outside, stays about right too.  (The cushion's outside is
    # 7 % bright: its vertices on the rows that the base's top cuts, and those in the
    # plane of the base's sides, read the bright inside's shot light over their hats,
    # which run into the base; a gather alone gives 0.7 %.  Left for issue 17.)
    for ob, tol in ((floor, 0.03), (back, 0.09)):
        out = ~inside if ob is back else np.ones(len(x[ob.name]), bool)
        Xo, Ro = x[ob.name][out], 0.5 * (r1[ob.name] + r2[ob.name])[out]
        print(f"[enclosed] {ob.name} outside: ratio {Xo.mean() / Ro.mean():.4f}")
        assert abs(Xo.mean() / Ro.mean() - 1) < tol
