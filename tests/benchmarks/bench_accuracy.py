"""Accuracy per second, side by side with Cycles (printed numbers, not a test).

    .venv/bin/python tests/benchmarks/bench_accuracy.py [8 16 32] [--no-blockless | --only-blockless]
        [--without-outline]
    make bench-accuracy [SIZES="8 16 32"]

``--without-outline``: the published box's errors (add-on and Cycles alike) without the
ceiling's vertices on the outline of the light, which hangs 0.5 mm under it: vertices
80-110 times the box's mean, where the light changes by 2 % over Cycles' 0.1 mm corner
nudge (the add-on shades them where Cycles does since 12-24; README, "where they
differ"); every row of that box also prints its default error without them.

Headline table: the Cornell box as published with both blocks standing on the floor
(tests/benchmarks/scenes.py ``cornell_blocks_n{N}``: Cornell's geometry as in the demo,
block faces cut to the same quad size as separate grids, Diffuse BSDFs, the light 0.5 mm
below the ceiling), N x N quads per wall.  Second table: the block-less 2 x 2 x 2 box of
tests/test_accuracy.py (light set into the ceiling).  For each box, light excluded:

1. two Cycles vertex-color bakes R1, R2 (seeds 1 and 2, BENCH_REF_SAMPLES each, default
   1024), cached in ~/.cache/radiosity-bench/ (keyed by box, N, samples, seed, Blender);
2. the error of a bake X is the noise-corrected relative RMSE per vertex,
   ``sqrt(max(mean((X - R1)(X - R2)), 0)) / mean(R)``: its expectation is the error
   against the converged Cycles answer (the references' noise cancels), so the
   references need not be converged;
3. the add-on: its error at default settings, and the time of the first setting of a
   quality ladder (cheapest first) whose error is <= 2 % (BENCH_TARGET); the ladder stops
   ("not reached", with the best error seen and that rung's time) when a rung takes over
   BENCH_MAX_ADDON_SECONDS (120) or the ladder over BENCH_MAX_ADDON_TOTAL (400); when the
   default settings reach the target for less, they are the add-on's time;
4. Cycles: the time of the first sample count (doubled from a start predicted from the
   references' own noise) whose error is <= 2 %.

Each time is the median of BENCH_REPEATS (3) runs of the one setting that first reaches
the target (the add-on: the whole pipeline, export to writeback, in this process;
Cycles: the bake operator).  Needs the bpy wheel.
"""

