"""Blender lights and World -> core light sources, in Cycles' units.

Conventions measured with Cycles' own bake (tests/test_accuracy.py pins each one; the same
numbers on Blender 4.2, 5.0 and 5.3):

- power (point/spot/area, W) or strength (sun, W/m^2) x color x 2^exposure (5.0+)
  x the blackbody color when ``use_temperature`` (5.0+) x a light node tree's constant
  Emission color x strength;
- ``normalize`` off (5.0+) multiplies: point/spot by 4 pi r^2 (4 when r = 0), area by its
  world-space area, sun by pi sin^2(angle/2) (1 when the angle is 0);
- the object's scale sizes area lights, not a point light's radius; a non-uniform x/y
  scale makes a spot cone elliptical (not modelled: warned);
- ``Light.diffuse_factor`` does not change Cycles' bake; an object whose diffuse ray
  visibility is off contributes nothing; area-light portals emit nothing;
- the World: the Background (or Emission) node linked to the active World Output, color
  x strength; without a node tree (4.x with ``use_nodes`` off) ``world.color``.  5.0+
  always uses the node tree.
"""

from __future__ import annotations

import math

import bpy
import numpy as np

from .. import core
from . import materials as _materials

LIGHT_TYPES = ("POINT", "SPOT", "SUN", "AREA")


def _uses_nodes(idblock):
    """Whether Cycles shades ``idblock`` (a World or Light) with its node tree."""
    if idblock.node_tree is None:
        return False
    if bpy.app.version >= (5, 0, 0):      # use_nodes is deprecated and ignored from 5.0 on
        return True
    return bool(idblock.use_nodes)


def _feeding_node(socket):
    """The node feeding ``socket`` (through reroutes), or None when unlinked."""
    src = _materials._linked_from(socket, strict=False)
    return None if src is None else src[0]


def _active_output(tree, idname):
    outs = [n for n in tree.nodes if n.bl_idname == idname]
    for n in outs:
        if getattr(n, "is_active_output", False) and getattr(n, "target", "ALL") in ("ALL", "CYCLES"):
            return n
    for n in outs:
        if getattr(n, "target", "ALL") in ("ALL", "CYCLES"):
            return n
    return outs[0] if outs else None


def _constant(socket, what, warnings, average=None):
    """A color/float input's constant value; a linked input warns and uses its average
    (``average(node)`` when it knows one) or the unlinked default."""
    value = np.array(socket.default_value, np.float64).reshape(-1)[:3]
    if socket.is_linked:
        node = _feeding_node(socket)
        avg = average(node) if (average is not None and node is not None) else None
        if avg is not None:
            warnings.append(f"{what}: texture '{node.name}' replaced by its average color")
            return avg
        warnings.append(f"{what}: '{node.name if node else 'link'}' is not a constant; "
                        f"using the socket's own value")
    return value


def _emission_node_factor(tree, what, warnings):
    """(RGB) constant factor of a light's node tree: Emission color x strength."""
    out = _active_output(tree, "ShaderNodeOutputLight")
    if out is None:
        return np.ones(3)
    node = _feeding_node(out.inputs["Surface"])
    if node is None:
        return np.zeros(3) if out.inputs["Surface"].is_linked else np.ones(3)
    if node.bl_idname != "ShaderNodeEmission":
        warnings.append(f"{what}: node tree not understood ('{node.name}'); using the light's color and power")
        return np.ones(3)
    col = _constant(node.inputs["Color"], what, warnings)
    strength = _constant(node.inputs["Strength"], what, warnings)[0]
    return col * strength


def _light_color(light, what, warnings):
    """RGB multiplier common to every light type: color, temperature, exposure, nodes."""
    col = np.array(light.color, np.float64)
    if getattr(light, "use_temperature", False):
        col = col * np.array(light.temperature_color, np.float64)
    col = col * 2.0 ** float(getattr(light, "exposure", 0.0))
    if _uses_nodes(light):
        col = col * _emission_node_factor(light.node_tree, what, warnings)
    return col


def _world_axes(M):
    """Scales along the light's local x, y and its local -Z direction (unit) in world space."""
    sx = np.linalg.norm(M[:3, 0])
    sy = np.linalg.norm(M[:3, 1])
    z = M[:3, 2]
    nz = np.linalg.norm(z)
    return sx, sy, (-z / nz if nz > 0 else np.array([0.0, 0.0, -1.0]))


def _cycles_visible(ob):
    return bool(getattr(ob, "visible_diffuse", True))


