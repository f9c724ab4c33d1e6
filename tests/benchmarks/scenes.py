# SPDX-License-Identifier: GPL-3.0-or-later
"""Realistic benchmark scenes, built with bpy + NumPy (``foreach_set``) and saved as .blend.

    .venv/bin/python tests/benchmarks/scenes.py [--out /tmp/rscenes] [NAME ...]

Scenes (NAME):

``cornell_blocks_n{N}[_welded]``  (a) The Cornell box as published (Cornell University
    Program of Computer Graphics, "Cornell Box Data"; the geometry of
    demo_blend/make_demo_scenes.py) with both blocks standing on the floor, N quads per
    wall side, block faces cut to the same quad size: each block face a separate grid
    (default) or each block welded into one mesh (``_welded``).  Light 0.5 mm below the
    ceiling, Emission (17, 12, 4); Diffuse BSDFs; black world.
``interior``  (b) A 5 x 4 x 2.7 m room: floor, wall and ceiling grids whose lines do not
    follow the furniture; 1.5 cm baseboards and 2.5 cm crown mouldings; a sofa whose
    closed base box encloses a point lamp (its back cushion and arms cut into the base);
    a table; a sideboard with a coplanar paper decal on its top (and one on the table);
    a floor lamp whose open shade is 2.5 cm around a small point light (its stand ends
    15 cm below the bulb); a ceiling point lamp.  (Two room lamps + the enclosed one.)
    The table's paper label lies 0.1 mm above its top, the sideboard's exactly in the
    plane of its top (Cycles bakes that one black: its rays start inside the top).
``statue``  (c) One closed, noisy displaced icosphere (20,480 triangles) under a sun and
    a uniform sky; nothing else.
``cornell_coarse``  (d) The Cornell box as commonly distributed as an OBJ: one quad per
    wall and per block face, the light a single quad 2.8 mm below the ceiling.
``atrium_250k`` / ``atrium_1m``  (e) A procedural Sponza-like atrium: a courtyard with a
    textured floor (an Image Texture made here and packed), two storeys of arcades
    (pillars, arches, friezes, gallery slabs), curtains, vases, planters, statues, a
    roof rim; ~100 objects; grids that do not follow the objects; sun + sky.

``sponza`` / ``sponza_normalmaps``  (f) The real Crytek Sponza (262,267 triangles, 25
    materials, alpha-masked plants and chains), imported from glTF as a user does, one
    object per material, under a sun and a sky color; not in the repository: read from
    $SPONZA_GLTF (default ~/.cache/radiosity-bench/sponza/Sponza.gltf; KhronosGroup
    glTF-Sample-Models 2.0/Sponza/glTF, CC BY 3.0, Frank Meinl / Crytek).  ``sponza``
    unlinks the normal maps (the add-on does not read them), ``_normalmaps`` keeps them.

Next to each ``NAME.blend`` a ``NAME.labels.json`` lists vertex classes the benches
report separately ({"classes": {class: {object: [vertex index, ...]}}, "version": ...});
a scene is rebuilt when its labels file is missing or from an older builder version.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import numpy as np

import bpy

VERSION = 6
DEFAULT_OUT = os.environ.get("RSCENES", "/tmp/rscenes")

# ------------------------------------------------------------------ Cornell Box Data (mm, Y up)
# The published data, as the demo scene has it (one copy in the repository).
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "demo_blend"))
from make_demo_scenes import (CORNELL_BACK_WALL, CORNELL_CEILING, CORNELL_FLOOR,  # noqa: E402
                              CORNELL_LEFT_WALL, CORNELL_LIGHT, CORNELL_RIGHT_WALL,
                              CORNELL_SHORT_BLOCK, CORNELL_TALL_BLOCK)

CORNELL_WALLS = {
    "Floor": CORNELL_FLOOR,
    "Ceiling": CORNELL_CEILING,
    "Back Wall": CORNELL_BACK_WALL,
    "Right Wall (green)": CORNELL_RIGHT_WALL,
    "Left Wall (red)": CORNELL_LEFT_WALL,
}
WHITE = (0.725, 0.71, 0.68)
RED = (0.63, 0.065, 0.05)
GREEN = (0.14, 0.45, 0.091)
LIGHT_RADIANCE = (17.0, 12.0, 4.0)


def cornell_to_blender(p):
    """Cornell data point (mm, Y up, camera at -z) -> Blender metres, Z up (as the demo)."""
    p = np.asarray(p, np.float64)
    return np.stack([(278.0 - p[..., 0]) / 1000.0, p[..., 2] / 1000.0, p[..., 1] / 1000.0], -1)


# ------------------------------------------------------------------ geometry in NumPy
# A "geo" is (V (n,3) float64, [faces (F,k) int, ...]) with one array per polygon size.

def grid(corners, nu, nv):
    """Bilinear nu x nv grid of quads over ``corners`` (4,3), wound like the corners."""
    c0, c1, c2, c3 = np.asarray(corners, np.float64)
    t = np.linspace(0.0, 1.0, nv + 1)[:, None, None]
    s = np.linspace(0.0, 1.0, nu + 1)[None, :, None]
    a = c0 + (c3 - c0) * t
    b = c1 + (c2 - c1) * t
    P = (a + (b - a) * s).reshape(-1, 3)
    idx = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
    F = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    return P, [F]


def merge(*geos):
    Vs, polys, off = [], {}, 0
    for V, fl in geos:
        Vs.append(V)
        for F in fl:
            polys.setdefault(F.shape[1], []).append(F + off)
        off += len(V)
    return np.concatenate(Vs), [np.concatenate(v) for v in polys.values()]


def weld(geo, tol=1e-6):
    V, fl = geo
    key = np.round(V / tol).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    return V[first], [inv[F] for F in fl]


def transform(geo, M=None, t=(0, 0, 0)):
    V, fl = geo
    if M is not None:
        V = V @ np.asarray(M, np.float64).T
    return V + np.asarray(t, np.float64), fl


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def oriented(corners, toward=None, away=None):
    c = np.asarray(corners, np.float64)
    n = np.cross(c[1] - c[0], c[3] - c[0]) + np.cross(c[3] - c[2], c[1] - c[2])
    centre = c.mean(0)
    ref = (np.asarray(toward) - centre) if toward is not None else (centre - np.asarray(away))
    return c[[0, 3, 2, 1]] if n @ ref < 0 else c


def signed_volume(geo):
    V, fl = geo
    vol = 0.0
    for F in fl:
        for k in range(1, F.shape[1] - 1):
            a, b, c = V[F[:, 0]], V[F[:, k]], V[F[:, k + 1]]
            vol += np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    return vol


def outward(geo):
    """Flip every face of a closed, consistently wound mesh when its volume is negative."""
    if signed_volume(geo) < 0:
        return geo[0], [F[:, ::-1].copy() for F in geo[1]]
    return geo


def box(lo, hi, cell, bottom=True, top=True, welded=True):
    """Axis-aligned box, outward faces, each face an (about) ``cell``-sized grid."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ext = hi - lo
    n = [max(1, int(round(e / cell))) for e in ext]
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    P = lambda x, y, z: (x, y, z)  # noqa: E731
    faces = [  # (corners, (axis along c0->c1, axis along c0->c3))
        ((P(x0, y0, z0), P(x1, y0, z0), P(x1, y0, z1), P(x0, y0, z1)), (0, 2)),
        ((P(x1, y0, z0), P(x1, y1, z0), P(x1, y1, z1), P(x1, y0, z1)), (1, 2)),
        ((P(x1, y1, z0), P(x0, y1, z0), P(x0, y1, z1), P(x1, y1, z1)), (0, 2)),
        ((P(x0, y1, z0), P(x0, y0, z0), P(x0, y0, z1), P(x0, y1, z1)), (1, 2)),
    ]
    if top:
        faces.append(((P(x0, y0, z1), P(x1, y0, z1), P(x1, y1, z1), P(x0, y1, z1)), (0, 1)))
    if bottom:
        faces.append(((P(x0, y1, z0), P(x1, y1, z0), P(x1, y0, z0), P(x0, y0, z0)), (0, 1)))
    centre = (lo + hi) / 2
    parts = [grid(oriented(c, away=centre), n[a], n[b]) for c, (a, b) in faces]
    g = merge(*parts)
    return weld(g) if welded else g