import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = os.path.dirname(HERE)
ROOT = os.path.dirname(TESTS)
for p in (ROOT, TESTS, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import bpy  # noqa: E402

import radiosity_addon  # noqa: E402
import scenes  # noqa: E402
from cycles_ref import cycles_bake  # noqa: E402
from test_accuracy import cornell_diffuse  # noqa: E402

TARGET = float(os.environ.get("BENCH_TARGET", "0.02"))
REF_SAMPLES = int(os.environ.get("BENCH_REF_SAMPLES", "1024"))
MAX_ADDON_SECONDS = float(os.environ.get("BENCH_MAX_ADDON_SECONDS", "120"))
MAX_ADDON_TOTAL = float(os.environ.get("BENCH_MAX_ADDON_TOTAL", "400"))
CACHE = os.path.expanduser(os.environ.get("BENCH_CACHE", "~/.cache/radiosity-bench"))
MAX_CYCLES_SAMPLES = 1 << 16
#: the setting that first reaches the target is timed this many times; the median is printed
REPEATS = int(os.environ.get("BENCH_REPEATS", "3"))

#: add-on quality ladder, cheapest first: (rays per patch, tolerance, direct samples,
#: gather samples); two final-gather passes.  With the ambient term for the unshot power
#: and the final gather at the corners, a loose solve (32 rays, 5 %) is enough; the
#: corner samples set the noise.
LADDER = [(32, 0.05, 16, 32), (32, 0.05, 20, 40), (32, 0.05, 24, 48), (32, 0.05, 32, 64),
          (48, 0.03, 32, 64), (48, 0.03, 40, 80),
          (64, 0.02, 48, 96), (64, 0.02, 64, 128), (128, 0.01, 128, 256),
          (256, 0.005, 256, 512), (512, 0.002, 512, 1024), (1024, 0.001, 1024, 2048)]


def build_blocks(n):
    """The published Cornell box with both blocks (separate grids), loaded; its non-emitters."""
    path = scenes.ensure(f"cornell_blocks_n{n}")
    bpy.ops.wm.open_mainfile(filepath=path)
    return [o for o in bpy.context.scene.objects if o.type == "MESH" and o.name != "Light"]


def build_blockless(n):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    obs = cornell_diffuse(bpy, n=n)
    return [o for k, o in obs.items() if k != "Light"]


BOXES = {"blocks": build_blocks, "blockless": build_blockless}


def stack(d, walls):
    return np.concatenate([d[o.name] for o in walls])


#: (V,) bool or None: the vertices every error is measured on (``--without-outline``: all
#: but the ceiling's vertices on the light's outline, for the add-on and Cycles alike)
_MASK = None


def nc_rmse(x, r1, r2):
    """Noise-corrected relative RMSE against two independent references."""
    if _MASK is not None and len(x) == len(_MASK):
        x, r1, r2 = x[_MASK], r1[_MASK], r2[_MASK]
    cross = np.mean((x - r1) * (x - r2))
    return float(np.sqrt(max(cross, 0.0)) / np.mean(0.5 * (r1 + r2)))


def references(box, n, walls):
    """(R1, R2, noise of one reference, seconds of one reference bake or None if cached)."""
    os.makedirs(CACHE, exist_ok=True)
    ver = "%d.%d.%d" % tuple(bpy.app.version)
    refs, secs = [], []
    for seed in (1, 2):
        path = os.path.join(CACHE, f"cornell_{box}_v{scenes.VERSION}_n{n}_s{REF_SAMPLES}_seed{seed}_blender{ver}.npz")
        if os.path.exists(path):
            z = np.load(path)
            refs.append(z["ref"])
            secs.append(float(z["seconds"]))
            continue
        t = []
        ref = stack(cycles_bake(bpy, walls, samples=REF_SAMPLES, seed=seed, timing=t), walls)
        np.savez_compressed(path, ref=ref, seconds=t[0])
        refs.append(ref)
        secs.append(t[0])
    r1, r2 = refs
    noise = float(np.sqrt(np.mean((r1 - r2) ** 2) / 2) / np.mean(0.5 * (r1 + r2)))
    return r1, r2, noise, float(np.mean(secs))


def _settings(**kw):
    from radiosity_addon.blender.pipeline import BakeSettings

    return BakeSettings.from_scene(bpy.context.scene, domain="POINT", show_in_viewport=False, **kw)


def _bake_once(walls, st):
    from radiosity_addon.blender.pipeline import bake

    t0 = time.perf_counter()
    bake(bpy.context.scene, settings=st)      # same seed: the same colors each time
    dt = time.perf_counter() - t0
    return dt, np.concatenate([_colors(o, st.attribute_name) for o in walls])


def addon_default(walls, r1, r2, out=None):
    st = _settings()
    dt, x = _bake_once(walls, st)
    if out is not None:
        out["x"] = x
    return dt, nc_rmse(x, r1, r2), float(x.mean() / np.mean(0.5 * (r1 + r2)))


def light_outline(walls, tol=1.5e-3):
    """(V,) bool over the stacked vertices of ``walls``: the ceiling's vertices on the
    light's outline (within ``tol`` of it, in plan).  The light hangs 0.5 mm under the
    ceiling; there the light changes by 2 % over Cycles' 0.1 mm corner nudge (README, "where
    they differ"), on vertices 80-110 times the box's mean."""
    light = bpy.data.objects.get("Light")
    out = []
    if light is None:
        return np.zeros(sum(len(o.data.vertices) for o in walls), bool)
    L = np.array([light.matrix_world @ v.co for v in light.data.vertices])
    x0, y0 = L[:, 0].min(), L[:, 1].min()
    x1, y1 = L[:, 0].max(), L[:, 1].max()
    for o in walls:
        P = np.array([o.matrix_world @ v.co for v in o.data.vertices])
        if o.name != "Ceiling":
            out.append(np.zeros(len(P), bool))
            continue
        x, y = P[:, 0], P[:, 1]
        inside = (x > x0 - tol) & (x < x1 + tol) & (y > y0 - tol) & (y < y1 + tol)
        near = (np.minimum(np.abs(x - x0), np.abs(x - x1)) < tol) | (np.minimum(np.abs(y - y0), np.abs(y - y1)) < tol)
        out.append(inside & near)
    return np.concatenate(out)


def addon(walls, r1, r2):
    best, history, spent = None, [], 0.0
    for rays, tol, ds, gs in LADDER:
        st = _settings(rays_per_patch=rays, tolerance=tol, direct_samples=ds, gather_samples=gs, final_gather=True)
        dt, x = _bake_once(walls, st)
        err = nc_rmse(x, r1, r2)
        label = f"{rays} rays, tol {tol}, {ds} direct, {gs} gather"
        history.append(err)
        if best is None or err < best[1]:
            best = (dt, err, label)
        if err <= TARGET:
            times = [dt] + [_bake_once(walls, st)[0] for _ in range(REPEATS - 1)]
            return (float(np.median(times)), err, label), True
        spent += dt
        if dt > MAX_ADDON_SECONDS or spent > MAX_ADDON_TOTAL:
            break
    return best, False


def _colors(ob, name):
    attr = ob.data.color_attributes[name]
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3].astype(np.float64)


