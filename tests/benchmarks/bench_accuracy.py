"""Accuracy per second, side by side with Cycles (printed numbers, not a test).

    .venv/bin/python tests/benchmarks/bench_accuracy.py [8 16 32]

For a Cornell box (Diffuse BSDFs, an emissive panel set into the ceiling; see
tests/test_accuracy.py) at n x n quads per wall:

1. a converged Cycles vertex-color bake (BENCH_REF_SAMPLES, default 8192 samples), cached
   in ~/.cache/radiosity-bench/ (keyed by Blender version, n and samples);
2. the add-on's bake time at increasing quality until its relative RMSE per vertex
   against the reference is <= 2 % (BENCH_TARGET);
3. Cycles' bake time with the sample count doubled from 16 until it reaches the same 2 %.

Each time is the median of BENCH_REPEATS (3) runs of the one setting that first reaches
the target (the add-on: the whole pipeline, export to writeback; Cycles: the bake
operator).  Needs the bpy wheel.
"""

import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = os.path.dirname(HERE)
ROOT = os.path.dirname(TESTS)
for p in (ROOT, TESTS):
    if p not in sys.path:
        sys.path.insert(0, p)

import bpy  # noqa: E402

import radiosity_addon  # noqa: E402
from cycles_ref import cycles_bake, rel_rmse  # noqa: E402
from test_accuracy import cornell_diffuse  # noqa: E402

TARGET = float(os.environ.get("BENCH_TARGET", "0.02"))
REF_SAMPLES = int(os.environ.get("BENCH_REF_SAMPLES", "8192"))
CACHE = os.path.expanduser(os.environ.get("BENCH_CACHE", "~/.cache/radiosity-bench"))
MAX_CYCLES_SAMPLES = 1 << 16
#: the setting that first reaches the target is timed this many times; the median is printed
REPEATS = int(os.environ.get("BENCH_REPEATS", "3"))

#: add-on quality ladder, cheapest first: (rays per patch, tolerance, direct samples,
#: gather samples); two final-gather passes.  With the ambient term for the unshot power
#: and the final gather at the corners, a loose solve (32 rays, 5 %) is enough; the
#: corner samples set the noise.
LADDER = [(32, 0.05, 16, 32), (32, 0.05, 20, 40), (32, 0.05, 24, 48), (32, 0.05, 32, 64),
          (64, 0.02, 48, 96), (64, 0.02, 64, 128), (128, 0.01, 128, 256),
          (256, 0.005, 256, 512), (512, 0.002, 512, 1024), (1024, 0.001, 1024, 2048)]


def build(n):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    obs = cornell_diffuse(bpy, n=n)
    return [o for k, o in obs.items() if k != "Light"]


def stack(d, walls):
    return np.concatenate([d[o.name] for o in walls])


def reference(n, walls):
    os.makedirs(CACHE, exist_ok=True)
    ver = "%d.%d.%d" % tuple(bpy.app.version)
    path = os.path.join(CACHE, f"cornell_n{n}_s{REF_SAMPLES}_blender{ver}.npz")
    if os.path.exists(path):
        return np.load(path)["ref"], None
    t = []
    ref = stack(cycles_bake(bpy, walls, samples=REF_SAMPLES, seed=12345, timing=t), walls)
    np.savez_compressed(path, ref=ref)
    return ref, t[0]


def addon(walls, ref):
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    best = None
    for rays, tol, ds, gs in LADDER:
        st = BakeSettings.from_scene(bpy.context.scene, rays_per_patch=rays, tolerance=tol, direct_samples=ds,
                                     gather_samples=gs, final_gather=True,
                                     domain="POINT", show_in_viewport=False)
        times = []
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            bake(bpy.context.scene, settings=st)      # same seed: the same colors each time
            times.append(time.perf_counter() - t0)
            if len(times) == 1:
                x = np.concatenate([_colors(o, st.attribute_name) for o in walls])
                err = rel_rmse(x, ref)
                if err > TARGET:
                    break
        best = (float(np.median(times)), err, f"{rays} rays, tol {tol}, {ds} direct, {gs} gather")
        if err <= TARGET:
            return best, True
    return best, False


def _colors(ob, name):
    attr = ob.data.color_attributes[name]
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def cycles(walls, ref):
    s = 16
    best = None
    while s <= MAX_CYCLES_SAMPLES:
        t = []
        x = stack(cycles_bake(bpy, walls, samples=s, seed=7, timing=t), walls)
        err = rel_rmse(x, ref)
        if err <= TARGET:
            for _ in range(REPEATS - 1):
                cycles_bake(bpy, walls, samples=s, seed=7, timing=t)
            return (float(np.median(t)), err, f"{s} samples"), True
        best = (t[0], err, f"{s} samples")
        s *= 2
    return best, False


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [8, 16, 32]
    radiosity_addon.register()
    print(f"Cornell box, relative RMSE per vertex vs Cycles at {REF_SAMPLES} samples, target "
          f"{TARGET:.0%}; Blender {bpy.app.version_string}, {os.cpu_count()} cores", flush=True)
    print(f"{'quads/wall':>10} {'vertices':>8} | {'add-on s':>8} {'err':>6} {'setting':<30} | "
          f"{'Cycles s':>8} {'err':>6} {'setting':<13} | {'speed-up':>8}", flush=True)
    for n in sizes:
        walls = build(n)
        ref, t_ref = reference(n, walls)
        if t_ref is not None:
            print(f"  (reference for {n}x{n}: {t_ref:.0f} s, cached)", flush=True)
        (ta, ea, sa), oka = addon(walls, ref)
        (tc, ec, sc), okc = cycles(walls, ref)
        ratio = f"{tc / ta:>7.1f}x" if (oka and okc) else "     n/a"
        print(f"{f'{n}x{n}':>10} {len(ref):>8} | {ta:>8.2f} {ea:>6.2%} {sa + ('' if oka else ' (not reached)'):<30} | "
              f"{tc:>8.2f} {ec:>6.2%} {sc + ('' if okc else ' (no)'):<13} | {ratio}", flush=True)
    radiosity_addon.unregister()


if __name__ == "__main__":
    main()
