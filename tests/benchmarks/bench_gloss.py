"""What a Principled BSDF passes on, measured in Cycles (printed numbers, not a test).

    .venv/bin/python tests/benchmarks/bench_gloss.py [--full] [--samples N]

A closed box whose six walls emit 1 and reflect with one Principled BSDF: the incident
radiance is L = 1 / (1 - R), R the share of the light the walls pass on (the light in the
box is uniform, so R is the mean over the hemisphere); Cycles' Diffuse bake (direct +
indirect, no color) is L, so R = 1 - 1 / L.  Two base colors (0.0005 and 0.5) give the
two terms of core.principled's transport, R = GLOSS_KEEP x base + GLOSS; the tables were
measured with this script (``--full``: the whole roughness x F0 grid, about 5 minutes;
without it a few nodes, checked against the tables, and base 0.15 as a third point).
Needs the bpy wheel.
"""
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = os.path.dirname(HERE)
ROOT = os.path.dirname(TESTS)
for p in (ROOT, TESTS):
    if p not in sys.path:
        sys.path.insert(0, p)

import bpy  # noqa: E402

from conftest import principled  # noqa: E402
from cycles_ref import cycles_bake  # noqa: E402
from radiosity_addon.core import principled as P  # noqa: E402


def box_walls(mat, n=3):
    from conftest import grid_mesh
    return [grid_mesh(bpy, f"W{k}", o, u, v, n, mat) for k, (o, u, v) in enumerate([
        ((-1, -1, 0), (2, 0, 0), (0, 2, 0)), ((-1, -1, 2), (0, 2, 0), (2, 0, 0)),
        ((-1, -1, 0), (0, 2, 0), (0, 0, 2)), ((1, -1, 0), (0, 0, 2), (0, 2, 0)),
        ((-1, 1, 0), (2, 0, 0), (0, 0, 2)), ((-1, -1, 0), (0, 0, 2), (2, 0, 0))])]


def passed_on(base, roughness, f0, samples):
    """Cycles' R for a Principled BSDF of grey ``base``, ``roughness`` and F0 (IOR 1.5 and
    Specular IOR Level F0 / 0.08 up to 0.08, else level 1 and the IOR that gives it)."""
    if f0 <= 0.08:
        ior, level = 1.5, f0 / 0.08
    else:
        s = np.sqrt(min(f0, 0.999) / 2.0)
        ior, level = (1 + s) / (1 - s), 1.0
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mat = principled(bpy, "F", (base,) * 3, emission=(1.0, 1.0, 1.0), strength=1.0)
    p = mat.node_tree.nodes["Principled BSDF"]
    p.inputs["Roughness"].default_value = roughness
    p.inputs["Specular IOR Level"].default_value = level
    p.inputs["IOR"].default_value = ior
    walls = box_walls(mat)
    world = bpy.data.worlds.new("Black")
    bpy.context.scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    L = np.concatenate(list(cycles_bake(bpy, walls, samples=samples, seed=1, bake_type="DIFFUSE",
                                        pass_filter={"DIRECT", "INDIRECT"}).values()))
    return 1.0 - 1.0 / L.mean()


def main():
    full = "--full" in sys.argv
    samples = int(sys.argv[sys.argv.index("--samples") + 1]) if "--samples" in sys.argv else 512
    rough = list(P.KEEP_ROUGHNESS) if full else [0.0, 0.5, 1.0]
    f0s = list(P.KEEP_F0[:-1]) if full else [0.02, 0.04, 0.08]
    print(f"{'roughness':>9} {'F0':>5} | {'Cycles R(0.15)':>14} {'table':>7} | {'Cycles gloss':>12} {'GLOSS':>7} | "
          f"{'Cycles keep':>11} {'GLOSS_KEEP':>10} | {'base passed on before':>21}", flush=True)
    for r in rough:
        for f in f0s:
            lo, hi = passed_on(0.0005, r, f, samples), passed_on(0.5, r, f, samples)
            mid = passed_on(0.15, r, f, samples)
            zero = passed_on(0.5, r, 0.0, samples)        # the estimator's own bias (no layer: 0.5)
            k = (hi - lo) / (0.5 - 0.0005) * 0.5 / zero
            g = lo - 0.0005 * k
            tk, tg = P.transport_layer(r, f)
            print(f"{r:>9.2f} {f:>5.2f} | {mid:>14.4f} {0.15 * tk + tg:>7.4f} | {g:>12.4f} {tg:>7.4f} | "
                  f"{k:>11.4f} {tk:>10.4f} | {0.15:>21.4f}", flush=True)


if __name__ == "__main__":
    main()
