"""Export glTF: the baked scene for game engines and web viewers, with Blender's own
glTF exporter.

The baked attribute becomes ``COLOR_0`` (linear floats, so that values above 1 survive;
or, with ``colors="UNORM16"`` / ``"UNORM8"``, normalized integers under an exposure
that fits them, and a warning naming what was clipped), and every material becomes an
unlit one (``KHR_materials_unlit``) that shows the bake as baked light:

* *Full* bakes: white, times ``COLOR_0``;
* *Light Only* bakes: the material's base color (factor and image texture) times
  ``COLOR_0``.

The materials are temporary copies given to the baked objects for the exporter's run
only: the .blend is left as it was (materials, slots, selection, active and render
color attributes).  :func:`read_glb` / :func:`write_glb` read and write the binary
container with NumPy (no new dependency).
"""

from __future__ import annotations

import json
import math
import os
import struct

import bpy
import numpy as np

from . import materials as _materials
from . import viewport as _viewport
from . import writeback as _writeback

#: COLOR_0 encodings: glTF component type, normalized, numpy dtype.
COLOR_FORMATS = {"FLOAT": (5126, False, np.float32), "UNORM16": (5123, True, np.uint16),
                 "UNORM8": (5121, True, np.uint8)}
_TAG = "Radiosity glTF"
_COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16,
                     5125: np.uint32, 5126: np.float32}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class GltfError(Exception):
    """An export that can not run; the message says why, in one line."""


# ---------------------------------------------------------------- the .glb container
def read_glb(path):
    """(json dict, binary chunk bytes) of a .glb file."""
    with open(path, "rb") as fh:
        data = fh.read()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2:
        raise GltfError(f"{path} is not a glTF 2.0 binary file")
    off, js, binary = 12, None, b""
    while off < length:
        n, kind = struct.unpack_from("<I4s", data, off)
        chunk = data[off + 8:off + 8 + n]
        if kind == b"JSON":
            js = json.loads(chunk.decode("utf-8"))
        elif kind == b"BIN\x00":
            binary = chunk
        off += 8 + n
    return js, binary


def write_glb(path, js, binary):
    body = json.dumps(js, separators=(",", ":")).encode("utf-8")
    body += b" " * (-len(body) % 4)
    binary = bytes(binary) + b"\x00" * (-len(binary) % 4)
    total = 12 + 8 + len(body) + (8 + len(binary) if binary else 0)
    with open(path, "wb") as fh:
        fh.write(struct.pack("<4sII", b"glTF", 2, total))
        fh.write(struct.pack("<I4s", len(body), b"JSON"))
        fh.write(body)
        if binary:
            fh.write(struct.pack("<I4s", len(binary), b"BIN\x00"))
            fh.write(binary)


def accessor_array(js, binary, index):
    """(count, components) array of accessor ``index`` (normalized integers -> 0..1)."""
    acc = js["accessors"][index]
    dtype = np.dtype(_COMPONENT_DTYPES[acc["componentType"]])
    k = _TYPE_SIZES[acc["type"]]
    n = acc["count"]
    if "bufferView" not in acc:
        return np.zeros((n, k), dtype)
    bv = js["bufferViews"][acc["bufferView"]]
    start = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = bv.get("byteStride", k * dtype.itemsize)
    raw = np.frombuffer(binary, np.uint8, count=stride * (n - 1) + k * dtype.itemsize if n else 0,
                        offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, (n, k * dtype.itemsize), (stride, 1)) if n else \
        np.zeros((0, k * dtype.itemsize), np.uint8)
    out = np.ascontiguousarray(rows).view(dtype).reshape(n, k)
    if acc.get("normalized"):
        out = out.astype(np.float64) / np.iinfo(dtype).max
    return out


def color_accessors(js):
    """{accessor index: [node names using it]} of every primitive's COLOR_0."""
    users = {}
    mesh_nodes = {}
    for node in js.get("nodes", []):
        if "mesh" in node:
            mesh_nodes.setdefault(node["mesh"], []).append(node.get("name", ""))
    for mi, mesh in enumerate(js.get("meshes", [])):
        for prim in mesh.get("primitives", []):
            a = prim.get("attributes", {}).get("COLOR_0")
            if a is not None:
                users.setdefault(a, [])
                users[a] += [n for n in mesh_nodes.get(mi, [mesh.get("name", "")]) if n not in users[a]]
    return users