def cylinder(radius, z0, z1, seg, rings, caps=True):
    """Cylinder around the z axis; caps as n-gons; outward."""
    th = np.linspace(0, 2 * math.pi, seg, endpoint=False)
    z = np.linspace(z0, z1, rings + 1)
    V = np.stack([np.broadcast_to(radius * np.cos(th), (rings + 1, seg)),
                  np.broadcast_to(radius * np.sin(th), (rings + 1, seg)),
                  np.broadcast_to(z[:, None], (rings + 1, seg))], -1).reshape(-1, 3)
    idx = np.arange((rings + 1) * seg).reshape(rings + 1, seg)
    nxt = np.roll(idx, -1, axis=1)
    F = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 4)
    fl = [F]
    if caps:
        fl.append(np.stack([idx[-1], idx[0][::-1]]))     # top CCW from above, bottom reversed
    return V, fl


def profile_solid(r_of_z, z, seg):
    """Closed solid of revolution (vase): radii r at heights z, n-gon caps."""
    th = np.linspace(0, 2 * math.pi, seg, endpoint=False)
    r = np.asarray(r_of_z, float)
    V = np.stack([r[:, None] * np.cos(th), r[:, None] * np.sin(th),
                  np.broadcast_to(np.asarray(z, float)[:, None], (len(z), seg))], -1).reshape(-1, 3)
    idx = np.arange(len(z) * seg).reshape(len(z), seg)
    nxt = np.roll(idx, -1, axis=1)
    F = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 4)
    return V, [F, np.stack([idx[-1], idx[0][::-1]])]


def arch(r_in, r_out, depth, seg):
    """Half-annulus solid in the xz plane (spanning x in [-r_out, r_out], z >= 0), depth
    along y centred on 0; closed and outward."""
    th = np.linspace(0, math.pi, seg + 1)
    sec = np.array([[r_in, -depth / 2], [r_out, -depth / 2], [r_out, depth / 2], [r_in, depth / 2]])
    V = np.stack([sec[None, :, 0] * np.cos(th)[:, None],
                  np.broadcast_to(sec[None, :, 1], (seg + 1, 4)),
                  sec[None, :, 0] * np.sin(th)[:, None]], -1).reshape(-1, 3)
    idx = np.arange((seg + 1) * 4).reshape(seg + 1, 4)
    nx = np.roll(idx, -1, axis=1)
    F = np.stack([idx[:-1], idx[1:], nx[1:], nx[:-1]], -1).reshape(-1, 4)
    caps = np.stack([idx[0], idx[-1][::-1]])
    return outward((V, [np.concatenate([F, caps])]))


def icosphere(subdiv):
    """Unit icosphere (triangles), built by midpoint subdivision in NumPy."""
    t = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdiv):
        e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        inv = inv.ravel()
        mid = V[uniq].mean(1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(V) + inv.reshape(3, -1)            # midpoints of edges 01, 12, 20
        V = np.concatenate([V, mid])
        a, b, c = F.T
        F = np.concatenate([np.stack([a, m[0], m[2]], 1), np.stack([b, m[1], m[0]], 1),
                            np.stack([c, m[2], m[1]], 1), np.stack([m[0], m[1], m[2]], 1)])
    return outward((V, [F]))


def noise3(P, seed, octaves=4):
    """Smooth pseudo-noise: a sum of random sine waves (deterministic)."""
    rng = np.random.default_rng(seed)
    out = np.zeros(len(P))
    for o in range(octaves):
        for _ in range(6):
            k = rng.normal(size=3) * (2.0 ** o) * 1.5
            out += np.sin(P @ k + rng.uniform(0, 2 * math.pi)) / (2.0 ** o)
    return out / 6.0


# ------------------------------------------------------------------ bpy
def new_scene(name):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    sc = bpy.context.scene
    sc.name = name
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.view_settings.view_transform = "Standard"
    return sc


def set_world(sc, color, strength):
    w = bpy.data.worlds.new("World")
    if bpy.app.version < (5, 0, 0):
        w.use_nodes = True
    bg = next(n for n in w.node_tree.nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = (*color, 1.0)
    bg.inputs["Strength"].default_value = strength
    w.color = color
    sc.world = w


def _material(name, color):
    mat = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    mat.diffuse_color = (*color, 1.0)
    return mat, nt, out


def diffuse(name, color):
    mat, nt, out = _material(name, color)
    b = nt.nodes.new("ShaderNodeBsdfDiffuse")
    b.inputs["Color"].default_value = (*color, 1.0)
    nt.links.new(b.outputs["BSDF"], out.inputs["Surface"])
    return mat


def emission(name, radiance):
    s = max(radiance)
    col = tuple(c / s for c in radiance)
    mat, nt, out = _material(name, col)
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*col, 1.0)
    e.inputs["Strength"].default_value = s
    nt.links.new(e.outputs["Emission"], out.inputs["Surface"])
    return mat


def textured(name, image, mean_color):
    """Diffuse BSDF whose color is an Image Texture on the UV map "UVMap"."""
    mat, nt, out = _material(name, mean_color)
    b = nt.nodes.new("ShaderNodeBsdfDiffuse")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = image
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = "UVMap"
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], b.inputs["Color"])
    nt.links.new(b.outputs["BSDF"], out.inputs["Surface"])
    return mat


