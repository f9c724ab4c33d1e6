"""Solution -> color attributes, and the snapshot that lets a cancelled bake restore them.

:func:`object_colors` is NumPy only (safe on a worker thread); :func:`write_colors`,
:func:`snapshot` and :func:`restore` touch bpy and run on the main thread.  All bulk data
goes through ``foreach_get`` / ``foreach_set``; only the baked attribute (and which color
attribute is active / rendered) changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np

from ..core import corner_values, vertex_values
from ..core.bins import bincount_rows

COLOR_TYPES = ("FLOAT_COLOR", "BYTE_COLOR")
DOMAINS = ("CORNER", "POINT")


class WriteError(ValueError):
    pass


def local_object(name):
    """The local (not library-linked) object called ``name``, or None."""
    return bpy.data.objects.get((name, None))


def object_colors(scene, emap, tri_radiance=None, *, domain="CORNER", exposure=0.0,
                  angle_deg=30.0, data_type="FLOAT_COLOR", corners=None, light_only=False):
    """{object name: (N, 4) float32 RGBA} for every object the map says to write.

    ``corners`` (T,3,3): the final colors' radiance per triangle corner (the shade stage,
    :func:`core.corner_radiance`); with only ``tri_radiance`` (previews) the per-patch
    radiance is reconstructed at the corners.  NumPy only: no shading happens here.
    ``light_only``: the light arriving, as a white surface shows it (the scene's display
    reflectance is 1 then, see ``export_scene(light_only=True)``): the emission is left out.
    """
    if domain not in DOMAINS:
        raise WriteError(f"domain must be one of {DOMAINS}, got {domain!r}")
    receivers = emap.receivers()
    if not receivers:
        return {}
    scale = 2.0 ** float(exposure)
    out = {}
    cv = corners
    if cv is not None and light_only:
        cv = np.maximum(cv - scene.emission[:, None, :], 0.0)
    elif light_only and tri_radiance is not None:
        # Preview: the patch radiance L = Le + rho E / pi, as the light E / pi.
        rho = scene.reflectance
        tri_radiance = np.where(rho > 0, np.maximum(tri_radiance - scene.emission, 0.0)
                                / np.maximum(rho, 1e-12), 0.0)
    if domain == "CORNER" or cv is not None:
        if cv is None:
            cv = corner_values(scene, tri_radiance, angle_deg)      # (T,3,3)
        for o in receivers:
            rgb, has = _loop_colors(scene, emap, o, cv)
            if domain == "CORNER":
                rgba = np.ones((o.corners, 4), np.float64)
                rgba[:, :3] = rgb
            else:
                # A vertex: the mean of its face corners, as Cycles bakes a POINT attribute
                # (not of its triangle corners, which count a quad's corner once or twice
                # depending on how it was split).
                s = slice(o.tri_start, o.tri_stop)
                nv = o.vert_stop - o.vert_start
                loop_vert = np.zeros(o.corners, np.int64)
                loop_vert[emap.tri_loops[s].ravel()] = scene.triangles[s].ravel() - o.vert_start
                lv = loop_vert[has]
                n = np.bincount(lv, minlength=nv)
                rgba = np.ones((nv, 4), np.float64)
                rgba[:, :3] = bincount_rows(lv, rgb[has], nv) / np.maximum(n, 1)[:, None]
            out[o.name] = rgba
    else:
        vv = vertex_values(scene, tri_radiance)                      # (V,3) previews
        for o in receivers:
            rgba = np.ones((o.vert_stop - o.vert_start, 4), np.float64)
            rgba[:, :3] = vv[o.vert_start:o.vert_stop]
            out[o.name] = rgba
    for name, rgba in out.items():
        rgba[:, :3] *= scale
        if data_type == "BYTE_COLOR":
            np.clip(rgba, 0.0, 1.0, out=rgba)   # clipped, never wrapped
        out[name] = rgba.astype(np.float32)
    return out


def _loop_colors(scene, emap, o, cv):
    """Per face corner (loop) of object ``o``: (corners, 3) the mean of the values of the
    valid triangle corners on it (an n-gon's corner lies in several triangles), and which
    loops have one (a loop only in zero-area triangles has none: 0)."""
    s = slice(o.tri_start, o.tri_stop)
    idx = emap.tri_loops[s].ravel()
    w = np.repeat(scene.valid[s].astype(np.float64), 3)
    vals = cv[s].reshape(-1, 3)
    cnt = np.bincount(idx, weights=w, minlength=o.corners)
    rgb = bincount_rows(idx, w[:, None] * vals, o.corners)
    has = cnt > 0
    rgb[has] /= cnt[has, None]
    return rgb, has


def _check_name_free(mesh, name):
    attr = mesh.attributes.get(name)
    if attr is not None and (attr.data_type not in COLOR_TYPES or attr.domain not in DOMAINS):
        raise WriteError(f"mesh '{mesh.name}' already has a non-color attribute named '{name}' "
                         f"({attr.data_type}, {attr.domain}): choose another attribute name")


#: Mesh attribute names Blender gives meaning to.  Some it lets a color take (uv_seam,
#: crease_edge: then marking a seam crashes Blender 5.0, and creases go to
#: 'crease_edge.001'), so they are refused by name, not only when Blender refuses them.
BUILTIN_NAMES = {
    "position", "normal", "custom_normal", "material_index", "sharp_face", "sharp_edge",
    "uv_seam", "crease_edge", "crease_vert", "bevel_weight_edge", "bevel_weight_vert",
    "id", "radius", "velocity", "shade_smooth", "freestyle_edge", "freestyle_face",
}


#: Longest attribute name (UTF-8 bytes) every supported Blender takes (4.2: 63; 5.x: 67).
MAX_NAME_BYTES = 63


def check_name(name, data_type="FLOAT_COLOR", domain="CORNER"):
    """Raise WriteError if no mesh can hold a color attribute called ``name``: empty,
    Blender's internal ('.'-prefixed) or built-in names (position, material_index, ...).
    Asked of a throwaway mesh, so that it holds for every Blender version."""
    if not name:
        raise WriteError("the attribute name is empty")
    size = len(name.encode("utf-8"))
    if size > MAX_NAME_BYTES:
        raise WriteError(f"the attribute name is too long: {size} bytes, at most {MAX_NAME_BYTES} "
                         f"(Blender 4.2's limit): '{name[:24]}...'")
    if name.startswith("."):
        raise WriteError(f"attribute names starting with '.' are Blender's internal data: "
                         f"choose another name than '{name}'")
    if name in BUILTIN_NAMES:
        raise WriteError(f"'{name}' is a name Blender reserves for its own mesh data: choose "
                         "another attribute name")
    probe = bpy.data.meshes.new(".radiosity-name-check")
    try:
        ok = probe.color_attributes.new(name, data_type, domain) is not None
    except RuntimeError:
        ok = False
    finally:
        bpy.data.meshes.remove(probe)
    if not ok:
        raise WriteError(f"'{name}' is a name Blender reserves for its own mesh data: choose "
                         "another attribute name")


def check_targets(objects, name):
    """Raise WriteError if an attribute named ``name`` can not be written on ``objects``."""
    if not name:
        raise WriteError("the attribute name is empty")
    for ob in objects:
        _check_name_free(ob.data, name)


def ensure_attribute(mesh, name, data_type="FLOAT_COLOR", domain="CORNER"):
    if data_type not in COLOR_TYPES:
        raise WriteError(f"data type must be one of {COLOR_TYPES}, got {data_type!r}")
    if domain not in DOMAINS:
        raise WriteError(f"domain must be one of {DOMAINS}, got {domain!r}")
    _check_name_free(mesh, name)
    ca = mesh.color_attributes
    attr = ca.get(name)
    if attr is not None and (attr.data_type != data_type or attr.domain != domain):
        ca.remove(attr)
        attr = None
    if attr is None:
        attr = ca.new(name, data_type, domain)
        if attr is None:
            raise WriteError(f"mesh '{mesh.name}' cannot hold a color attribute named '{name}'")
    return attr


def set_active_and_render(mesh, name):
    ca = mesh.color_attributes
    ca.active_color_name = name
    idx = ca.find(name)
    if idx >= 0:
        ca.render_color_index = idx


def write_colors(colors, *, name="Radiosity", data_type="FLOAT_COLOR", domain="CORNER"):
    """Write {object name: (N,4) float32} into each object's mesh; returns written names."""
    written = []
    for obname, rgba in colors.items():
        ob = local_object(obname)
        if ob is None or ob.type != "MESH":
            continue
        mesh = ob.data
        n = len(mesh.loops) if domain == "CORNER" else len(mesh.vertices)
        if n != len(rgba):
            raise WriteError(f"object '{obname}': {len(rgba)} colors for {n} "
                             f"{'corners' if domain == 'CORNER' else 'vertices'} (the mesh changed)")
        attr = ensure_attribute(mesh, name, data_type, domain)
        attr.data.foreach_set("color", np.ascontiguousarray(rgba, np.float32).ravel())
        set_active_and_render(mesh, name)
        mesh.update()
        written.append(obname)
    return written


# ---------------------------------------------------------------- snapshot / restore
@dataclass
class AttributeSnapshot:
    mesh: str
    name: str
    existed: bool
    data_type: str = ""
    domain: str = ""
    values: np.ndarray | None = None   # raw stored values ("color" / "color_srgb")
    active: str | None = None
    render: str | None = None


def _raw_prop(data_type):
    # BYTE_COLOR: color_srgb is byte/255 and round-trips exactly; "color" goes through
    # the sRGB transfer function and might not.
    return "color_srgb" if data_type == "BYTE_COLOR" else "color"


def _render_name(mesh):
    ca = mesh.color_attributes
    idx = ca.render_color_index
    return ca[idx].name if 0 <= idx < len(ca) else None


def snapshot(objects, name):
    """What ``name`` holds now on each object's mesh (once per mesh)."""
    snaps = []
    seen = set()
    for ob in objects:
        mesh = ob.data
        if mesh.name in seen:
            continue
        seen.add(mesh.name)
        ca = mesh.color_attributes
        active = ca.active_color_name or None
        render = _render_name(mesh)
        attr = ca.get(name)
        if attr is None:
            snaps.append(AttributeSnapshot(mesh.name, name, False, active=active, render=render))
            continue
        vals = np.empty(len(attr.data) * 4, np.float32)
        attr.data.foreach_get(_raw_prop(attr.data_type), vals)
        snaps.append(AttributeSnapshot(mesh.name, name, True, attr.data_type, attr.domain, vals,
                                       active, render))
    return snaps


def restore(snaps):
    """Put every snapshotted attribute back exactly (or remove it if it was not there)."""
    for sn in snaps:
        mesh = bpy.data.meshes.get(sn.mesh)
        if mesh is None:
            continue
        ca = mesh.color_attributes
        attr = ca.get(sn.name)
        if not sn.existed:
            if attr is not None:
                ca.remove(attr)
        else:
            if attr is None or attr.data_type != sn.data_type or attr.domain != sn.domain:
                if attr is not None:
                    ca.remove(attr)
                attr = ca.new(sn.name, sn.data_type, sn.domain)
            attr.data.foreach_set(_raw_prop(sn.data_type), sn.values)
        if sn.active is not None and ca.get(sn.active) is not None:
            ca.active_color_name = sn.active
        if sn.render is not None and ca.find(sn.render) >= 0:
            ca.render_color_index = ca.find(sn.render)
        mesh.update()


def clear(objects, name):
    """Remove the color attribute ``name`` from the objects' meshes; returns the count."""
    n = 0
    for ob in objects:
        if ob.type != "MESH" or ob.data is None or ob.data.library is not None:
            continue
        attr = ob.data.color_attributes.get(name)
        if attr is not None:
            ob.data.color_attributes.remove(attr)
            ob.data.update()
            n += 1
    return n
