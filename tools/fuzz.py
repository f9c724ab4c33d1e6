"""Fuzz the headless bake with randomly generated bad and odd scenes (`make fuzz`).

    python tools/fuzz.py [--count N] [--seed S] [--keep DIR]

Each scene mixes some of: degenerate faces, huge and tiny scales, an object scaled by
inf, NaN vertices, n-gons, instances (linked duplicates and collection instances), far
objects, point / sun / area lights, glowing faces and a World color.  Every scene is
baked by the CLI in its own process (so a crash is caught too), and must either

* bake (exit 0) with finite colors, where every written object that came out all black
  is named in a warning (no silent zero), or
* fail with exit status 1 or 2 and a one-line ``radiosity: error: ...`` message,

never a traceback, a signal, or another exit status.  Failing scenes are kept (with
--keep, or in a temporary folder that is printed) to be reproduced by hand.
Exit status: 0 when every scene passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# ---------------------------------------------------------------- scene generation
FEATURES = ("degenerate", "huge", "tiny", "inf_scale", "nan", "ngon", "instances",
            "collection_instance", "far", "point", "sun", "area", "glow", "world", "modifier")


def _material(bpy, name, color, strength=0.0):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    p = mat.node_tree.nodes.get("Principled BSDF")
    p.inputs["Base Color"].default_value = (*color, 1.0)
    if strength > 0:
        p.inputs["Emission Color"].default_value = (1.0, 0.9, 0.8, 1.0)
        p.inputs["Emission Strength"].default_value = strength
    return mat


def _mesh(bpy, name, verts, faces, mat=None, location=(0, 0, 0), scale=(1, 1, 1)):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(f) for f in faces])
    me.update()
    if mat is not None:
        me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    ob.location = location
    ob.scale = scale
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _box(bpy, name, rng, mat, **kw):
    s = rng.uniform(0.2, 2.0, 3)
    v = [(x * s[0], y * s[1], z * s[2]) for x in (-1, 1) for y in (-1, 1) for z in (0, 2)]
    f = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return _mesh(bpy, name, v, f, mat, **kw)


def build_scene(bpy, rng, features):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    white = _material(bpy, "White", (0.8, 0.8, 0.8))
    red = _material(bpy, "Red", (0.8, 0.1, 0.1))
    n = 8
    g = np.linspace(-5, 5, n + 1)
    verts = [(x, y, 0.0) for y in g for x in g]
    faces = [(j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i)
             for j in range(n) for i in range(n)]
    _mesh(bpy, "Ground", verts, faces, white)
    for k in range(int(rng.integers(1, 4))):
        _box(bpy, f"Box{k}", rng, red if k % 2 else white,
             location=(rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0))
    lit = False
    if "degenerate" in features:
        _mesh(bpy, "Sliver", [(0, 0, 1), (1, 0, 1), (2, 0, 1), (0, 0, 1)], [(0, 1, 2), (0, 3, 1)], white)
    if "huge" in features:
        # A huge block under everything (its top 1 m below the ground: it encloses nothing).
        s = float(10 ** rng.uniform(3, 6))
        ob = _box(bpy, "Huge", rng, white, scale=(s,) * 3)
        ob.location.z = -1.0 - s * max(v.co.z for v in ob.data.vertices)
    if "tiny" in features:
        _box(bpy, "Tiny", rng, white, location=(1, 1, 0.5), scale=(float(10 ** rng.uniform(-6, -3)),) * 3)
    if "inf_scale" in features:
        _box(bpy, "Infinite", rng, white, scale=(math.inf,) * 3)
    if "nan" in features:
        ob = _box(bpy, "NotANumber", rng, white, location=(2, -2, 0))
        ob.data.vertices[int(rng.integers(0, 8))].co = (math.nan, 0.0, 0.0)
    if "ngon" in features:
        k = int(rng.integers(5, 40))
        a = np.linspace(0, 2 * np.pi, k, endpoint=False)
        r = 1 + 0.5 * (rng.random(k) if rng.random() < 0.5 else 0)     # sometimes concave
        _mesh(bpy, "Ngon", np.c_[r * np.cos(a), r * np.sin(a), np.full(k, 1.5)], [tuple(range(k))], white)
    if "instances" in features:
        src = _box(bpy, "Shared", rng, white, location=(-2, 2, 0))
        for i in range(int(rng.integers(1, 5))):
            ob = bpy.data.objects.new(f"Shared.{i}", src.data)
            ob.location = (rng.uniform(-4, 4), rng.uniform(-4, 4), 0.0)
            ob.rotation_euler = (0, 0, rng.uniform(0, 6.3))
            bpy.context.scene.collection.objects.link(ob)
    if "collection_instance" in features:
        coll = bpy.data.collections.new("Props")
        _box(bpy, "Prop", rng, red)
        prop = bpy.data.objects["Prop"]
        bpy.context.scene.collection.objects.unlink(prop)
        coll.objects.link(prop)
        for i in range(int(rng.integers(1, 4))):
            inst = bpy.data.objects.new(f"PropInstance{i}", None)
            inst.instance_type = "COLLECTION"
            inst.instance_collection = coll
            inst.location = (rng.uniform(-4, 4), rng.uniform(-4, 4), 0.0)
            bpy.context.scene.collection.objects.link(inst)
    if "far" in features:
        _box(bpy, "Far", rng, white, location=(float(10 ** rng.uniform(4, 9)), 0.0, 0.0))
    if "modifier" in features:
        ob = _box(bpy, "Smooth", rng, white, location=(0, -3, 0))
        ob.modifiers.new("Subdivision", "SUBSURF").levels = 1
    for kind in ("point", "sun", "area"):
        if kind in features:
            light = bpy.data.lights.new(kind, kind.upper())
            light.energy = {"point": 500.0, "sun": 3.0, "area": 200.0}[kind]
            ob = bpy.data.objects.new(kind, light)
            ob.location = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(2, 5))
            bpy.context.scene.collection.objects.link(ob)
            lit = True
    if "glow" in features:
        _mesh(bpy, "Glow", [(-0.5, -0.5, 3), (0.5, -0.5, 3), (0.5, 0.5, 3), (-0.5, 0.5, 3)],
              [(3, 2, 1, 0)], _material(bpy, "Glow", (0.8, 0.8, 0.8), 20.0))
        lit = True
    if "world" in features or not lit:
        world = bpy.data.worlds.new("World")
        world.color = (0.3, 0.35, 0.4)
        bpy.context.scene.world = world
    st = bpy.context.scene.radiosity
    st.rays_per_patch, st.tolerance, st.direct_samples, st.gather_samples = 32, 0.05, 8, 16
    st.apply_modifiers = bool(rng.random() < 0.5)


# ---------------------------------------------------------------- checking a bake
def _colors(mesh, name):
    attr = mesh.color_attributes.get(name)
    if attr is None:
        return None
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", buf)
    return buf.reshape(-1, 4)[:, :3]


def check(bpy, res, out, report):
    """A list of problems with one bake (empty: it passed)."""
    problems = []
    err = res.stderr.strip().splitlines()
    last = err[-1] if err else ""
    if "Traceback" in res.stderr:
        problems.append("a traceback on stderr")
    if res.returncode == 0:
        if not os.path.isfile(out) or not os.path.isfile(report):
            return problems + ["exit 0 but no output file or report"]
        data = json.loads(open(report).read())
        warnings = " ".join(data.get("warnings", []))
        bpy.ops.wm.open_mainfile(filepath=out)
        for o in data["objects"]:
            if not o["written"]:
                continue
            ob = bpy.data.objects.get(o["object"])
            c = None if ob is None else _colors(ob.data, "Radiosity")
            if c is None:
                problems.append(f"{o['object']}: reported written, no attribute")
            elif not np.isfinite(c).all():
                problems.append(f"{o['object']}: non-finite colors")
            elif c.max(initial=0.0) <= 0.0 and o["object"] not in warnings:
                problems.append(f"{o['object']}: all black, and no warning names it")
    elif res.returncode in (1, 2):
        if not last.startswith("radiosity: error: "):
            problems.append(f"exit {res.returncode} without a one-line error: {last!r}")
    else:
        problems.append(f"exit status {res.returncode}: {last!r}")
    return problems


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=int(os.environ.get("FUZZ_COUNT", 12)))
    ap.add_argument("--seed", type=int, default=int(os.environ.get("FUZZ_SEED", 0)))
    ap.add_argument("--keep", help="folder for the scenes (default: a temporary one)")
    args = ap.parse_args(argv)
    sys.path.insert(0, REPO)
    import bpy

    import radiosity_addon
    radiosity_addon.register()
    folder = args.keep or tempfile.mkdtemp(prefix="radiosity-fuzz-")
    os.makedirs(folder, exist_ok=True)
    failed = []
    outcomes = {}
    for k in range(args.count):
        rng = np.random.default_rng([args.seed, k])
        features = sorted(f for f in FEATURES if rng.random() < 0.3)
        src = os.path.join(folder, f"scene{k:03d}.blend")
        out, report = src.replace(".blend", "_baked.blend"), src.replace(".blend", ".json")
        build_scene(bpy, rng, features)
        bpy.ops.wm.save_as_mainfile(filepath=src)
        res = subprocess.run([sys.executable, "-m", "radiosity_addon.cli", src, "--quiet",
                              "--output", out, "--report", report],
                             cwd=REPO, capture_output=True, text=True, timeout=600)
        problems = check(bpy, res, out, report)
        last = (res.stderr.strip().splitlines() or [""])[-1]
        outcome = "baked" if res.returncode == 0 else f"exit {res.returncode}"
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        print(f"fuzz {k:3d} [{', '.join(features) or 'plain'}]: {outcome}"
              + ("" if res.returncode == 0 else f" ({last[len('radiosity: error: '):][:90]})")
              + ("" if not problems else "  FAIL: " + "; ".join(problems)), flush=True)
        if problems:
            failed.append((src, problems))
    print(f"fuzz: {args.count} scenes, " + ", ".join(f"{v} {k}" for k, v in sorted(outcomes.items()))
          + f"; {len(failed)} failed" + (f" (scenes in {folder})" if failed else ""))
    sys.stdout.flush()
    os._exit(1 if failed else 0)        # (the bpy 4.2 wheel can crash at interpreter exit)


if __name__ == "__main__":
    main()