def tile_image(name="FloorTiles", size=256):
    """Stone tiles with grout and per-tile tint, packed into the .blend (linear floats)."""
    y, x = np.mgrid[0:size, 0:size] / size
    tiles = 4
    tx, ty = np.floor(x * tiles), np.floor(y * tiles)
    rng = np.random.default_rng(7)
    tint = rng.uniform(0.75, 1.0, (tiles, tiles))[ty.astype(int), tx.astype(int)]
    grout = (np.minimum((x * tiles) % 1, (y * tiles) % 1) < 0.06)
    checker = ((tx + ty) % 2) * 0.15
    base = np.array([0.55, 0.48, 0.38])
    rgb = base[None, None] * (tint - checker)[..., None]
    rgb[grout] = (0.18, 0.17, 0.16)
    rgba = np.concatenate([rgb, np.ones((size, size, 1))], -1).astype(np.float32)
    img = bpy.data.images.new(name, size, size, alpha=False, float_buffer=False)
    img.colorspace_settings.name = "sRGB"
    srgb = np.where(rgba[..., :3] <= 0.0031308, rgba[..., :3] * 12.92,
                    1.055 * np.power(np.clip(rgba[..., :3], 0, 1), 1 / 2.4) - 0.055)
    rgba[..., :3] = srgb
    img.pixels.foreach_set(rgba.ravel())
    img.pack()
    return img


def add_mesh(sc, name, geo, mat, uv=None):
    """Mesh object from a geo with foreach_set (fast for 1M triangles)."""
    V, fl = geo
    fl = [F for F in fl if len(F)]
    sizes = np.concatenate([np.full(len(F), F.shape[1], np.int32) for F in fl])
    loops = np.concatenate([F.ravel() for F in fl]).astype(np.int32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(V))
    me.vertices.foreach_set("co", V.astype(np.float32).ravel())
    me.loops.add(len(loops))
    me.loops.foreach_set("vertex_index", loops)
    me.polygons.add(len(sizes))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
    me.polygons.foreach_set("loop_start", starts)
    me.polygons.foreach_set("loop_total", sizes)
    if uv is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.asarray(uv, np.float32)[loops].ravel())
    me.update(calc_edges=True)
    me.validate(clean_customdata=False)
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    ob.color = mat.diffuse_color
    sc.collection.objects.link(ob)
    return ob


def point_lamp(sc, name, loc, power, radius):
    ld = bpy.data.lights.new(name, "POINT")
    ld.energy = power
    ld.shadow_soft_size = radius
    ob = bpy.data.objects.new(name, ld)
    ob.location = loc
    sc.collection.objects.link(ob)
    return ob


def sun_lamp(sc, strength, elevation_deg, azimuth_deg, angle_deg=1.0, color=(1.0, 0.95, 0.88)):
    from mathutils import Vector

    ld = bpy.data.lights.new("Sun", "SUN")
    ld.energy = strength
    ld.angle = math.radians(angle_deg)
    ld.color = color
    ob = bpy.data.objects.new("Sun", ld)
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    to_sun = Vector((math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), math.sin(e)))
    ob.rotation_euler = (-to_sun).to_track_quat("-Z", "Y").to_euler()
    ob.location = to_sun * 20
    sc.collection.objects.link(ob)
    return ob


def save(path, labels, info=None):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    # Blender writes PATH@ and renames it over PATH: a reader never sees a half file.
    bpy.ops.wm.save_as_mainfile(filepath=path, compress=True, relative_remap=False)
    if os.path.exists(path + "1"):
        os.remove(path + "1")             # the backup of the previous build
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    tris = 0
    for o in meshes:
        n = np.empty(len(o.data.polygons), np.int32)
        o.data.polygons.foreach_get("loop_total", n)
        tris += int((n - 2).sum())
    meta = {"version": VERSION, "blend": path, "objects": len(meshes), "triangles": int(tris),
            "vertices": int(sum(len(o.data.vertices) for o in meshes)),
            "classes": {k: {o: [int(i) for i in idx] for o, idx in v.items()} for k, v in labels.items()}}
    meta.update(info or {})
    with open(labels_path(path), "w") as fh:
        json.dump(meta, fh)
    print(f"wrote {path}: {len(meshes)} mesh objects, {tris} triangles, "
          f"{os.path.getsize(path) / 1e6:.1f} MB", flush=True)


def labels_path(blend):
    return os.path.splitext(blend)[0] + ".labels.json"


# ------------------------------------------------------------------ (a), (d) Cornell box
def _footprints():
    out = []
    for data in (CORNELL_SHORT_BLOCK, CORNELL_TALL_BLOCK):
        bottom = cornell_to_blender(np.array([c for f in data[1:] for c in f if c[1] == 0.0]))
        c = bottom[:, :2].mean(0)
        ang = np.arctan2(bottom[:, 1] - c[1], bottom[:, 0] - c[0])
        pts = np.unique(np.round(bottom[:, :2], 9), axis=0)
        ang = np.arctan2(pts[:, 1] - c[1], pts[:, 0] - c[0])
        out.append(pts[np.argsort(ang)])          # CCW polygon
    return out


