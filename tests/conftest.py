"""Shared fixtures.  Blender fixtures import bpy lazily, so the core tests run without it."""

import os
import sys

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)


def pytest_configure(config):
    config.addinivalue_line("markers", "blender: needs the bpy wheel (skipped without it)")


def _bpy():
    return pytest.importorskip("bpy")


@pytest.fixture(scope="session")
def bpy_module():
    """The bpy module with the add-on registered once per session."""
    bpy = _bpy()
    import radiosity_addon

    radiosity_addon.register()
    yield bpy


@pytest.fixture
def bpy_clean(bpy_module):
    """An empty factory-startup scene, add-on registered (state reset per test)."""
    bpy = bpy_module
    import radiosity_addon

    radiosity_addon.register()   # no-op if registered; a test may have unregistered it
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    yield bpy


# ---------------------------------------------------------------- scene builders
def grid_mesh(bpy, name, origin, u, v, n=4, material=None, collection=None):
    """A mesh object: an n x n grid of quads over origin + [0,1]u + [0,1]v, normal u x v."""
    origin, u, v = (np.asarray(a, float) for a in (origin, u, v))
    s = np.linspace(0.0, 1.0, n + 1)
    S, T = np.meshgrid(s, s, indexing="ij")
    verts = origin + S.reshape(-1, 1) * u + T.reshape(-1, 1) * v
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    quads = np.stack([idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(),
                      idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()], 1)
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts.tolist(), [], quads.tolist())
    me.update()
    ob = bpy.data.objects.new(name, me)
    (collection or bpy.context.scene.collection).objects.link(ob)
    if material is not None:
        me.materials.append(material)
    return ob


def new_material(bpy, name):
    """A node material on every version (4.2-4.5 create materials without nodes)."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True   # deprecated (and unnecessary) from 5.0 on
    return mat


def principled(bpy, name, color, emission=None, strength=0.0):
    mat = new_material(bpy, name)
    p = mat.node_tree.nodes["Principled BSDF"]
    p.inputs["Base Color"].default_value = (*color, 1.0)
    if emission is not None:
        p.inputs["Emission Color"].default_value = (*emission, 1.0)
        p.inputs["Emission Strength"].default_value = strength
    return mat


def planar_uv(ob, lo=-1.0, size=2.0, axes=(0, 1)):
    """A UV map "UVMap" on ``ob``: its local ``axes`` coordinates mapped from [lo, lo + size] to [0, 1]."""
    me = ob.data
    uv = me.uv_layers.new(name="UVMap")
    lv = np.empty(len(me.loops), np.int64)
    me.loops.foreach_get("vertex_index", lv)
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)[lv][:, list(axes)]
    uv.uv.foreach_set("vector", ((co - lo) / size).astype(np.float32).ravel())


def diffuse(bpy, name, color):
    mat = new_material(bpy, name)
    nt = mat.node_tree
    nt.nodes.remove(nt.nodes["Principled BSDF"])
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (*color, 1.0)
    nt.links.new(d.outputs["BSDF"], nt.nodes["Material Output"].inputs["Surface"])
    return mat


def emission(bpy, name, color, strength):
    mat = new_material(bpy, name)
    nt = mat.node_tree
    nt.nodes.remove(nt.nodes["Principled BSDF"])
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*color, 1.0)
    e.inputs["Strength"].default_value = strength
    nt.links.new(e.outputs["Emission"], nt.nodes["Material Output"].inputs["Surface"])
    return mat


def cornell_box(bpy, n=6, light_strength=8.0):
    """A closed 2 x 2 x 2 room: white floor/ceiling/back/front, red left wall (x=-1),
    green right wall (x=+1), an emissive 0.5 x 0.5 panel just under the ceiling."""
    white = principled(bpy, "White", (0.75, 0.75, 0.75))
    red = diffuse(bpy, "Red", (0.75, 0.05, 0.05))
    green = diffuse(bpy, "Green", (0.05, 0.75, 0.05))
    light = emission(bpy, "Light", (1.0, 1.0, 1.0), light_strength)
    obs = {
        "Floor": grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), n, white),
        "Ceiling": grid_mesh(bpy, "Ceiling", (-1, -1, 2), (0, 2, 0), (2, 0, 0), n, white),
        "Left": grid_mesh(bpy, "Left", (-1, -1, 0), (0, 2, 0), (0, 0, 2), n, red),
        "Right": grid_mesh(bpy, "Right", (1, -1, 0), (0, 0, 2), (0, 2, 0), n, green),
        "Back": grid_mesh(bpy, "Back", (-1, 1, 0), (2, 0, 0), (0, 0, 2), n, white),
        "Front": grid_mesh(bpy, "Front", (-1, -1, 0), (0, 0, 2), (2, 0, 0), n, white),
        "Light": grid_mesh(bpy, "Light", (-0.25, -0.25, 1.98), (0, 0.5, 0), (0.5, 0, 0), 1, light),
    }
    return obs


@pytest.fixture
def cornell(bpy_clean):
    """The Cornell-like box in a fresh scene, with fast settings."""
    bpy = bpy_clean
    obs = cornell_box(bpy)
    st = bpy.context.scene.radiosity
    st.rays_per_patch = 64
    st.tolerance = 0.02
    return obs


def color_array(mesh, name):
    attr = mesh.color_attributes[name]
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", buf)
    return buf.reshape(-1, 4)