def requantize_colors(js, binary, fmt):
    """Rewrite every COLOR_0 as normalized integers of ``fmt`` ("UNORM16" / "UNORM8"):
    an exposure in whole stops that fits 99 % of the vertices (by their brightest
    channel), the rest (lamps, hot spots) clipped.
    Returns (json, binary, exposure in stops, {node name: fraction of its vertices clipped})."""
    ctype, _norm, dtype = COLOR_FORMATS[fmt]
    users = color_accessors(js)
    arrays = {a: accessor_array(js, binary, a).astype(np.float64) for a in users}
    if not arrays:
        return js, binary, 0.0, {}
    allv = np.concatenate([v[:, :3].max(axis=1) for v in arrays.values()])
    top = float(np.percentile(allv, 99.0)) if len(allv) else 0.0
    stops = -float(math.ceil(math.log2(top))) if top > 1.0 else 0.0
    scale = 2.0 ** stops
    out = bytearray(binary)
    clipped = {}
    for a, vals in arrays.items():
        v = vals * scale
        v[:, 3:] = vals[:, 3:]                       # alpha is not exposed
        over = (v[:, :3] > 1.0).any(axis=1)
        for name in users[a]:
            if over.any():
                clipped[name] = max(clipped.get(name, 0.0), float(over.mean()))
        q = np.round(np.clip(v, 0.0, 1.0) * np.iinfo(dtype).max).astype(dtype)
        k = q.shape[1]
        row = k * q.dtype.itemsize
        stride = row + (-row % 4)                    # glTF: vertex attribute rows 4-byte aligned
        buf = np.zeros((len(q), stride), np.uint8)
        buf[:, :row] = q.view(np.uint8).reshape(len(q), row)
        out += b"\x00" * (-len(out) % 4)
        view = {"buffer": 0, "byteOffset": len(out), "byteLength": int(buf.size),
                "target": 34962}
        if stride != row:
            view["byteStride"] = stride
        out += buf.tobytes()
        js["bufferViews"].append(view)
        acc = js["accessors"][a]
        acc.update(bufferView=len(js["bufferViews"]) - 1, byteOffset=0, componentType=ctype,
                   normalized=True)
        acc.pop("min", None)
        acc.pop("max", None)
    js["buffers"][0]["byteLength"] = len(out) + (-len(out) % 4)
    return js, bytes(out), stops, clipped


# ---------------------------------------------------------------- temporary materials
def _base_color(material):
    """(constant RGB factor, Image Texture node or None) of a material's base color, when
    it is a constant or one image texture times a constant; None when not."""
    if material is None or material.node_tree is None:
        return (np.ones(3), None) if material is None else (np.asarray(material.diffuse_color[:3]), None)
    tree = material.node_tree
    out = tree.get_output_node("CYCLES") or tree.get_output_node("ALL")
    if out is not None and out.name.startswith(_materials.PREVIEW_TAG):
        out = tree.nodes.get(material.get(_materials.PREVIEW_KEY, "") or "")
    sock = _viewport.base_color_socket(tree, out)
    if sock is None:
        # No Principled / Diffuse BSDF at the output (an emitter): white.
        return None if _has_bsdf(tree) else (np.ones(3), None)
    try:
        terms = _materials._color(sock)
    except _materials._NotUnderstood:
        return None
    if len(terms) != 1 or len(terms[0][1]) > 1 or any(s[0] != "IMAGE" for s in terms[0][1]):
        return None
    coef, sources = terms[0]
    if not sources:
        return np.asarray(coef, np.float64), None
    # The Image Texture node itself (the source holds its image, UV map and settings).
    image = sources[0][1]
    node = next((n for n in _image_nodes(tree) if n.image == image), None)
    return np.asarray(coef, np.float64), node


def _alpha_image(material):
    """(image, uv map, interpolation, extension) of a material's alpha cut-out when it is
    an Image Texture's Alpha (through clamps); "other" for another alpha; None: opaque."""
    if material is None:
        return None
    info = _materials.interpret(material)
    e = info.alpha
    while e is not None and e[0] == "MATH" and e[1] in ("MINIMUM", "MAXIMUM") and e[3][0] == "CONST":
        e = e[2]
    if e is None:
        return None
    if e[0] == "ALPHA" and e[1][0] == "IMAGE":
        return e[1][1:]
    return "other"