def _poly_dist(P, poly):
    """Distance from 2-D points P to the boundary of ``poly`` and inside flag (convex, CCW)."""
    d = np.full(len(P), np.inf)
    inside = np.ones(len(P), bool)
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        ab = b - a
        t = np.clip(((P - a) @ ab) / (ab @ ab), 0, 1)
        d = np.minimum(d, np.linalg.norm(P - (a + t[:, None] * ab), axis=1))
        inside &= (ab[0] * (P[:, 1] - a[1]) - ab[1] * (P[:, 0] - a[0])) > 0
    return d, inside


def make_cornell(path, n, welded=False, light_drop_mm=0.5, flat=False):
    """``flat``: every face flat-shaded (as Blender's OBJ importer makes a file without
    smoothing groups), else smooth (what a mesh made from Python is; a welded block is
    then one smooth box, its vertex normals leaning across its edges)."""
    sc = new_scene("Cornell Box")
    set_world(sc, (0.0, 0.0, 0.0), 0.0)
    mats = {"white": diffuse("White", WHITE), "red": diffuse("Red", RED),
            "green": diffuse("Green", GREEN), "light": emission("Light", LIGHT_RADIANCE)}
    inside = cornell_to_blender((278.0, 274.4, 279.6))
    patch = 0.5592 / n
    V_of = {}
    for name, data in CORNELL_WALLS.items():
        mat = mats["red" if "red" in name else "green" if "green" in name else "white"]
        quad = oriented(cornell_to_blender(np.array(data)), toward=inside)
        ob = add_mesh(sc, name, grid(quad, n, n), mat)
        V_of[name] = np.array([v.co[:] for v in ob.data.vertices])
    for name, data in (("Short Block", CORNELL_SHORT_BLOCK), ("Tall Block", CORNELL_TALL_BLOCK)):
        quads = [cornell_to_blender(np.array(f)) for f in data]
        centre = np.concatenate(quads).mean(0)
        centre[2] = quads[0][0][2] / 2
        quads = [oriented(q, away=centre) for q in quads]
        top = quads[0]
        n_h = max(1, max(int(round(np.linalg.norm(top[1] - top[0]) / patch)),
                         int(round(np.linalg.norm(top[3] - top[0]) / patch))))
        n_v = max(1, int(round(top[0][2] / patch)))
        parts = [grid(top, n_h, n_h)]
        for q in quads[1:]:
            horizontal = abs(q[1][2] - q[0][2]) < 1e-9
            parts.append(grid(q, n_h, n_v) if horizontal else grid(q, n_v, n_h))
        g = merge(*parts)
        ob = add_mesh(sc, name, weld(g) if welded else g, mats["white"])
        V_of[name] = np.array([v.co[:] for v in ob.data.vertices])
    light = cornell_to_blender(np.array([(x, y - light_drop_mm, z) for (x, y, z) in CORNELL_LIGHT]))
    light = oriented(light, toward=inside)
    nl = max(1, int(round(0.13 / patch)))
    add_mesh(sc, "Light", grid(light, nl, nl), mats["light"])
    if flat:
        for ob in sc.objects:
            ob.data.polygons.foreach_set("use_smooth", np.zeros(len(ob.data.polygons), bool))
            ob.data.update()

    # Vertex classes: the blocks' bottom rows (on the floor line), floor vertices within
    # one patch of a block's footprint edge (outside it), floor vertices under a block.
    fp = _footprints()
    labels = {"contact: block bottom row": {}, "contact: floor next to blocks": {},
              "buried: floor under blocks": {}, "blocks": {}}
    for name in ("Short Block", "Tall Block"):
        V = V_of[name]
        labels["contact: block bottom row"][name] = np.nonzero(V[:, 2] < 1e-6)[0]
        labels["blocks"][name] = np.arange(len(V))
    P = V_of["Floor"][:, :2]
    near = np.zeros(len(P), bool)
    buried = np.zeros(len(P), bool)
    for poly in fp:
        d, ins = _poly_dist(P, poly)
        near |= (~ins) & (d <= patch * 1.01)
        buried |= ins & (d > 1e-6)
    labels["contact: floor next to blocks"]["Floor"] = np.nonzero(near)[0]
    labels["buried: floor under blocks"]["Floor"] = np.nonzero(buried)[0]
    save(path, {k: {o: i for o, i in v.items() if len(i)} for k, v in labels.items()},
         {"emitters": ["Light"]})


