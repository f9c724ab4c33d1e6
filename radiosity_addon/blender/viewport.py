"""Showing the baked attribute without Cycles.

* :func:`show_in_viewport`: Solid shading, color type Attribute (``'VERTEX'``), flat
  lighting, in every 3D view.
* :func:`add_preview` / :func:`remove_preview`: a reversible node setup
  (Color Attribute -> Emission -> a new active Material Output) so Material Preview and
  EEVEE show the bake too.  The previous active output's name is kept in the material's
  custom property ``radiosity_preview_output``; removing the preview deletes exactly the
  nodes it added (their names start with ``Radiosity Preview``) and re-activates it.
  For a *Light Only* bake the Emission color is the material's own base color (its
  texture included) times the attribute: textures lit by the bake; a glowing material
  keeps its own emission beside it (the bake holds only the light it receives).
"""

from __future__ import annotations

import bpy

from . import materials as _materials
from .materials import PREVIEW_KEY as _KEY
from .materials import PREVIEW_TAG

PREVIEW_MATERIAL = "Radiosity Preview"


def view3d_spaces(screens=None):
    screens = bpy.data.screens if screens is None else screens
    for screen in screens:
        for area in screen.areas:
            if area.type == "VIEW_3D":
                for space in area.spaces:
                    if space.type == "VIEW_3D":
                        yield area, space


def show_in_viewport(screens=None):
    """Switch 3D views to Solid / Attribute / Flat; returns how many were switched."""
    n = 0
    for area, space in view3d_spaces(screens):
        sh = space.shading
        sh.type = "SOLID"
        sh.color_type = "VERTEX"
        sh.light = "FLAT"
        area.tag_redraw()
        n += 1
    return n


def tag_redraw():
    wm = bpy.context.window_manager
    if wm is None:
        return
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def _has_preview(mat):
    return mat.node_tree is not None and any(n.name.startswith(PREVIEW_TAG) for n in mat.node_tree.nodes)


def base_color_socket(tree, output):
    """The base color input (Principled Base Color, Diffuse Color) of the BSDF feeding
    ``output``'s Surface (through a mix with a Transparent BSDF), or None."""
    if output is None:
        return None
    try:
        src = _materials._linked_from(output.inputs["Surface"])
    except (_materials._NotUnderstood, KeyError):
        return None
    if src is None:
        return None
    node = src[0]
    for _ in range(16):             # through Mix Shaders with a Transparent BSDF (cut-outs)
        if node.bl_idname != "ShaderNodeMixShader":
            break
        try:
            other = _materials._transparent_mix(node)
            nxt = None if other is None else _materials._linked_from(node.inputs[other])
        except _materials._NotUnderstood:
            return None
        if nxt is None:
            return None
        node = nxt[0]
    if node.bl_idname == "ShaderNodeBsdfPrincipled":
        return node.inputs.get("Base Color")
    if node.bl_idname == "ShaderNodeBsdfDiffuse":
        return node.inputs.get("Color")
    return None


def emission_sockets(tree, output):
    """(color socket, strength socket) of the glow of the shader feeding ``output``: a
    Principled BSDF's Emission Color and Strength (when the strength is above 0), or an
    Emission shader's (through a mix with a Transparent BSDF); None when it does not glow."""
    if output is None:
        return None
    try:
        src = _materials._linked_from(output.inputs["Surface"])
        for _ in range(16):
            if src is None or src[0].bl_idname != "ShaderNodeMixShader":
                break
            other = _materials._transparent_mix(src[0])
            src = None if other is None else _materials._linked_from(src[0].inputs[other])
    except (_materials._NotUnderstood, KeyError):
        return None
    if src is None:
        return None
    node = src[0]
    if node.bl_idname == "ShaderNodeBsdfPrincipled":
        color = node.inputs.get("Emission Color") or node.inputs.get("Emission")
        strength = node.inputs.get("Emission Strength")
    elif node.bl_idname == "ShaderNodeEmission":
        color, strength = node.inputs.get("Color"), node.inputs.get("Strength")
    else:
        return None
    if color is None or strength is None or (not strength.is_linked and strength.default_value <= 0):
        return None
    return color, strength


def _copy_input(tree, src, dst):
    """``dst`` takes what feeds ``src`` (its link, or its value)."""
    if src.is_linked:
        tree.links.new(src.links[0].from_socket, dst)
    else:
        dst.default_value = src.default_value


def _socket(sockets, identifier):
    return next(s for s in sockets if s.identifier == identifier)


