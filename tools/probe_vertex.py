# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's colors at chosen vertices, split into direct and indirect light.

    .venv/bin/python tools/probe_vertex.py FILE.blend OBJECT x,y,z [x,y,z ...] [--set key=value ...]

Bakes FILE.blend's scene in this process at its saved settings (POINT domain; ``--set``
overrides BakeSettings fields, e.g. ``--set gather_samples=1024``), and prints for the
vertex of OBJECT nearest each world position its color (RGB summed), the part that is
emission and direct light (``corner_radiance(direct_out=...)``) and the rest (indirect).
The file is not changed.  For checking a vertex against a closed form or against
Cycles' 0-bounce bake (``make bench-split`` does the same per object).
"""
import argparse
import ast
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("blend")
    ap.add_argument("object")
    ap.add_argument("points", nargs="+", help="world positions x,y,z")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    a = ap.parse_args(argv)
    import bpy

    from radiosity_addon.blender.pipeline import BakeJob, BakeSettings

    over = {}
    for kv in a.set:
        k, _, v = kv.partition("=")
        try:
            over[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            over[k] = v
    bpy.ops.wm.open_mainfile(filepath=a.blend)
    if not hasattr(bpy.types.Scene, "radiosity"):
        # The file's own bake settings (unregistered, from_scene read the defaults: a
        # Sponza vertex probed 0.07 where the CLI baked 0.83).
        from radiosity_addon import register
        register()
    sc = bpy.context.scene
    job = BakeJob(sc, settings=BakeSettings.from_scene(sc, domain="POINT", **over)).prepare()
    sol = job.solve()
    parts = {}
    corners = job.shade(sol, direct_out=parts)
    full = job.colors(corners=corners)[a.object][:, :3]
    direct = job.colors(corners=parts["radiance"])[a.object][:, :3]
    ob = bpy.data.objects[a.object]
    P = np.array([ob.matrix_world @ v.co for v in ob.data.vertices])
    for s in a.points:
        t = np.array([float(c) for c in s.split(",")])
        i = int(np.argmin(np.linalg.norm(P - t, axis=1)))
        f, d = float(full[i].sum()), float(direct[i].sum())
        print(f"{a.object} #{i} at {np.round(P[i], 4).tolist()}: color {f:.4f} = direct {d:.4f} + indirect {f - d:.4f}")


if __name__ == "__main__":
    main()