# ------------------------------------------------------------------ (b) interior
def make_interior(path):
    sc = new_scene("Interior")
    set_world(sc, (0.0, 0.0, 0.0), 0.0)
    wallm = diffuse("Wall Paint", (0.75, 0.72, 0.66))
    ceilm = diffuse("Ceiling Paint", (0.8, 0.8, 0.8))
    floorm = diffuse("Oak", (0.42, 0.28, 0.16))
    trim = diffuse("Trim", (0.85, 0.85, 0.82))
    fabric = diffuse("Fabric", (0.25, 0.32, 0.45))
    wood = diffuse("Walnut", (0.30, 0.18, 0.10))
    paper = diffuse("Paper", (0.85, 0.83, 0.78))
    shade_m = diffuse("Shade", (0.8, 0.7, 0.5))
    metal = diffuse("Dark Metal", (0.1, 0.1, 0.1))
    W, D, H = 5.0, 4.0, 2.7
    centre = (W / 2, D / 2, H / 2)
    labels = {}

    def lab(cls, ob, idx=None):
        labels.setdefault(cls, {})[ob.name] = np.arange(len(ob.data.vertices)) if idx is None else idx

    def vco(ob):
        a = np.empty(len(ob.data.vertices) * 3, np.float32)
        ob.data.vertices.foreach_get("co", a)
        return a.reshape(-1, 3).astype(np.float64)

    # Room shell: 17 x 13 floor cells (0.294 x 0.308 m) whose lines follow nothing inside.
    add_mesh(sc, "Floor", grid(oriented(np.array([[0, 0, 0], [W, 0, 0], [W, D, 0], [0, D, 0]], float),
                                        toward=centre), 17, 13), floorm)
    add_mesh(sc, "Ceiling", grid(oriented(np.array([[0, 0, H], [W, 0, H], [W, D, H], [0, D, H]], float),
                                          toward=centre), 17, 13), ceilm)
    for name, q, nu in (("Wall South", [[0, 0, 0], [W, 0, 0], [W, 0, H], [0, 0, H]], 17),
                        ("Wall North", [[0, D, 0], [W, D, 0], [W, D, H], [0, D, H]], 17),
                        ("Wall West", [[0, 0, 0], [0, D, 0], [0, D, H], [0, 0, H]], 13),
                        ("Wall East", [[W, 0, 0], [W, D, 0], [W, D, H], [W, 0, H]], 13)):
        add_mesh(sc, name, grid(oriented(np.array(q, float), toward=centre), nu, 9), wallm)
    # Baseboards (1.5 cm x 8 cm) and crown mouldings (2.5 cm x 6 cm), closed boxes.
    t_b, h_b, t_c, h_c = 0.015, 0.08, 0.025, 0.06
    trims = []
    for k, (lo, hi) in enumerate((((0, 0, 0), (W, t_b, h_b)), ((0, D - t_b, 0), (W, D, h_b)),
                                  ((0, t_b, 0), (t_b, D - t_b, h_b)), ((W - t_b, t_b, 0), (W, D - t_b, h_b)))):
        trims.append(add_mesh(sc, f"Baseboard {k + 1}", box(lo, hi, 0.3), trim))
    for k, (lo, hi) in enumerate((((0, 0, H - h_c), (W, t_c, H)), ((0, D - t_c, H - h_c), (W, D, H)),
                                  ((0, t_c, H - h_c), (t_c, D - t_c, H)), ((W - t_c, t_c, H - h_c), (W, D - t_c, H)))):
        trims.append(add_mesh(sc, f"Crown Moulding {k + 1}", box(lo, hi, 0.3), trim))
    for ob in trims:
        lab("baseboard/moulding", ob)
    # Sofa: a closed base box (on four feet) enclosing a point lamp; back and arms cut into it.
    base_lo, base_hi = np.array([0.62, 3.02, 0.08]), np.array([2.58, 3.9, 0.42])
    sofa = [add_mesh(sc, "Sofa Base", box(base_lo, base_hi, 0.12), fabric),
            add_mesh(sc, "Sofa Back", box((0.62, 3.68, 0.30), (2.58, 3.95, 0.88), 0.12), fabric),
            add_mesh(sc, "Sofa Arm L", box((0.48, 3.0, 0.08), (0.70, 3.95, 0.62), 0.12), fabric),
            add_mesh(sc, "Sofa Arm R", box((2.50, 3.0, 0.08), (2.72, 3.95, 0.62), 0.12), fabric)]
    for k, (x, y) in enumerate(((0.55, 3.07), (2.65, 3.07), (0.55, 3.88), (2.65, 3.88))):
        sofa.append(add_mesh(sc, f"Sofa Foot {k + 1}", box((x - 0.03, y - 0.03, 0), (x + 0.03, y + 0.03, 0.08), 0.1),
                             metal))
    point_lamp(sc, "Lamp In Sofa", (1.6, 3.46, 0.25), 40.0, 0.02)
    for ob in sofa:
        V = vco(ob)
        ins = np.all((V > base_lo + 1e-4) & (V < base_hi - 1e-4), axis=1)
        if ins.any():
            lab("inside sofa", ob, np.nonzero(ins)[0])
        lab("sofa", ob)
    # Table (top + legs), rotated 17 degrees so its edges cross the floor grid.
    R = rot_z(math.radians(17))
    tc = np.array([3.55, 1.55, 0.0])
    geo = box((-0.6, -0.4, 0.72), (0.6, 0.4, 0.76), 0.1)
    table = [add_mesh(sc, "Table Top", transform(geo, R, tc), wood)]
    for k, (x, y) in enumerate(((-0.55, -0.35), (0.55, -0.35), (-0.55, 0.35), (0.55, 0.35))):
        table.append(add_mesh(sc, f"Table Leg {k + 1}",
                              transform(box((x - 0.025, y - 0.025, 0), (x + 0.025, y + 0.025, 0.72), 0.12), R, tc),
                              wood))
    # Decals: paper quads coplanar with the table top and the sideboard top.
    # The table's label lies 0.1 mm above the top (as decals usually are), the sideboard's
    # exactly in the plane of its top.
    zt = 0.76 + 1e-4
    dec1 = add_mesh(sc, "Decal Table", transform(grid(np.array([[-0.2, -0.1, zt], [0.1, -0.1, zt],
                                                               [0.1, 0.12, zt], [-0.2, 0.12, zt]]), 2, 2),
                                                  R, tc), paper)
    board = add_mesh(sc, "Sideboard", box((3.3, 3.5, 0.0), (4.6, 3.95, 0.8), 0.15), wood)
    dec2 = add_mesh(sc, "Decal Sideboard", grid(np.array([[3.6, 3.6, 0.8], [3.9, 3.6, 0.8],
                                                          [3.9, 3.82, 0.8], [3.6, 3.82, 0.8]]), 2, 2), paper)
    lab("decal 0.1 mm above a top", dec1)
    lab("decal coplanar with a top", dec2)
    # The sideboard top's own vertices under that decal (the same two coplanar surfaces:
    # Cycles bakes them 0 too).
    Vb = vco(board)
    under = ((Vb[:, 0] > 3.6 - 1e-6) & (Vb[:, 0] < 3.9 + 1e-6) & (Vb[:, 1] > 3.6 - 1e-6)
             & (Vb[:, 1] < 3.82 + 1e-6) & (np.abs(Vb[:, 2] - 0.8) < 1e-6))
    if under.any():
        lab("top under the coplanar decal", board, np.nonzero(under)[0])
    # Floor lamp: a stand, and an open shade 2.5 cm around a small bulb.
    lx, ly, lz = 4.55, 0.45, 1.5
    stand = add_mesh(sc, "Lamp Stand", transform(cylinder(0.012, 0.0, lz - 0.15, 8, 6), t=(lx, ly, 0)), metal)
    lab("lamp stand (top 15 cm below the bulb)", stand)
    add_mesh(sc, "Lamp Base", transform(cylinder(0.12, 0.0, 0.02, 24, 1), t=(lx, ly, 0)), metal)
    shade = add_mesh(sc, "Lamp Shade", transform(cylinder(0.025, lz - 0.04, lz + 0.05, 20, 4, caps=False),
                                                 t=(lx, ly, 0)), shade_m)
    lab("lamp shade", shade)
    point_lamp(sc, "Bulb", (lx, ly, lz), 25.0, 0.004)
    point_lamp(sc, "Ceiling Lamp", (2.3, 1.9, 2.45), 120.0, 0.05)
    save(path, labels)