def add_preview(material, attribute_name, light_only=False):
    """Add the preview node setup to a material; False if it already has one.

    ``light_only``: the attribute holds the light only; the Emission color is the
    material's base color (what feeds it, a texture included) times the attribute."""
    tree = material.node_tree
    if tree is None:
        if bpy.app.version < (5, 0, 0):
            material.use_nodes = True
        tree = material.node_tree
    if _has_preview(material):
        return False
    prev = tree.get_output_node("ALL")
    material[_KEY] = prev.name if prev is not None else ""
    attr = tree.nodes.new("ShaderNodeVertexColor")
    attr.name = attr.label = PREVIEW_TAG + " Attribute"
    attr.layer_name = attribute_name
    emit = tree.nodes.new("ShaderNodeEmission")
    emit.name = emit.label = PREVIEW_TAG + " Emission"
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    out.name = out.label = PREVIEW_TAG + " Output"
    x, y = (prev.location.x, prev.location.y - 300) if prev is not None else (300, 0)
    attr.location, emit.location, out.location = (x - 400, y), (x - 200, y), (x, y)
    if light_only:
        _light_times_base(tree, attr, emit, base_color_socket(tree, prev), x, y)
    else:
        tree.links.new(attr.outputs["Color"], emit.inputs["Color"])
    shader = emit.outputs["Emission"]
    glow = emission_sockets(tree, prev) if light_only else None
    if glow is not None:
        shader = _plus_own_glow(tree, shader, glow, x, y)
    tree.links.new(shader, out.inputs["Surface"])
    for node in tree.nodes:
        if node.bl_idname == "ShaderNodeOutputMaterial":
            node.is_active_output = node is out
    out.is_active_output = True
    return True


def _light_times_base(tree, attr, emit, base, x, y):
    """Emission color <- Multiply(the base color ``base`` (its link or value; white if
    None), the attribute)."""
    mix = tree.nodes.new("ShaderNodeMix")
    mix.name = mix.label = PREVIEW_TAG + " Multiply"
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    mix.location = (x - 300, y - 150)
    _socket(mix.inputs, "Factor_Float").default_value = 1.0
    a, b = _socket(mix.inputs, "A_Color"), _socket(mix.inputs, "B_Color")
    if base is not None and base.is_linked:
        link = base.links[0]
        tree.links.new(link.from_socket, a)
    elif base is not None:
        a.default_value = tuple(base.default_value)
    else:
        a.default_value = (1.0, 1.0, 1.0, 1.0)
    tree.links.new(attr.outputs["Color"], b)
    tree.links.new(_socket(mix.outputs, "Result_Color"), emit.inputs["Color"])


def _plus_own_glow(tree, shader, glow, x, y):
    """``shader`` + an Emission fed as the material's own (``glow``: its color and
    strength sockets): a Light Only bake holds no glow.  The sum's output."""
    own = tree.nodes.new("ShaderNodeEmission")
    own.name = own.label = PREVIEW_TAG + " Glow"
    own.location = (x - 200, y - 150)
    _copy_input(tree, glow[0], own.inputs["Color"])
    _copy_input(tree, glow[1], own.inputs["Strength"])
    add = tree.nodes.new("ShaderNodeAddShader")
    add.name = add.label = PREVIEW_TAG + " Add"
    add.location = (x - 100, y)
    tree.links.new(shader, add.inputs[0])
    tree.links.new(own.outputs["Emission"], add.inputs[1])
    return add.outputs[0]


def remove_preview(material):
    """Remove the preview node setup; False if the material has none."""
    tree = material.node_tree
    if tree is None or not _has_preview(material):
        return False
    for node in [n for n in tree.nodes if n.name.startswith(PREVIEW_TAG)]:
        tree.nodes.remove(node)
    prev = tree.nodes.get(material.get(_KEY, "")) if material.get(_KEY) else None
    if prev is not None:
        prev.is_active_output = True
    if _KEY in material:
        del material[_KEY]
    return True


def preview_material(attribute_name, light_only=False):
    """The shared material given to objects without materials while the preview is on."""
    mat = bpy.data.materials.get(PREVIEW_MATERIAL)
    if mat is None:
        mat = bpy.data.materials.new(PREVIEW_MATERIAL)
        mat["radiosity_preview_only"] = True
    if not _has_preview(mat):
        add_preview(mat, attribute_name, light_only)
    return mat


def add_preview_to_objects(objects, attribute_name, light_only=False):
    """Add the preview to the materials of ``objects``; objects without a material get
    the shared preview material (removed again by :func:`remove_preview_from_objects`)."""
    n = 0
    for ob in objects:
        if ob.type != "MESH" or ob.data is None or ob.data.library is not None:
            continue
        mats = [m for m in ob.data.materials if m is not None]
        slots_empty = len(ob.material_slots) == 0 or all(s.material is None for s in ob.material_slots)
        if slots_empty:
            if len(ob.data.materials) == 0:
                ob.data.materials.append(preview_material(attribute_name, light_only))
                ob.data["radiosity_preview_slot"] = True
                n += 1
            continue
        for m in mats:
            if m.library is None and add_preview(m, attribute_name, light_only):
                n += 1
    return n


def remove_preview_from_objects(objects):
    n = 0
    for ob in objects:
        if ob.type != "MESH" or ob.data is None or ob.data.library is not None:
            continue
        me = ob.data
        if me.get("radiosity_preview_slot"):
            idx = next((i for i, m in enumerate(me.materials)
                        if m is not None and m.name == PREVIEW_MATERIAL), None)
            if idx is not None:
                me.materials.pop(index=idx)
            del me["radiosity_preview_slot"]
            n += 1
        for m in me.materials:
            if m is not None and m.get("radiosity_preview_only") is None and remove_preview(m):
                n += 1
    mat = bpy.data.materials.get(PREVIEW_MATERIAL)
    if mat is not None and mat.users == 0:
        bpy.data.materials.remove(mat)
    return n