def _has_bsdf(tree):
    return any(n.bl_idname.startswith("ShaderNodeBsdf") for n in tree.nodes)


def _image_nodes(tree):
    return [n for n in tree.nodes if n.bl_idname == "ShaderNodeTexImage"]


def _unlit_material(name, attribute, base=None, alpha=None):
    """A temporary unlit material: Background <- [factor x] [texture x] Color Attribute
    (the glTF exporter writes it as KHR_materials_unlit with COLOR_0); with ``alpha``
    (image, uv map, interpolation, extension), an Emission mixed with a Transparent BSDF
    by that image's alpha instead (the exporter's alpha pattern: alphaMode BLEND)."""
    mat = bpy.data.materials.new(name)
    mat[_TAG] = True
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bg = nt.nodes.new("ShaderNodeBackground")
    attr = nt.nodes.new("ShaderNodeVertexColor")
    attr.layer_name = attribute
    color = attr.outputs["Color"]
    if base is not None:
        color = _times_base_color(nt, color, *base)
    if alpha is None:
        nt.links.new(color, bg.inputs["Color"])
        nt.links.new(bg.outputs["Background"], out.inputs["Surface"])
    else:
        nt.nodes.remove(bg)
        _cut_out_by_alpha(nt, color, out, *alpha)
    out.is_active_output = True
    return mat


def _times_base_color(nt, color, coef, tex_node):
    """``color`` x the image of ``tex_node`` (a copy, with its UV map) x ``coef``."""
    if tex_node is not None:
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = tex_node.image
        tex.interpolation = tex_node.interpolation
        tex.extension = tex_node.extension
        src = _materials._linked_from(tex_node.inputs["Vector"])
        if src is not None and src[0].bl_idname == "ShaderNodeUVMap":
            uv = nt.nodes.new("ShaderNodeUVMap")
            uv.uv_map = src[0].uv_map
            nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
        color = _multiply(nt, tex.outputs["Color"], color)
    if not np.allclose(coef, 1.0):
        rgb = nt.nodes.new("ShaderNodeRGB")
        rgb.outputs[0].default_value = (*np.clip(coef, 0.0, None)[:3], 1.0)
        color = _multiply(nt, color, rgb.outputs[0])
    return color


def _cut_out_by_alpha(nt, color, out, image, uvname, interp, ext):
    """Output <- Mix(alpha, Transparent, Mix(Is Camera Ray, Transparent, Emission(color))):
    the exporter's alpha and "light path" unlit patterns, which it reads together."""
    tex = next((n for n in _image_nodes(nt) if n.image == image), None)
    if tex is None:
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image, tex.interpolation, tex.extension = image, interp, ext
        if uvname:
            uv = nt.nodes.new("ShaderNodeUVMap")
            uv.uv_map = uvname
            nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    emit = nt.nodes.new("ShaderNodeEmission")
    nt.links.new(color, emit.inputs["Color"])
    path = nt.nodes.new("ShaderNodeLightPath")
    camera = nt.nodes.new("ShaderNodeMixShader")
    nt.links.new(path.outputs["Is Camera Ray"], camera.inputs[0])
    nt.links.new(nt.nodes.new("ShaderNodeBsdfTransparent").outputs[0], camera.inputs[1])
    nt.links.new(emit.outputs[0], camera.inputs[2])
    mix = nt.nodes.new("ShaderNodeMixShader")
    nt.links.new(tex.outputs["Alpha"], mix.inputs[0])
    nt.links.new(nt.nodes.new("ShaderNodeBsdfTransparent").outputs[0], mix.inputs[1])
    nt.links.new(camera.outputs[0], mix.inputs[2])
    nt.links.new(mix.outputs[0], out.inputs["Surface"])


def _multiply(nt, a, b):
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    next(s for s in mix.inputs if s.identifier == "Factor_Float").default_value = 1.0
    nt.links.new(a, next(s for s in mix.inputs if s.identifier == "A_Color"))
    nt.links.new(b, next(s for s in mix.inputs if s.identifier == "B_Color"))
    return next(s for s in mix.outputs if s.identifier == "Result_Color")


# ---------------------------------------------------------------- export
def baked_objects(view_layer, attribute_name, selected_only=False):
    """Visible local mesh objects of the view layer that hold the baked attribute."""
    out = []
    for ob in view_layer.objects:
        if ob is None or ob.type != "MESH" or ob.data is None:
            continue
        if not ob.visible_get(view_layer=view_layer):
            continue
        if selected_only and not ob.select_get(view_layer=view_layer):
            continue
        if ob.data.color_attributes.get(attribute_name) is not None:
            out.append(ob)
    return out