# ------------------------------------------------------------------ (c) statue
def make_statue(path, subdiv=5):
    sc = new_scene("Statue")
    set_world(sc, (0.45, 0.55, 0.75), 1.0)
    V, fl = icosphere(subdiv)
    r = 1.0 + 0.28 * noise3(V * 1.3, seed=3, octaves=4)
    V = V * r[:, None] * np.array([0.6, 0.6, 1.0])
    V[:, 2] += 1.2
    add_mesh(sc, "Statue", (V, fl), diffuse("Marble", (0.7, 0.68, 0.64)))
    sun_lamp(sc, 3.0, 50.0, 210.0, angle_deg=1.5)
    save(path, {})


# ------------------------------------------------------------------ (e) atrium
def make_atrium(path, d):
    """d scales the resolution: triangles grow like d**2."""
    sc = new_scene("Atrium")
    set_world(sc, (0.45, 0.58, 0.85), 1.0)
    sun_lamp(sc, 5.0, 62.0, 150.0, angle_deg=1.0)
    img = tile_image()
    floor_m = textured("Floor Tiles", img, (0.45, 0.4, 0.32))
    stone = diffuse("Stone", (0.62, 0.58, 0.50))
    plaster = diffuse("Plaster", (0.72, 0.66, 0.56))
    brick = diffuse("Brick", (0.50, 0.30, 0.22))
    cloth = [diffuse("Curtain Red", (0.55, 0.08, 0.06)), diffuse("Curtain Green", (0.10, 0.35, 0.12)),
             diffuse("Curtain Blue", (0.08, 0.14, 0.45))]
    clay = diffuse("Terracotta", (0.60, 0.30, 0.18))
    leaf = diffuse("Leaves", (0.12, 0.32, 0.08))
    marble = diffuse("Marble", (0.75, 0.73, 0.70))
    X, Y, Hw = 10.0, 6.0, 12.0
    c = 0.25 / d                                   # cell size of walls and floors

    # Courtyard floor: one grid over the whole ground (its lines ignore the pillars).
    nx, ny = int(round(2 * X / c)), int(round(2 * Y / c))
    g = grid(np.array([[-X, -Y, 0], [X, -Y, 0], [X, Y, 0], [-X, Y, 0]], float), nx, ny)
    add_mesh(sc, "Floor", g, floor_m, uv=g[0][:, :2] / 2.0)
    # Outer walls (0.5 m thick) and a roof rim (cornice) around the top.
    t = 0.5
    for name, lo, hi in (("Wall North", (-X - t, Y, 0), (X + t, Y + t, Hw)),
                         ("Wall South", (-X - t, -Y - t, 0), (X + t, -Y, Hw)),
                         ("Wall West", (-X - t, -Y, 0), (-X, Y, Hw)),
                         ("Wall East", (X, -Y, 0), (X + t, Y, Hw))):
        add_mesh(sc, name, box(lo, hi, c, bottom=False), brick)
    for name, lo, hi in (("Rim North", (-X - t, Y - 0.6, Hw), (X + t, Y + t + 0.2, Hw + 0.35)),
                         ("Rim South", (-X - t, -Y - t - 0.2, Hw), (X + t, -Y + 0.6, Hw + 0.35)),
                         ("Rim West", (-X - t - 0.2, -Y + 0.6, Hw), (-X + 0.6, Y - 0.6, Hw + 0.35)),
                         ("Rim East", (X - 0.6, -Y + 0.6, Hw), (X + t + 0.2, Y - 0.6, Hw + 0.35))):
        add_mesh(sc, name, box(lo, hi, c), stone)
    # Two storeys of arcades on the long sides (y = +-3), galleries behind them.
    seg = int(24 * d)
    for side, sy in (("N", 1), ("S", -1)):
        ya = sy * 3.0
        for lvl, (z0, hp, rp, slab_z) in enumerate(((0.0, 3.5, 0.30, 4.6), (5.0, 3.0, 0.22, 9.5))):
            xs = np.arange(-9.0, 9.01, 2.0)
            for k, x in enumerate(xs):
                col = transform(cylinder(rp, z0 + 0.3, z0 + hp - 0.25, seg, int(12 * d)), t=(x, ya, 0))
                add_mesh(sc, f"Pillar {side}{lvl}-{k}", col, marble)
                base = box((x - rp - 0.08, ya - rp - 0.08, z0), (x + rp + 0.08, ya + rp + 0.08, z0 + 0.3), c / 2)
                cap = box((x - rp - 0.12, ya - rp - 0.12, z0 + hp - 0.25), (x + rp + 0.12, ya + rp + 0.12, z0 + hp),
                          c / 2)
                add_mesh(sc, f"Pillar Base {side}{lvl}-{k}", base, stone)
                add_mesh(sc, f"Capital {side}{lvl}-{k}", cap, stone)
            for k in range(len(xs) - 1):
                xm = (xs[k] + xs[k + 1]) / 2
                a = transform(arch(1.0 - rp - 0.12, 1.0, 2 * rp + 0.24, int(32 * d)), t=(xm, ya, z0 + hp))
                add_mesh(sc, f"Arch {side}{lvl}-{k}", a, stone)
            fz = z0 + hp + 1.0
            add_mesh(sc, f"Frieze {side}{lvl}", box((-X, ya - rp - 0.12, fz - 0.05), (X, ya + rp + 0.12, fz + 0.5), c),
                     plaster)
            y_in, y_out = (ya - sy * (rp + 0.12)), sy * Y
            add_mesh(sc, f"Gallery Slab {side}{lvl}",
                     box((-X, min(y_in, y_out), slab_z - 0.4), (X, max(y_in, y_out), slab_z), c), stone)
            if lvl == 1:
                # Curtains hanging between the upper pillars, waved, single-sided.
                for k in range(len(xs) - 1):
                    x0, x1 = xs[k] + rp + 0.1, xs[k + 1] - rp - 0.1
                    nu, nv = int(round((x1 - x0) / (0.1 / d))), int(round(2.2 / (0.1 / d)))
                    q = np.array([[x0, ya, z0 + 0.4], [x1, ya, z0 + 0.4], [x1, ya, z0 + 2.6], [x0, ya, z0 + 2.6]])
                    V, fl = grid(q, nu, nv)
                    V = V.copy()
                    V[:, 1] += sy * (0.45 + 0.08 * np.sin((V[:, 0] - x0) * 9.0) * (1.0 - (V[:, 2] - z0 - 0.4) / 2.4))
                    add_mesh(sc, f"Curtain {side}-{k}", (V, fl), cloth[k % 3])
    # Vases along the galleries, planters with shrubs and statues in the courtyard.
    zv = np.linspace(0, 1.0, int(16 * d) + 1)
    rv = 0.18 + 0.12 * np.sin(zv * 3.5) ** 2 * (1 - zv) + 0.04
    rng = np.random.default_rng(11)
    for k in range(24):
        x = -9.0 + 0.75 * k + rng.uniform(-0.1, 0.1)
        y = (4.6 if k % 2 else -4.6) + rng.uniform(-0.3, 0.3)
        z = 0.0 if k % 4 < 2 else 5.0
        add_mesh(sc, f"Vase {k}", transform(profile_solid(rv, zv, int(24 * d)), rot_z(rng.uniform(0, 6)),
                                            (x, y, z)), clay)
    for k, (x, y) in enumerate(((-6.5, -1.2), (-2.2, 1.3), (2.1, -1.4), (6.4, 1.1))):
        add_mesh(sc, f"Planter {k}", box((x - 0.6, y - 0.6, 0), (x + 0.6, y + 0.6, 0.7), c / 2), stone)
        V, fl = icosphere(3 + (d > 1.5))
        V = V * (1 + 0.2 * noise3(V * 2, seed=20 + k, octaves=3))[:, None] * 0.7
        add_mesh(sc, f"Shrub {k}", transform((V, fl), t=(x, y, 1.15)), leaf)
    for k, (x, y) in enumerate(((-8.3, 0.0), (8.3, 0.0), (0.0, -1.8), (0.0, 1.8))):
        V, fl = icosphere(4 + (d > 1.5))
        V = V * (1 + 0.25 * noise3(V * 1.5, seed=40 + k, octaves=4))[:, None] * np.array([0.4, 0.4, 0.9])
        add_mesh(sc, f"Statue {k}", transform((V, fl), t=(x, y, 1.0)), marble)
        add_mesh(sc, f"Pedestal {k}", box((x - 0.5, y - 0.5, 0), (x + 0.5, y + 0.5, 0.35), c / 2), stone)
    save(path, {})