def convert_light(light, M, what, warnings):
    """One core light from a Light datablock and its 4x4 world matrix (numpy), or None."""
    kind = light.type
    if kind not in LIGHT_TYPES:
        warnings.append(f"{what}: light type {kind} is not supported")
        return None
    color = _light_color(light, what, warnings)
    normalize = bool(getattr(light, "normalize", True))
    pos = M[:3, 3].copy()
    sx, sy, down = _world_axes(M)
    if kind in ("POINT", "SPOT"):
        r = float(light.shadow_soft_size)
        power = float(light.energy) * color
        if not normalize:
            power = power * (4.0 * math.pi * r * r if r > 0 else 4.0)
        kw = {}
        if r > 0 and not getattr(light, "use_soft_falloff", True):
            kw["soft_falloff"] = False
        if kind == "POINT":
            return core.PointLight(position=pos, power=power, radius=r, **kw)
        if abs(sx - sy) > 1e-4 * max(sx, sy):
            warnings.append(f"{what}: non-uniform scale makes Cycles' spot cone elliptical; "
                            "baked as a round cone")
        if getattr(light, "use_square", False):
            warnings.append(f"{what}: square spot baked as a round cone")
        return core.SpotLight(position=pos, direction=down, power=power, radius=r,
                              spot_size=min(float(light.spot_size), math.pi),
                              spot_blend=min(max(float(light.spot_blend), 0.0), 1.0), **kw)
    if kind == "SUN":
        angle = min(float(light.angle), math.radians(179.0))
        irr = float(light.energy) * color
        if not normalize and angle > 0:
            irr = irr * (math.pi * math.sin(angle / 2) ** 2)
        return core.SunLight(direction=down, irradiance=irr, angle=angle)
    # AREA
    if light.cycles.is_portal:
        return None
    shape = light.shape
    size_x = float(light.size)
    size_y = float(light.size_y) if shape in ("RECTANGLE", "ELLIPSE") else size_x
    if size_x <= 0 or size_y <= 0 or sx == 0 or sy == 0:
        warnings.append(f"{what}: area light of zero size ignored")
        return None
    spread = float(getattr(light, "spread", math.pi))
    if spread < math.pi - 1e-6:
        warnings.append(f"{what}: area light spread {math.degrees(spread):.0f} deg baked as 180 deg")
    power = float(light.energy) * color
    if not normalize:
        area = size_x * size_y * sx * sy * (math.pi / 4 if shape in ("DISK", "ELLIPSE") else 1.0)
        power = power * area
    return core.AreaLight(matrix=M, shape=shape, size_x=size_x, size_y=size_y, power=power)


def export_lights(depsgraph, view_layer, warnings):
    """Core lights for every visible light object (and light instance) of the depsgraph."""
    from .visibility import Visibility

    lights = []
    vis = Visibility(view_layer)
    for inst in depsgraph.object_instances:
        ob_eval = inst.object
        if ob_eval.type != "LIGHT":
            continue
        orig = ob_eval.original
        if inst.is_instance:
            parent = inst.parent.original if inst.parent is not None else None
            if parent is not None and not parent.visible_get(view_layer=view_layer):
                continue
            if (parent is not None and not vis.take(parent, instancer=True)) \
                    or not vis.renders(orig, instanced=True):
                continue
            what = f"light '{orig.name}' (instanced by '{parent.name if parent else '?'}')"
        else:
            if not inst.show_self or not orig.visible_get(view_layer=view_layer):
                continue
            if not vis.take(orig):
                continue
            what = f"light '{orig.name}'"
        st = getattr(orig, "radiosity", None)
        if st is not None and st.mode == "EXCLUDE":
            continue
        if not _cycles_visible(orig):
            continue
        light = ob_eval.data
        M = np.array(inst.matrix_world, np.float64)
        try:
            src = convert_light(light, M, what, warnings)
        except ValueError as exc:
            warnings.append(f"{what}: ignored ({exc})")
            continue
        if src is not None and src.emits():
            lights.append(src)
    warnings.extend(vis.warnings({"LIGHT"}))
    return lights


def _image_average(node):
    """Mean linear color of an Environment/Image texture's image, equirectangular images
    weighted by solid angle; None when it has no pixels."""
    if node.bl_idname not in ("ShaderNodeTexEnvironment", "ShaderNodeTexImage") or node.image is None:
        return None
    from . import materials as _materials

    pix = _materials.image_pixels(node.image)
    if pix is None:
        return None
    pix = np.asarray(pix, np.float64)
    if pix.ndim == 3 and node.bl_idname == "ShaderNodeTexEnvironment" and \
            getattr(node, "projection", "EQUIRECTANGULAR") == "EQUIRECTANGULAR":
        h = pix.shape[0]
        lat = (np.arange(h) + 0.5) / h * math.pi - math.pi / 2
        w = np.cos(lat)
        return (pix * w[:, None, None]).sum(axis=(0, 1)) / (w.sum() * pix.shape[1])
    return pix.reshape(-1, pix.shape[-1])[:, :3].mean(axis=0)


def world_radiance(world, warnings):
    """(3,) uniform sky radiance of a World (None when there is no world or it is black)."""
    if world is None:
        return None
    vis = getattr(world, "cycles_visibility", None)
    if vis is not None and not getattr(vis, "diffuse", True):
        return None
    what = f"world '{world.name}'"
    if not _uses_nodes(world):
        sky = np.array(world.color, np.float64)[:3]
    else:
        out = _active_output(world.node_tree, "ShaderNodeOutputWorld")
        node = _feeding_node(out.inputs["Surface"]) if out is not None else None
        if node is None:
            return None
        if node.bl_idname in ("ShaderNodeBackground", "ShaderNodeEmission"):
            col = _constant(node.inputs["Color"], what, warnings, average=_image_average)
            strength = _constant(node.inputs["Strength"], what, warnings)[0]
            sky = col[:3] * strength
        else:
            warnings.append(f"{what}: node '{node.name}' not understood; using the world color")
            sky = np.array(world.color, np.float64)[:3]
    sky = np.maximum(np.nan_to_num(sky, nan=0.0, posinf=0.0), 0.0)
    return sky if np.any(sky > 0) else None
