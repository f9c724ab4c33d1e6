"""Direct and indirect light apart, against Cycles, on the published Cornell box.

The colors' direct part (``corner_radiance(direct_out=...)``) against Cycles' bake with 0
bounces, and the rest against Cycles' full bake less that: per object, the mean of the
vertices' RGB sums.  At 8 quads a wall the direct light was right and the indirect light
3.5 % dark on every object (0.955-0.973): the faces a block covers in part shot their
light into the block, the ceiling a hair over the light's back got 3 % of its light
from it, and the hits read a face's indirect light as the blend of its (darker) corners.
(tests/benchmarks/bench_split.py prints the same for other scenes.)

    pytest -s tests/test_indirect_light.py     # prints the numbers
"""

import os
import sys

import numpy as np
import pytest

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "benchmarks"))

from cycles_ref import cycles_bake  # noqa: E402

SAMPLES = 1024


def test_cornell_box_indirect_light_per_object(bpy_clean, tmp_path):
    bpy = bpy_clean
    import scenes
    from bench_split import addon_parts

    path = str(tmp_path / "cornell_n8.blend")
    scenes.make_cornell(path, 8)
    bpy.ops.wm.open_mainfile(filepath=path)
    obs = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.name != "Light"]
    full = [cycles_bake(bpy, obs, samples=SAMPLES, seed=s) for s in (1, 2)]
    direct = [cycles_bake(bpy, obs, samples=SAMPLES, seed=s, bounces=0) for s in (1, 2)]
    names = [o.name for o in obs]
    ours = addon_parts(path)                    # the add-on's bake at default settings
    ours_full, ours_direct = ours["full"], ours["direct"]
    tot = np.zeros(4)
    for n in names:
        cf = 0.5 * (full[0][n] + full[1][n]).sum(axis=1).mean()
        cd = 0.5 * (direct[0][n] + direct[1][n]).sum(axis=1).mean()
        od = ours_direct[n].sum(axis=1).mean()
        oi = ours_full[n].sum(axis=1).mean() - od
        tot += [od, cd, oi, cf - cd]
        print(f"\n[indirect] {n:<20} direct {od / cd:.3f}  indirect {oi / (cf - cd):.3f}", end="")
        assert abs(od / cd - 1) < 0.02, (n, od / cd)
        assert abs(oi / (cf - cd) - 1) < 0.03, (n, oi / (cf - cd))
    print(f"\n[indirect] all objects: direct {tot[0] / tot[1]:.3f}  indirect {tot[2] / tot[3]:.3f}")
    assert abs(tot[2] / tot[3] - 1) < 0.02, tot