# ------------------------------------------------------------------ registry
ATRIUM_DETAIL = {"atrium_250k": 1.1, "atrium_1m": 2.26}


# ------------------------------------------------------------------ (f) Crytek Sponza
#: Where the real Crytek Sponza is read from (glTF 2.0: Sponza.gltf + Sponza.bin + its
#: textures, as in KhronosGroup/glTF-Sample-Models 2.0/Sponza/glTF; Frank Meinl / Crytek,
#: modified by Morgan McGuire, PBR textures by Alexandre Pestana, CC BY 3.0).  Not in the
#: repository (51 MB); $SPONZA_GLTF overrides the path.
SPONZA_GLTF = os.environ.get("SPONZA_GLTF", os.path.expanduser("~/.cache/radiosity-bench/sponza/Sponza.gltf"))


def make_sponza(path, src=None, normal_maps=False):
    """The real Crytek Sponza as a user imports it (File > Import > glTF 2.0, the
    importer's defaults: Principled BSDFs with their textures, alpha-masked foliage and
    chains, split seams), under one sun through the courtyard and a sky color, its
    normal maps unlinked (``sponza``; ``sponza_normalmaps`` keeps them); the
    imported objects scaled by 2 and the scale left unapplied."""
    src = src or SPONZA_GLTF
    if not os.path.exists(src):
        raise FileNotFoundError(
            f"{src}: the Crytek Sponza glTF is not here. Get Sponza.gltf, Sponza.bin and the "
            "textures from KhronosGroup/glTF-Sample-Models (2.0/Sponza/glTF) into that folder, "
            "or set SPONZA_GLTF (without Sponza.bin: tools/rebuild_sponza.py builds it from "
            "public pieces).")
    sc = new_scene("Sponza")
    import addon_utils

    addon_utils.enable("io_scene_gltf2", default_set=True)
    bpy.ops.import_scene.gltf(filepath=src)
    # One object per material, as a level is usually split (the importer makes one mesh
    # of the glTF's 103 primitives).
    ob = next(o for o in sc.objects if o.type == "MESH")
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.separate(type="MATERIAL")
    bpy.ops.object.mode_set(mode="OBJECT")
    if not normal_maps:
        # The add-on does not read normal maps (a vertex holds one value, a normal map
        # changes the shading from texel to texel); Cycles' vertex bake reads the one at
        # the vertex's texel: a roof vertex came out 3x darker with it than without.
        for mat in bpy.data.materials:
            for node in (mat.node_tree.nodes if mat.node_tree else []):
                if node.bl_idname == "ShaderNodeBsdfPrincipled":
                    for link in list(node.inputs["Normal"].links):
                        mat.node_tree.links.remove(link)
    set_world(sc, (0.45, 0.55, 0.7), 1.0)
    sun_lamp(sc, 5.0, 62.0, 75.0, angle_deg=0.5)
    save(path, {TRANSPARENT_CORNERS: _transparent_corner_vertices(sc), METAL: _metal_vertices(sc)},
         {"source": src})


#: Vertices of metal (Metallic >= 0.5 at a corner): Cycles' Diffuse bake, the light alone,
#: is 0 there; the add-on's --content light writes the light (its full colors are dark).
METAL = "metal (no diffuse light in Cycles' bake)"