def _exporter_options(filepath):
    """Options for Blender's glTF exporter, only those this Blender's exporter has."""
    fmt = "GLB" if filepath.lower().endswith(".glb") else "GLTF_SEPARATE"
    want = dict(filepath=filepath, export_format=fmt, use_selection=True, export_materials="EXPORT",
                export_vertex_color="MATERIAL", export_all_vertex_colors=False,
                export_active_vertex_color_when_no_material=True, export_colors=True,
                export_lights=False, export_cameras=True, export_apply=False, export_attributes=False,
                export_extras=False)
    try:
        props = bpy.ops.export_scene.gltf.get_rna_type().properties.keys()
    except (KeyError, AttributeError, RuntimeError):
        raise GltfError("Blender's glTF exporter is not available: enable the 'glTF 2.0 format' "
                        "add-on (Preferences > Add-ons)") from None
    return {k: v for k, v in want.items() if k in props}


def export_gltf(filepath, scene=None, view_layer=None, *, attribute_name="Radiosity", content="FULL",
                colors="FLOAT", selected_only=False):
    """Write the baked objects to ``filepath`` (.glb, or .gltf with separate files).

    Returns a dict: objects, materials, color format, exposure (stops, normalized
    formats), warnings.  Raises GltfError (nothing changed) when there is nothing to
    export or the exporter fails."""
    if colors not in COLOR_FORMATS:
        raise GltfError(f"unknown glTF color format {colors!r} (one of {', '.join(COLOR_FORMATS)})")
    if content not in ("FULL", "LIGHT"):
        raise GltfError(f"unknown bake content {content!r}")
    if colors != "FLOAT" and not filepath.lower().endswith(".glb"):
        raise GltfError("8/16-bit colors need a .glb file")
    scene = scene or bpy.context.scene
    view_layer = view_layer or (bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0])
    folder = os.path.dirname(os.path.abspath(filepath))
    if not os.path.isdir(folder):
        raise GltfError(f"the folder {folder} does not exist")
    targets = baked_objects(view_layer, attribute_name, selected_only)
    if not targets:
        raise GltfError(f"no visible mesh has the baked attribute '{attribute_name}': bake first")
    mats = _TempMaterials(attribute_name, content)
    state = _ExportState(view_layer, targets)
    opts = _exporter_options(filepath)
    state.save_slots()               # every slot as it is now, before any is changed
    try:
        state.apply(mats, scene)
        try:
            with bpy.context.temp_override(scene=scene, view_layer=view_layer):
                bpy.ops.export_scene.gltf(**opts)
        except RuntimeError as exc:
            raise GltfError(f"Blender's glTF exporter failed: {str(exc).strip().splitlines()[-1]}") from None
    finally:
        state.restore(mats)
    warnings = mats.warnings()
    result = {"path": os.path.abspath(filepath), "objects": [ob.name for ob in targets],
              "materials": len(mats.temp), "colors": colors, "exposure": 0.0, "warnings": warnings}
    if filepath.lower().endswith(".glb"):
        result["exposure"] = _check_glb(filepath, colors, warnings)
    return result


class _TempMaterials:
    """One temporary unlit material per original material (or None), made on first use;
    remembers what could not be carried over (for the warnings)."""

    def __init__(self, attribute_name, content):
        self.attribute_name, self.content = attribute_name, content
        self.temp = {}              # original material pointer (or None) -> temp material
        self.simplified = []
        self.no_alpha = []

    def get(self, mat):
        key = None if mat is None else mat.as_pointer()
        if key not in self.temp:
            base = None
            if self.content == "LIGHT":
                base = _base_color(mat)
                if base is None:
                    base = (np.ones(3), None)
                    self.simplified.append(mat.name)
            alpha = _alpha_image(mat)
            if alpha is not None and (self.content != "LIGHT" or alpha == "other"):
                self.no_alpha.append(mat.name)
                alpha = None
            name = f"{mat.name if mat is not None else 'Baked'} ({_TAG})"
            self.temp[key] = _unlit_material(name, self.attribute_name, base, alpha)
        return self.temp[key]

    def remove_all(self):
        for mat in self.temp.values():
            bpy.data.materials.remove(mat)

    def warnings(self):
        out = []
        if self.simplified:
            out.append("glTF: base color not a constant or one image texture, exported as white "
                       "(the baked light alone): " + ", ".join(sorted(set(self.simplified))))
        if self.no_alpha:
            out.append("glTF: alpha cut-outs are exported with Light Only bakes (as the base "
                       "color texture's alpha) only; opaque here: " + ", ".join(sorted(set(self.no_alpha))))
        return out


