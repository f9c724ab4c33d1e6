"""Paper decals on a box top, against Cycles (issue 17: decals baked black).

A lamp-lit box on a floor with two paper labels on its top: one 0.1 mm above it (as
decals usually lie), one exactly in the plane of the top.  The lifted one must bake
what Cycles bakes, per vertex (noise-corrected against two seeds); the coplanar one the
same light as the lifted one (Cycles bakes it 0 here: its rays start on both coplanar
surfaces at once, an artefact the add-on does not copy).  The issue found labels lying
on a briefcase baked 0 by an earlier version, where Cycles baked 0.5-0.64; the
interior of ``make bench-real`` has both kinds of label (its coplanar one: the same).

    pytest -s tests/test_decals.py     # prints the numbers
"""

import numpy as np
import pytest

from conftest import diffuse, grid_mesh

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from cycles_ref import cycles_bake  # noqa: E402
from test_contact_lines import _bake, _cube, _light  # noqa: E402

SAMPLES = 1024


def test_decals_on_a_box_top_bake_their_light(bpy_clean):
    bpy = bpy_clean
    floor = grid_mesh(bpy, "Floor", (-1.5, -1.5, 0), (3, 0, 0), (0, 3, 0), 6,
                      diffuse(bpy, "Floor", (0.6, 0.6, 0.6)))
    box = _cube(bpy, "Box", (0.0, 0.0, 0.4), (1.0, 0.6, 0.8), cuts=3, color=(0.3, 0.2, 0.1))
    paper = diffuse(bpy, "Paper", (0.85, 0.83, 0.78))
    z = 0.8
    lifted = grid_mesh(bpy, "Lifted", (-0.4, -0.2, z + 1e-4), (0.3, 0, 0), (0, 0.25, 0), 2, paper)
    flush = grid_mesh(bpy, "Flush", (0.1, -0.2, z), (0.3, 0, 0), (0, 0.25, 0), 2, paper)
    _light(bpy, "POINT", loc=(0.0, -0.3, 1.8), energy=150.0, shadow_soft_size=0.1)
    objects = [floor, box, lifted, flush]
    r1 = cycles_bake(bpy, objects, samples=SAMPLES, seed=1)
    r2 = cycles_bake(bpy, objects, samples=SAMPLES, seed=2)
    x = _bake(bpy, objects)
    X, A, B = x["Lifted"], r1["Lifted"], r2["Lifted"]
    R = 0.5 * (A + B)
    err = float(np.sqrt(max(np.mean((X - A) * (X - B)), 0.0)) / R.mean())
    ratio = float(X.mean() / R.mean())
    flush_ratio = float(x["Flush"].mean() / X.mean())
    print(f"\n[decals] lifted 0.1 mm: RMSE {err:.4f}, add-on/Cycles {ratio:.4f}; coplanar: "
          f"{flush_ratio:.4f} of the lifted one (Cycles: {r1['Flush'].mean() / R.mean():.4f})")
    assert X.min() > 0.2 * X.mean()            # no black vertex on the label
    assert err < 0.05 and abs(ratio - 1) < 0.03, (err, ratio)
    assert abs(flush_ratio - 1) < 0.08, flush_ratio