def cycles(walls, r1, r2, ref_noise):
    # Cycles is unbiased: its error is its noise, ~ 1/sqrt(samples).  Start one doubling
    # below the count predicted from the references' own noise.
    predicted = REF_SAMPLES * (ref_noise / TARGET) ** 2
    s = 16
    while s * 2 <= predicted:
        s *= 2
    best = None
    while s <= MAX_CYCLES_SAMPLES:
        t = []
        x = stack(cycles_bake(bpy, walls, samples=s, seed=7, timing=t), walls)
        err = nc_rmse(x, r1, r2)
        if err <= TARGET:
            for _ in range(REPEATS - 1):
                cycles_bake(bpy, walls, samples=s, seed=7, timing=t)
            return (float(np.median(t)), err, f"{s} samples"), True
        best = (t[0], err, f"{s} samples")
        s *= 2
    return best, False


def table(box, sizes, title):
    print(f"\n{title}", flush=True)
    print(f"{'quads/wall':>10} {'vertices':>8} | {'default s':>9} {'err':>6} {'ratio':>6} | {'add-on s':>8} {'err':>6} "
          f"{'setting':<42} | {'Cycles s':>8} {'err':>6} {'setting':<13} | {'speed-up':>8}", flush=True)
    rows = []
    for n in sizes:
        walls = BOXES[box](n)
        r1, r2, noise, t_ref = references(box, n, walls)
        global _MASK
        _MASK = None
        if WITHOUT_OUTLINE and box == "blocks":
            m = ~light_outline(walls)
            _MASK = m if not m.all() else None
        keep = {}
        td, ed, rd = addon_default(walls, r1, r2, keep)
        (ta, ea, sa), oka = addon(walls, r1, r2)
        if ed <= TARGET and (not oka or td < ta):
            # The default settings reach the target and cost less: they are the time.
            st = _settings()
            times = [td] + [_bake_once(walls, st)[0] for _ in range(REPEATS - 1)]
            (ta, ea, sa), oka = (float(np.median(times)), ed, "default settings"), True
        (tc, ec, sc), okc = cycles(walls, r1, r2, noise)
        ratio = f"{tc / ta:>7.1f}x" if (oka and okc) else "     n/a"
        print(f"{f'{n}x{n}':>10} {len(r1):>8} | {td:>9.2f} {ed:>6.2%} {rd:>6.3f} | {ta:>8.2f} {ea:>6.2%} "
              f"{sa + ('' if oka else ' (not reached)'):<42} | "
              f"{tc:>8.2f} {ec:>6.2%} {sc + ('' if okc else ' (no)'):<13} | {ratio}", flush=True)
        print(f"{'':>10} (references: 2 x {REF_SAMPLES} samples, {t_ref:.0f} s each, noise {noise:.2%} per bake)",
              flush=True)
        edge = light_outline(walls) if box == "blocks" else np.zeros(0, bool)
        if edge.any() and _MASK is None:
            m = ~edge
            print(f"{'':>10} (default settings without the {int(edge.sum())} ceiling vertices on the light's outline, "
                  f"80-110x the box's mean: {nc_rmse(keep['x'][m], r1[m], r2[m]):.2%})", flush=True)
        rows.append(dict(box=box, n=n, vertices=len(r1), default_seconds=td, default_err=ed, default_ratio=rd,
                         addon_seconds=ta, addon_err=ea, addon_setting=sa, addon_reached=oka,
                         cycles_seconds=tc, cycles_err=ec, cycles_setting=sc, cycles_reached=okc))
    return rows


WITHOUT_OUTLINE = "--without-outline" in sys.argv


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    sizes = [int(a) for a in args] or [8, 16, 32]
    radiosity_addon.register()
    print(f"Time to {TARGET:.0%} relative RMSE per vertex (noise-corrected vs two Cycles references), "
          f"add-on vs Cycles; Blender {bpy.app.version_string}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    if "--only-blockless" not in sys.argv:
        table("blocks", sizes, "Cornell box as published, both blocks standing on the floor (separate grids)"
              + (": errors without the ceiling's vertices on the light's outline, add-on and Cycles alike"
                 if WITHOUT_OUTLINE else ""))
    if "--no-blockless" not in sys.argv:
        table("blockless", sizes, "Block-less 2 x 2 x 2 box (tests/test_accuracy.py), light set into the ceiling")
    radiosity_addon.unregister()


if __name__ == "__main__":
    main()
