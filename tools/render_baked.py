#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Render a picture of only the baked colors of a .blend, from its scene camera.

    .venv/bin/python tools/render_baked.py BAKED.blend OUT.png [--attribute Radiosity]
                                           [--resolution 512] [--exposure 0]
    .venv/bin/python tools/render_baked.py BAKED.glb OUT.png      (a glTF from Export glTF)

Workbench engine, flat lighting, color type Attribute ('VERTEX': the active color
attribute), no shadows, cavity, outline or specular, view transform Standard: each pixel
is the baked (linear) color, shown as sRGB. No light is computed here. Meshes without the
attribute are hidden from the picture, so nothing unbaked shows. ``--exposure`` is a
display exposure (stops) of the picture only; the file is not saved.

Runs with the bpy wheel's Python (``make demo``) or inside Blender:
``blender -b BAKED.blend --python-exit-code 1 --python tools/render_baked.py -- BAKED.blend OUT.png``.
"""

from __future__ import annotations

import argparse
import os
import sys


def parse(argv):
    argv = argv[argv.index("--") + 1:] if "--" in argv else argv[1:]
    p = argparse.ArgumentParser(description="Render only the baked colors from the scene camera.")
    p.add_argument("blend", help="the baked .blend file")
    p.add_argument("output", help="the PNG to write")
    p.add_argument("--attribute", default="Radiosity", help="color attribute to show (default Radiosity)")
    p.add_argument("--resolution", type=int, default=512, help="picture width in pixels (default 512)")
    p.add_argument("--exposure", type=float, default=0.0, help="display exposure in stops (default 0)")
    p.add_argument("--scene", help="scene name (default: the file's active scene)")
    return p.parse_args(argv)


def main(argv) -> int:
    args = parse(argv)
    import bpy

    if not os.path.isfile(args.blend):
        print(f"render_baked: no such file: {args.blend}", file=sys.stderr)
        return 2
    if args.blend.lower().endswith((".glb", ".gltf")):
        # A glTF written by Export glTF: Blender's importer puts COLOR_0 in "Color".
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        bpy.ops.import_scene.gltf(filepath=os.path.abspath(args.blend))
        scene = bpy.context.scene
        scene.camera = next((ob for ob in scene.objects if ob.type == "CAMERA"), None)
        if args.attribute == "Radiosity":
            args.attribute = "Color"
    else:
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend), load_ui=False)
        scene = bpy.data.scenes[args.scene] if args.scene else bpy.context.scene
    if scene.camera is None:
        print(f"render_baked: scene {scene.name!r} has no camera", file=sys.stderr)
        return 1

    shown = 0
    for ob in scene.objects:
        if ob.type != "MESH":
            continue
        ca = ob.data.color_attributes
        if ca.get(args.attribute) is None:
            ob.hide_render = True          # unbaked: keep it out of the picture
            continue
        ca.active_color_name = args.attribute
        ca.render_color_index = ca.find(args.attribute)
        ob.hide_render = False
        shown += 1
    if shown == 0:
        print(f"render_baked: no mesh in {args.blend} has a color attribute {args.attribute!r}",
              file=sys.stderr)
        return 1

    r = scene.render
    r.engine = "BLENDER_WORKBENCH"
    aspect = r.resolution_y / r.resolution_x if r.resolution_x else 1.0
    r.resolution_x = args.resolution
    r.resolution_y = max(1, round(args.resolution * aspect))
    r.resolution_percentage = 100
    r.film_transparent = False
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    r.image_settings.compression = 100
    r.filepath = os.path.abspath(args.output)
    # No metadata (date, time, render time, file name): the same bake gives the same bytes.
    for name in dir(r):
        if name.startswith("use_stamp"):
            setattr(r, name, False)

    d = scene.display
    d.render_aa = "8"
    sh = d.shading
    sh.light = "FLAT"
    sh.color_type = "VERTEX"
    sh.show_shadows = False
    sh.show_cavity = False
    sh.show_object_outline = False
    sh.show_specular_highlight = False
    sh.show_xray = False
    sh.use_dof = False
    if scene.world is not None:
        scene.world.color = (0.0, 0.0, 0.0)   # background: black, not a fake sky

    vs = scene.view_settings
    vs.view_transform = "Standard"
    vs.look = "None"
    vs.exposure = args.exposure
    vs.gamma = 1.0
    vs.use_curve_mapping = False

    os.makedirs(os.path.dirname(r.filepath) or ".", exist_ok=True)
    bpy.ops.render.render(write_still=True, scene=scene.name)
    if not os.path.isfile(r.filepath):
        print(f"render_baked: Blender wrote no picture to {r.filepath}", file=sys.stderr)
        return 1
    print(f"render_baked: wrote {os.path.relpath(r.filepath)} ({r.resolution_x}x{r.resolution_y}, "
          f"{shown} baked meshes)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