class _ExportState:
    """What the export changes on the baked objects -- material slots, a temporary slot
    on meshes without one, the active and render color attributes, the selection -- and
    puts back (:meth:`restore`)."""

    def __init__(self, view_layer, targets):
        self.view_layer, self.targets = view_layer, targets
        self.slots_saved = []       # (object, slot index, material, link)
        self.appended = []          # meshes that got a temporary slot
        self.attrs_saved = []
        self.meshes = []
        self.sel_saved = [(ob, ob.select_get(view_layer=view_layer))
                          for ob in view_layer.objects if ob is not None]
        self.active_saved = view_layer.objects.active

    def save_slots(self):
        for ob in self.targets:
            for i, slot in enumerate(ob.material_slots):
                self.slots_saved.append((ob, i, slot.material, slot.link))

    def apply(self, mats, scene):
        """The baked attribute active and rendered, unlit materials in every slot, only
        the targets (and the camera) selected."""
        attribute_name, targets, view_layer = mats.attribute_name, self.targets, self.view_layer
        for ob in targets:
            me = ob.data
            if me not in self.meshes:
                self.meshes.append(me)
                ca = me.color_attributes
                self.attrs_saved.append((me, ca.active_color_name, _writeback._render_name(me)))
                _writeback.set_active_and_render(me, attribute_name)
            if len(ob.material_slots) == 0 and me not in self.appended:
                me.materials.append(mats.get(None))
                self.appended.append(me)
        for ob, i, mat, _link in self.slots_saved:
            ob.material_slots[i].material = mats.get(mat)
        for ob, _ in self.sel_saved:
            ob.select_set(False)
        for ob in targets:
            ob.select_set(True)
        cam = scene.camera
        if cam is not None and cam.name in view_layer.objects:
            cam.select_set(True)                     # engines and viewers like a camera
        view_layer.objects.active = targets[0]

    def restore(self, mats):
        for ob, i, mat, _link in reversed(self.slots_saved):
            ob.material_slots[i].material = mat
        for me in self.appended:
            me.materials.pop(index=len(me.materials) - 1)
        for me, active, render in self.attrs_saved:
            ca = me.color_attributes
            if active and ca.get(active) is not None:
                ca.active_color_name = active
            if render is not None and ca.find(render) >= 0:
                ca.render_color_index = ca.find(render)
        mats.remove_all()
        for ob, sel in self.sel_saved:
            ob.select_set(sel)
        self.view_layer.objects.active = self.active_saved


def _check_glb(filepath, colors, warnings):
    """Check the written .glb's COLOR_0 (and requantize it for 8/16-bit colors): the
    exposure in stops it was written at."""
    js, binary = read_glb(filepath)
    users = color_accessors(js)
    missing = sorted({n.get("name", "") for n in js.get("nodes", []) if "mesh" in n} -
                     {n for names in users.values() for n in names})
    if missing:
        warnings.append("glTF: no COLOR_0 written for " + ", ".join(missing))
    not_float = [a for a in users if js["accessors"][a]["componentType"] != 5126]
    if colors == "FLOAT" and not_float:
        warnings.append("glTF: this Blender's exporter wrote COLOR_0 as normalized integers: "
                        "values above 1 are clipped (lower the Exposure before exporting)")
    if colors == "FLOAT":
        return 0.0
    js, binary, stops, clipped = requantize_colors(js, binary, colors)
    write_glb(filepath, js, binary)
    if stops:
        warnings.append(f"glTF: {colors[5:]}-bit colors written at exposure {stops:+g} stops "
                        f"(multiply by {2 ** -stops:g} in the engine for the baked values)")
    if clipped:
        warnings.append(f"glTF: {colors[5:]}-bit colors clipped at 1 on: " + ", ".join(
            f"{n} ({100 * f:.1f} % of its vertices)" for n, f in sorted(clipped.items())))
    return stops