def _metal_vertices(sc):
    """{object: [vertex index]}: the vertices with a corner whose Principled BSDF's
    Metallic (a constant, or an image channel through Separate Color) is at least 0.5
    (the texel nearest the corner's UV)."""
    out = {}
    for ob in sc.objects:
        if ob.type != "MESH" or not ob.data.uv_layers:
            continue
        me = ob.data
        mi = np.empty(len(me.polygons), np.int64)
        me.polygons.foreach_get("material_index", mi)
        start = np.empty(len(me.polygons), np.int64)
        me.polygons.foreach_get("loop_start", start)
        total = np.empty(len(me.polygons), np.int64)
        me.polygons.foreach_get("loop_total", total)
        loop_mat = np.repeat(mi, total)
        uv = np.empty(len(me.loops) * 2, np.float32)
        me.uv_layers.active.data.foreach_get("uv", uv)
        uv = uv.reshape(-1, 2)
        vi = np.empty(len(me.loops), np.int64)
        me.loops.foreach_get("vertex_index", vi)
        metal = np.zeros(len(me.loops), bool)
        for k, slot in enumerate(ob.material_slots):
            m = slot.material
            p = m.node_tree.nodes.get("Principled BSDF") if m and m.node_tree else None
            if p is None:
                continue
            sock = p.inputs["Metallic"]
            sel = loop_mat == k
            if not sock.is_linked:
                metal[sel] = sock.default_value >= 0.5
                continue
            node = sock.links[0].from_node
            chan = {"Red": 0, "Green": 1, "Blue": 2}.get(sock.links[0].from_socket.name)
            if node.bl_idname != "ShaderNodeSeparateColor" or chan is None or not node.inputs[0].is_linked:
                continue
            tex = node.inputs[0].links[0].from_node
            if tex.bl_idname != "ShaderNodeTexImage" or tex.image is None:
                continue
            img = tex.image
            w, h = img.size
            px = np.array(img.pixels[:], np.float32).reshape(h, w, -1)
            x = np.floor(uv[sel, 0] % 1.0 * w).astype(np.int64) % w
            y = np.floor(uv[sel, 1] % 1.0 * h).astype(np.int64) % h
            metal[sel] = px[y, x, chan] >= 0.5
        if metal.any():
            out[ob.name] = sorted(set(int(v) for v in vi[metal]))
    return out


#: Vertices of alpha cut-outs (leaves, chains) with a corner on a transparent texel:
#: Cycles' bake there is alpha x the light (0 where the leaf card is transparent), the
#: add-on's the light on the leaf (the visible part of the card is lit between them).
TRANSPARENT_CORNERS = "alpha cut-out, transparent at a corner"


def _transparent_corner_vertices(sc):
    """{object: [vertex index]}: the vertices with a face corner whose alpha is below 0.5
    where Cycles' vertex bake evaluates that corner: in the first triangle that holds it
    (the export's ``corner_weight``), nudged toward that triangle's centroid by 1e-4 of the
    corner's largest coordinate (``reconstruct._cycles_corners``).  Cycles bakes alpha x
    light there; a mask's step that falls between the vertex and that point (Sponza's
    ornaments: texels of alpha 0.36-0.71 around a vertex) makes it 0 where the vertex's
    own texel is opaque (read at the vertex, the class missed those)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if root not in sys.path:
        sys.path.insert(0, root)
    from radiosity_addon.blender.export import export_scene
    from radiosity_addon.core.reconstruct import _cycles_corner_weights

    scene, emap = export_scene(bpy.context.evaluated_depsgraph_get(), view_layer=bpy.context.view_layer)
    out = {}
    if scene.alpha is None:
        return out
    tested = np.flatnonzero(scene.alpha.tested)
    if not len(tested):
        return out
    w = _cycles_corner_weights(scene, tested).reshape(-1, 3)       # (3 n, 3) per corner
    u, v = w[:, 1], w[:, 2]                                          # vertices 1 and 2's weights
    t3 = np.repeat(tested, 3)
    a = scene.alpha.lookup(t3, u, v)
    first = (np.ones(len(t3), bool) if scene.corner_weight is None
             else np.asarray(scene.corner_weight)[tested].ravel() > 0)
    loops = emap.tri_loops[tested].ravel()
    obj = emap.tri_object[t3]
    for k in np.unique(obj):
        ob = bpy.data.objects[emap.objects[k].name]
        vi = np.empty(len(ob.data.loops), np.int64)
        ob.data.loops.foreach_get("vertex_index", vi)
        m = (obj == k) & (a < 0.5) & first
        if m.any():
            out[ob.name] = sorted(set(int(v) for v in vi[loops[m]]))
    return out


def build(name, out=DEFAULT_OUT):
    """Build scene ``name`` into ``out``; return the .blend path."""
    path = os.path.join(out, name + ".blend")
    # Variants: ``_welded`` (each block one mesh), ``_drop<mm>`` (the light that far below
    # the ceiling instead of 0.5 mm; the coarse box's 2.8 mm), e.g. cornell_blocks_n8_drop50;
    # ``_flat`` / ``_smooth``: flat- or smooth-shaded faces (the coarse box is flat, as an
    # OBJ without smoothing groups imports; the others smooth).
    drop = [int(k[4:]) for k in name.split("_") if k.startswith("drop") and k[4:].isdigit()]
    if name.startswith("cornell_blocks_n"):
        rest = name[len("cornell_blocks_n"):]
        n, _, kind = rest.partition("_")
        make_cornell(path, int(n), welded="welded" in kind.split("_"),
                     light_drop_mm=drop[0] if drop else 0.5, flat="flat" in kind.split("_"))
    elif name.startswith("cornell_coarse"):
        make_cornell(path, 1, welded=True, light_drop_mm=drop[0] if drop else 2.8,
                     flat="smooth" not in name.split("_"))
    elif name == "interior":
        make_interior(path)
    elif name == "statue":
        make_statue(path)
    elif name in ("sponza", "sponza_normalmaps"):
        make_sponza(path, normal_maps=name.endswith("normalmaps"))
    elif name in ATRIUM_DETAIL:
        make_atrium(path, ATRIUM_DETAIL[name])
    else:
        raise ValueError(f"unknown scene {name!r}")
    return path


def ensure(name, out=DEFAULT_OUT):
    """The .blend of ``name``, built when missing or from an older builder version."""
    path = os.path.join(out, name + ".blend")
    try:
        with open(labels_path(path)) as fh:
            ok = json.load(fh).get("version") == VERSION and os.path.exists(path)
    except (OSError, ValueError):
        ok = False
    return path if ok else build(name, out)


def load_labels(path):
    with open(labels_path(path)) as fh:
        return json.load(fh)


ALL = ["cornell_blocks_n16", "cornell_blocks_n16_welded", "interior", "statue", "cornell_coarse",
       "atrium_250k", "atrium_1m"]


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help=f"scenes (default: {' '.join(ALL)})")
    p.add_argument("--out", default=DEFAULT_OUT)
    a = p.parse_args(argv)
    for name in a.names or ALL:
        build(name, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
