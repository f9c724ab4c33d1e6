# SPDX-License-Identifier: GPL-3.0-or-later
"""Realistic scenes against Cycles, per vertex, noise-corrected (printed numbers, not a test).

    .venv/bin/python tests/benchmarks/bench_real.py [--scenes a,b,c,d] [--json out.json]
    make bench-real [SCENES=a,b] [JSON=out.json]

Scenes (tests/benchmarks/scenes.py, built into $RSCENES, default /tmp/rscenes):
  a  cornell_blocks_n16   published Cornell box, both blocks, 16 quads per wall
  b  interior             room: baseboards, mouldings, sofa enclosing a lamp, decals, lamp shade
  c  statue               one closed noisy sphere under sun + sky
  d  cornell_coarse       one quad per wall, light quad just below the ceiling
  aw cornell_blocks_n16_welded  as a, each block welded into one mesh
  (any other scene name of scenes.py works too, e.g. cornell_blocks_n16_welded)

For each scene:
1. the add-on's bake with its CLI at default settings
   (``python -m radiosity_addon.cli IN.blend -o OUT.blend --domain point --report R.json``),
   timed as a whole process (wall) and by the report's ``seconds``;
2. two Cycles vertex-color bakes R1, R2 (seeds 1 and 2; tests/cycles_ref.py) of every
   mesh that does not emit, cached in $BENCH_CACHE (~/.cache/radiosity-bench/), keyed by
   the scene's geometry, samples, seed and Blender version;
3. per vertex (RGB values), the noise-corrected relative RMSE
   ``sqrt(max(mean((X - R1)(X - R2)), 0)) / mean(R)`` with R = (R1 + R2) / 2 (its
   expectation is the error against the converged Cycles answer: the Cycles noise
   cancels), the mean ratio ``mean(X) / mean(R)``, the worst 3 objects by the same
   measure, and the same per vertex class (labels written by scenes.py: contact lines,
   baseboards/mouldings, decals, inside the sofa, lamp shade, ...). "share" is the
   class's part of the scene's summed (X - R1)(X - R2); "Cycles noise" is one bake's
   relative RMSE, sqrt(mean((R1 - R2)^2) / 2) / mean(R).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = os.path.dirname(HERE)
ROOT = os.path.dirname(TESTS)
for p in (HERE, TESTS, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)

import bpy  # noqa: E402

import scenes  # noqa: E402
from cycles_ref import cycles_bake  # noqa: E402

CACHE = os.path.expanduser(os.environ.get("BENCH_CACHE", "~/.cache/radiosity-bench"))
SCENES = {"a": "cornell_blocks_n16", "b": "interior", "c": "statue", "d": "cornell_coarse",
          "aw": "cornell_blocks_n16_welded"}
#: Cycles samples per reference bake (each of the two seeds), chosen so that one bake
#: takes one to two minutes on 2 cores (the interior: seven); BENCH_REAL_SAMPLES overrides
#: them all.  The interior takes 16384: at 4096 the first samples of both seeds carried
#: the same rare bright paths onto the lamp stand's side that faces the near wall (a
#: vertex 0.186 and 0.177 at 4096 samples, 0.107 at 16384, the later 12,288 samples
#: averaging 0.081), and the noise-corrected measure assumes the two references' errors
#: independent.
SAMPLES = {"cornell_blocks_n16": 2048, "cornell_blocks_n16_welded": 2048, "interior": 16384,
           "statue": 1024, "cornell_coarse": 8192, "cornell_blocks_n16_welded_flat": 2048,
           "cornell_coarse_smooth": 8192, "sponza": 128,
           "sponza_normalmaps": 128}
SEEDS = (1, 2)
#: part of every reference's cache key (with the geometry, lights, samples, seed and
#: Blender version): bump it to drop every cached reference
REF_KEY = 3


def targets():
    """Every mesh object that is not an emitter (emitters bake their own emission)."""
    out = []
    for ob in bpy.context.scene.objects:
        if ob.type != "MESH":
            continue
        emits = False
        for slot in ob.material_slots:
            m = slot.material
            if m and m.node_tree and any(n.bl_idname == "ShaderNodeEmission" for n in m.node_tree.nodes):
                emits = True
        if not emits:
            out.append(ob)
    return out


#: vertex classes whose Cycles reference is an artefact, left out of the second total
REFERENCE_ARTEFACTS = ("decal coplanar with a top", "top under the coplanar decal",
                       scenes.TRANSPARENT_CORNERS, scenes.METAL)


def geometry_key(obs, samples, seed):
    h = hashlib.sha1()
    h.update(f"v{REF_KEY} s{samples} seed{seed} {bpy.app.version_string}".encode())
    for ob in sorted(obs, key=lambda o: o.name):
        co = np.empty(len(ob.data.vertices) * 3, np.float32)
        ob.data.vertices.foreach_get("co", co)
        h.update(ob.name.encode())
        h.update(np.asarray(ob.matrix_world, np.float32).tobytes())
        h.update(co.tobytes())
        sm = np.empty(len(ob.data.polygons), bool)
        ob.data.polygons.foreach_get("use_smooth", sm)
        if not sm.all():                    # flat faces (smooth-only scenes keep their keys)
            h.update(b"flat" + sm.tobytes())
    for ob in bpy.context.scene.objects:
        if ob.type == "LIGHT":
            d = ob.data
            h.update(repr((ob.name, tuple(ob.matrix_world.translation), tuple(ob.rotation_euler), d.type,
                           d.energy, tuple(d.color), getattr(d, "shadow_soft_size", 0),
                           getattr(d, "angle", 0))).encode())
    return h.hexdigest()[:16]


def reference(path, name, samples, light=False):
    """{seed: ({object: (N,3)}, seconds)} for both seeds, cached.  ``light``: the light
    alone (Cycles' Diffuse bake, direct + indirect without its color: the irradiance / pi
    that the add-on's ``--content light`` writes)."""
    bpy.ops.wm.open_mainfile(filepath=path)
    obs = targets()
    os.makedirs(CACHE, exist_ok=True)
    out = {}
    for seed in SEEDS:
        tag = f"{name}_light" if light else name
        f = os.path.join(CACHE, f"real_{tag}_{geometry_key(obs, samples, seed)}.npz")
        if os.path.exists(f):
            z = np.load(f, allow_pickle=False)
            names = [str(s) for s in z["names"]]
            out[seed] = ({n: z[f"o{i}"] for i, n in enumerate(names)}, float(z["seconds"]), True)
            continue
        t = []
        kw = dict(bake_type="DIFFUSE", pass_filter={"DIRECT", "INDIRECT"}) if light else {}
        ref = cycles_bake(bpy, obs, samples=samples, seed=seed, timing=t, **kw)
        names = list(ref)
        np.savez_compressed(f, names=np.array(names), seconds=t[0],
                            **{f"o{i}": ref[n] for i, n in enumerate(names)})
        out[seed] = (ref, t[0], False)
    return out


def addon_bake(path, name, workdir, light=False):
    outb = os.path.join(workdir, name + "_baked.blend")
    rep = os.path.join(workdir, name + "_report.json")
    cmd = ([sys.executable, "-m", "radiosity_addon.cli", path, "-o", outb, "--domain", "point",
            "--report", rep, "--quiet"] + (["--content", "light"] if light else [])
           + os.environ.get("BENCH_REAL_ARGS", "").split())
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{name}: CLI exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    with open(rep) as fh:
        report = json.load(fh)
    attr = (report.get("settings") or {}).get("attribute_name", "Radiosity")
    bpy.ops.wm.open_mainfile(filepath=outb)
    cols = {}
    for ob in bpy.context.scene.objects:
        if ob.type != "MESH":
            continue
        a = ob.data.color_attributes.get(attr)
        if a is None:
            continue
        buf = np.empty(len(a.data) * 4, np.float32)
        a.data.foreach_get("color", buf)
        cols[ob.name] = (buf.reshape(-1, 4)[:, :3].astype(np.float64), a.domain)
    return cols, wall, report


def measure(X, R1, R2):
    """Noise-corrected relative RMSE, mean ratio, summed cross term, Cycles noise, means."""
    R = 0.5 * (R1 + R2)
    cross = (X - R1) * (X - R2)
    mr = float(R.mean()) if R.size else 0.0
    err = float(np.sqrt(max(cross.mean(), 0.0)) / mr) if mr > 0 else float("nan")
    ratio = float(X.mean() / mr) if mr > 0 else float("nan")
    noise = float(np.sqrt(np.mean((R1 - R2) ** 2) / 2) / mr) if mr > 0 else float("nan")
    return {"rmse": err, "ratio": ratio, "cross_sum": float(cross.sum()), "noise": noise,
            "mean_x": float(X.mean()), "mean_ref": mr, "values": int(X.size)}


def run_scene(key, name, workdir, samples_override=None, light=False):
    path = scenes.ensure(name)
    meta = scenes.load_labels(path)
    samples = samples_override or SAMPLES.get(name, 1024)
    refs = reference(path, name, samples, light)
    (R1d, t1, c1), (R2d, t2, c2) = refs[SEEDS[0]], refs[SEEDS[1]]
    X, wall, report = addon_bake(path, name, workdir, light)
    names = [n for n in R1d if n in X]
    missing = sorted(set(R1d) - set(X))
    bad_domain = [n for n in names if X[n][0].shape != R1d[n].shape]
    if bad_domain:
        raise RuntimeError(f"{name}: add-on/Cycles shapes differ for {bad_domain}")
    Xs = {n: X[n][0] for n in names}
    allX = np.concatenate([Xs[n] for n in names])
    allR1 = np.concatenate([R1d[n] for n in names])
    allR2 = np.concatenate([R2d[n] for n in names])
    total = measure(allX, allR1, allR2)
    # The same without the classes where Cycles' own answer is an artefact of exactly
    # coplanar faces (its rays start on both surfaces at once and bake 0 there).
    keep = {n: np.ones(len(Xs[n]), bool) for n in names}
    for cls, members in meta.get("classes", {}).items():
        if cls in REFERENCE_ARTEFACTS:
            for o, idx in members.items():
                if o in keep:
                    keep[o][idx] = False
    clean = (measure(np.concatenate([Xs[n][keep[n]] for n in names]),
                     np.concatenate([R1d[n][keep[n]] for n in names]),
                     np.concatenate([R2d[n][keep[n]] for n in names]))
             if not all(k.all() for k in keep.values()) else None)
    per_obj = {n: measure(Xs[n], R1d[n], R2d[n]) for n in names}
    classes = {}
    for cls, members in meta.get("classes", {}).items():
        parts = [(Xs[o][idx], R1d[o][idx], R2d[o][idx], o, idx) for o, idx in members.items() if o in Xs]
        if not parts or not sum(len(p[4]) for p in parts):
            continue
        m = measure(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                    np.concatenate([p[2] for p in parts]))
        m["vertices"] = int(sum(len(p[4]) for p in parts))
        m["share"] = m["cross_sum"] / total["cross_sum"] if total["cross_sum"] > 0 else float("nan")
        # Worst single vertex against its object's mean brightness (issue 12's 5 % rule).
        dev = 0.0
        for x, r1, r2, o, idx in parts:
            om = 0.5 * (R1d[o] + R2d[o]).mean()
            if om > 0:
                dev = max(dev, float(np.abs(x - 0.5 * (r1 + r2)).mean(axis=1).max() / om))
        m["max_vertex_dev_of_object_mean"] = dev
        classes[cls] = m
    # The vertices carrying most of the error (isolated fireflies show up here).
    cross = np.concatenate([((Xs[n] - R1d[n]) * (Xs[n] - R2d[n])).sum(1) for n in names])
    owner = np.concatenate([np.full(len(Xs[n]), k) for k, n in enumerate(names)])
    local = np.concatenate([np.arange(len(Xs[n])) for n in names])
    worst_v = []
    bpy.ops.wm.open_mainfile(filepath=path)
    for i in np.argsort(-cross)[:5]:
        n, j = names[owner[i]], int(local[i])
        ob = bpy.data.objects.get(n)
        co = tuple(round(c, 4) for c in (ob.matrix_world @ ob.data.vertices[j].co)) if ob else None
        worst_v.append({"object": n, "vertex": j, "position": co, "share": float(cross[i] / total["cross_sum"]),
                        "x": [round(float(v), 4) for v in Xs[n][j]],
                        "ref": [round(float(v), 4) for v in 0.5 * (R1d[n][j] + R2d[n][j])]})
    phases = {k: v for k, v in report.items() if k.endswith("_seconds") or k == "phases"}
    return {"key": key, "scene": name + (" (light only)" if light else ""), "blend": path, "triangles": meta.get("triangles"),
            "vertices": int(sum(len(Xs[n]) for n in names)), "objects": len(names),
            "missing_objects": missing, "cycles_samples": samples,
            "cycles_seconds": [t1, t2], "cycles_cached": [c1, c2],
            "addon_wall_seconds": wall, "addon_report_seconds": report.get("seconds"),
            "addon_phases": phases, "rays": report.get("rays"), "warnings": report.get("warnings", []),
            "total": total, "total_without_artefacts": clean, "objects_measures": per_obj, "classes": classes, "worst_vertices": worst_v}


def fmt_pct(v):
    return "   n/a" if v != v else f"{100 * v:5.1f}%"


def print_scene(r):
    t = r["total"]
    cyc = " + ".join(f"{s:.0f} s" + (" (cached)" if c else "") for s, c in zip(r["cycles_seconds"], r["cycles_cached"]))
    print(f"\n== {r['key']}  {r['scene']}: {r['triangles']} triangles, {r['objects']} objects, "
          f"{r['vertices']} vertices", flush=True)
    print(f"   RMSE {fmt_pct(t['rmse'])}  mean ratio {t['ratio']:.3f}  (Cycles noise per bake "
          f"{100 * t['noise']:.2f}% at {r['cycles_samples']} samples)")
    c = r.get("total_without_artefacts")
    if c:
        present = [k for k in REFERENCE_ARTEFACTS if k in r["classes"]]
        print(f"   without the vertices where Cycles' bake is an artefact or not comparable ({'; '.join(present)}): "
              f"RMSE {fmt_pct(c['rmse']).strip()}  mean ratio {c['ratio']:.3f}")
    print(f"   add-on {r['addon_wall_seconds']:.1f} s wall (report {r['addon_report_seconds'] or 0:.1f} s)"
          f"  |  Cycles {cyc}")
    if r["missing_objects"]:
        print(f"   not baked by the add-on: {', '.join(r['missing_objects'])}")
    worst = sorted(r["objects_measures"].items(), key=lambda kv: -(kv[1]["rmse"] if kv[1]["rmse"] == kv[1]["rmse"]
                                                                   else 1e9))[:3]
    print("   worst objects: " + "; ".join(f"{n} {fmt_pct(m['rmse'])} (ratio {m['ratio']:.3f})" for n, m in worst))
    tot = t["cross_sum"]
    if tot > 0:
        most = sorted(r["objects_measures"].items(), key=lambda kv: -kv[1]["cross_sum"])[:3]
        print("   most of the error: " + "; ".join(f"{n} {m['cross_sum'] / tot:.0%} of it ({fmt_pct(m['rmse']).strip()}, "
                                                   f"ratio {m['ratio']:.3f})" for n, m in most))
    print("   worst vertices (share of the error, object vertex @ world position: add-on vs Cycles RGB):")
    for v in r["worst_vertices"][:3]:
        print(f"     {v['share']:5.1%}  {v['object']} #{v['vertex']} @ {v['position']}: {v['x']} vs {v['ref']}")
    if r["classes"]:
        print(f"   {'vertex class':<32} {'verts':>6} {'RMSE':>7} {'ratio':>6} {'mean X':>8} {'mean R':>8} "
              f"{'share':>6} {'max dev':>7}")
        for cls, m in r["classes"].items():
            print(f"   {cls:<32} {m['vertices']:>6} {fmt_pct(m['rmse']):>7} {m['ratio']:>6.3f} {m['mean_x']:>8.4f} "
                  f"{m['mean_ref']:>8.4f} {fmt_pct(m['share']):>6} {fmt_pct(m['max_vertex_dev_of_object_mean']):>7}")
    for w in r["warnings"]:
        print(f"   warning: {w}")
    sys.stdout.flush()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="a,b,c,d", help="comma-separated keys (a,b,c,d) or scene names")
    ap.add_argument("--json", metavar="PATH", help="write all numbers as JSON (to diff runs)")
    ap.add_argument("--samples", type=int, default=int(os.environ.get("BENCH_REAL_SAMPLES", "0")) or None,
                    help="Cycles samples per reference bake (default: per scene)")
    ap.add_argument("--keep", metavar="DIR", help="keep the baked files and reports here")
    ap.add_argument("--light", action="store_true",
                    help="compare the light alone (add-on --content light against Cycles' Diffuse "
                         "bake without its color): the light transport, without the albedo at the "
                         "vertices (Cycles reads each texture at its own sample point)")
    a = ap.parse_args(argv)
    keys = [k.strip() for k in a.scenes.split(",") if k.strip()]
    print(f"bench-real: add-on CLI at default settings vs two Cycles seeds, per vertex; Blender "
          f"{bpy.app.version_string}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; "
          f"scenes in {scenes.DEFAULT_OUT}", flush=True)
    results = []
    # The baked copies are removed unless kept (a 262k-triangle scene's is ~50 MB).
    tmp = None if a.keep else tempfile.TemporaryDirectory(prefix="bench_real_")
    workdir = a.keep or tmp.name
    os.makedirs(workdir, exist_ok=True)
    for k in keys:
        name = SCENES.get(k, k)
        r = run_scene(k, name, workdir, a.samples, a.light)
        print_scene(r)
        results.append(r)
    print(f"\nsummary (load average {os.getloadavg()[0]:.1f})")
    print(f"  {'scene':<28} {'RMSE':>7} {'ratio':>6} {'add-on s':>9} {'Cycles s':>9}")
    for r in results:
        print(f"  {r['scene']:<28} {fmt_pct(r['total']['rmse']):>7} {r['total']['ratio']:>6.3f} "
              f"{r['addon_wall_seconds']:>9.1f} {sum(r['cycles_seconds']) / 2:>9.1f}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"blender": bpy.app.version_string, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                       "results": results}, fh, indent=1)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
