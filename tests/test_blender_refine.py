"""Mesh refinement (refine.py): accuracy against uniform subdivision, where the vertices go,
refined copies that leave the originals bit for bit, valid in-place topology with
interpolated attributes, the vertex budget, bad values; panel and CLI options."""

import numpy as np
import pytest

from conftest import diffuse, emission, grid_mesh
from refine_scene import (BLOCKS, LIGHT_CENTER, WALLS, coarse_cornell, display_error, fast_settings,
                          reference_at_points, sample_points, sample_scene)

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender


# ---------------------------------------------------------------- helpers
def mesh_state(me):
    """Every attribute's raw bits plus the face layout and materials of a mesh."""
    props = {"FLOAT_VECTOR": "vector", "FLOAT2": "vector", "FLOAT_COLOR": "color",
             "BYTE_COLOR": "color_srgb"}
    out = {"counts": (len(me.vertices), len(me.edges), len(me.loops), len(me.polygons)),
           "materials": [m.name if m else None for m in me.materials]}
    widths = {"FLOAT_VECTOR": 3, "FLOAT2": 2, "FLOAT_COLOR": 4, "BYTE_COLOR": 4, "INT32_2D": 2,
              "QUATERNION": 4, "FLOAT4X4": 16}
    for a in me.attributes:
        prop = props.get(a.data_type, "value")
        dtype = np.int32 if a.data_type in ("INT", "INT8", "INT32_2D") else \
            bool if a.data_type == "BOOLEAN" else np.float32
        buf = np.empty(len(a.data) * widths.get(a.data_type, 1), dtype)
        a.data.foreach_get(prop, buf)
        out[(a.name, a.domain, a.data_type)] = buf.tobytes()
    for key in ("loop_start", "loop_total"):
        buf = np.empty(len(me.polygons), np.int32)
        me.polygons.foreach_get(key, buf)
        out[key] = buf.tobytes()
    return out


def topology_arrays(me):
    from radiosity_addon.blender.refine import positions, topology

    return topology(me), positions(me)


def assert_valid_topology(me):
    t, P = topology_arrays(me)
    faces_per_edge = np.bincount(t.corner_edge, minlength=len(t.edge_verts))
    assert faces_per_edge.max() <= 2, f"{me.name}: an edge with {faces_per_edge.max()} faces"
    # No vertex lies inside an edge it is not an end of (no T-junctions).
    a, b = P[t.edge_verts[:, 0]], P[t.edge_verts[:, 1]]
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    for s in range(0, len(P), 64):
        p = P[s:s + 64, None, :]
        u = np.einsum("pek,ek->pe", p - a[None], ab) / L2[None]
        d = np.linalg.norm(p - (a[None] + u[..., None] * ab[None]), axis=2)
        hit = (u > 1e-6) & (u < 1 - 1e-6) & (d < 1e-6 * np.sqrt(L2)[None])
        assert not hit.any(), f"{me.name}: vertex {s + np.argwhere(hit)[0][0]} lies inside an edge"
    area = np.empty(len(me.polygons), np.float32)
    me.polygons.foreach_get("area", area)
    assert area.min() > 1e-7, f"{me.name}: degenerate face (area {area.min():g})"
    me.calc_loop_triangles()
    cv = t.corner_vert
    lt = np.empty(len(me.loop_triangles) * 3, np.int32)
    me.loop_triangles.foreach_get("loops", lt)
    tri = P[cv[lt.reshape(-1, 3)]]
    tri_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert tri_area.min() > 1e-7, f"{me.name}: degenerate triangle (area {tri_area.min():g})"


def world_verts(ob):
    from radiosity_addon.blender.refine import world_positions

    return world_positions(ob)


def settings(bpy, **kw):
    from radiosity_addon.blender.pipeline import BakeSettings

    return BakeSettings.from_scene(bpy.context.scene, **kw)


# ---------------------------------------------------------------- accuracy and placement
@pytest.fixture(scope="module")
def cornell_runs(bpy_module):
    """One reference, one uniform and one adaptive bake of the coarse Cornell box."""
    bpy = bpy_module
    from radiosity_addon.blender import pipeline

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    points = sample_points(coarse_cornell(bpy, 2), per_area=150)
    ref = reference_at_points(bpy, points, rays=256, samples=256)
    out = {"points": points, "ref": ref}
    for key, kw in (("uniform", dict(refine_method="UNIFORM", refine_max_edge=0.125, refine_max_vertices=0)),
                    ("adaptive", dict(refine_method="ADAPTIVE", refine_max_vertices=1300, refine_threshold=0.0,
                                      refine_min_edge=0.02, refine_passes=5))):
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        obs = coarse_cornell(bpy, 2)
        st = fast_settings(bpy, rays=64, tolerance=0.002, direct_samples=64)
        st.refine = "COPY"
        for k, v in kw.items():
            setattr(st, k, v)
        report = pipeline.bake(bpy.context.scene)
        new = {}
        for name in WALLS + BLOCKS:
            n0 = len(obs[name].data.vertices)
            new[name] = world_verts(bpy.data.objects[name + ".refined"])[n0:]
        out[key] = {"report": report, "values": sample_scene(bpy, points, ".refined"),
                    "vertices": sum(len(bpy.data.objects[k + ".refined"].data.vertices) for k in obs),
                    "new": new}
        out[key]["error"] = display_error(out[key]["values"], ref)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return out


def test_adaptive_beats_uniform_with_twice_the_vertices(cornell_runs):
    ad, un = cornell_runs["adaptive"], cornell_runs["uniform"]
    print(f"\nadaptive {ad['vertices']} vertices: {ad['error']:.4f}; uniform {un['vertices']}: {un['error']:.4f}")
    assert ad["report"].refine["added"] == 1300 and ad["report"].refine["stop_reason"] == "budget"
    assert un["vertices"] >= 2 * ad["vertices"]
    assert ad["error"] <= un["error"], (ad["vertices"], ad["error"], un["vertices"], un["error"])
    # ... and both far better than the mesh as modeled would be
    assert un["error"] < 0.02 and ad["error"] < 0.02


def _visible_fraction(bpy_objects, P, n=64, seed=0):
    """Fraction of the light quad each point sees past the blocks."""
    from radiosity_addon.core import PatchScene
    from radiosity_addon.core.raycast import RayCaster
    from refine_scene import LIGHT_HALF, world_corner_tris

    blk = np.concatenate([world_corner_tris(ob)[0] for ob in bpy_objects])
    T = len(blk)
    ps = PatchScene(blk.reshape(-1, 3), np.arange(3 * T).reshape(T, 3), np.zeros((T, 3)), np.zeros((T, 3)))
    rng = np.random.default_rng(seed)
    L = np.c_[rng.uniform(-LIGHT_HALF, LIGHT_HALF, (n, 2)), np.full(n, LIGHT_CENTER[2])]
    o = np.repeat(P + [0, 0, 1e-4], n, 0)
    d = np.tile(L, (len(P), 1)) - o
    dist = np.linalg.norm(d, axis=1)
    with RayCaster(ps, threads=1) as rc:
        occ = rc.occluded(o, d / dist[:, None], dist)
    return 1.0 - occ.reshape(len(P), n).mean(axis=1)


def test_refined_vertices_cluster_at_shadow_boundaries_and_near_the_light(bpy_clean, cornell_runs):
    bpy = bpy_clean
    new = cornell_runs["adaptive"]["new"]
    blocks = coarse_cornell(bpy, 2)
    blocks = [blocks[k] for k in BLOCKS]
    # Shadow-boundary zone on the floor: the visible part of the light changes by more
    # than 0.3 within ~0.1 m.
    g = np.linspace(-0.995, 0.995, 100)
    X, Y = np.meshgrid(g, g, indexing="ij")
    V = _visible_fraction(blocks, np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]).reshape(100, 100)
    from numpy.lib.stride_tricks import sliding_window_view
    win = sliding_window_view(np.pad(V, 3, mode="edge"), (7, 7))
    zone = (win.max(axis=(2, 3)) - win.min(axis=(2, 3))) > 0.3
    fl = new["Floor"]
    fl = fl[(np.abs(fl[:, 0]) < 0.999) & (np.abs(fl[:, 1]) < 0.999)]
    ix = np.clip(np.searchsorted(g, fl[:, 0]), 0, 99)
    iy = np.clip(np.searchsorted(g, fl[:, 1]), 0, 99)
    in_zone = zone[ix, iy].mean()
    ratio = (in_zone / zone.mean()) / ((1 - in_zone) / (1 - zone.mean()))
    assert len(fl) > 100
    assert ratio > 2.5, f"new floor vertices {ratio:.2f}x denser at shadow boundaries (zone {zone.mean():.2f})"
    # Near the light: within 0.5 m of its center (the ceiling around it) the density of
    # new vertices is well above the average over the room.
    allnew = np.concatenate([new[k] for k in WALLS])
    near = np.linalg.norm(allnew - LIGHT_CENTER, axis=1) < 0.5
    near_area = np.pi * 0.5 ** 2 - (2 * 0.25) ** 2          # ceiling disc minus the light's shadowed square
    room_area = 6 * 4.0
    assert near.sum() / near_area > 2.0 * len(allnew) / room_area, (near.sum(), len(allnew))


# ---------------------------------------------------------------- small scenes
def small_scene(bpy, n=2):
    """A floor (n x n quads, two materials, UVs and attributes), a light, a block."""
    from refine_scene import _block

    white = diffuse(bpy, "White", (0.8, 0.8, 0.8))
    grey = diffuse(bpy, "Grey", (0.4, 0.4, 0.4))
    floor = grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), n, white)
    me = floor.data
    me.materials.append(grey)
    mi = np.arange(len(me.polygons), dtype=np.int32) % 2
    me.attributes.new("material_index", "INT", "FACE").data.foreach_set("value", mi)
    P = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", P)
    P = P.reshape(-1, 3)
    cv = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", cv)
    uv = me.uv_layers.new(name="UVMap")
    uv.uv.foreach_set("vector", (0.25 * P[cv, :2] + 0.5).astype(np.float32).ravel())
    me.attributes.new("height", "FLOAT", "POINT").data.foreach_set(
        "value", (0.3 * P[:, 0] - 0.2 * P[:, 1] + 1).astype(np.float32))
    me.attributes.new("paint", "FLOAT_COLOR", "CORNER").data.foreach_set(
        "color", np.c_[0.5 + 0.25 * P[cv, :2], np.full((len(cv), 2), 1.0)].astype(np.float32).ravel())
    # a seam and a sharp edge along the floor's outer border (x = -1)
    ev = np.empty(len(me.edges) * 2, np.int32)
    me.edges.foreach_get("vertices", ev)
    ev = ev.reshape(-1, 2)
    border = np.flatnonzero(np.all(np.abs(P[ev, 0] + 1) < 1e-6, axis=1))
    seam = np.zeros(len(me.edges), bool)
    seam[border] = True
    me.edges.foreach_set("use_seam", seam)
    me.attributes.new("sharp_edge", "BOOLEAN", "EDGE").data.foreach_set("value", seam)
    me.update()
    light = emission(bpy, "Light", (1, 1, 1), 20.0)
    grid_mesh(bpy, "Light", (-0.2, -0.2, 1.5), (0, 0.4, 0), (0.4, 0, 0), 1, light)
    _block(bpy, "Block", (0.2, 0.1), 0.4, 0.4, 20.0, white)
    fast_settings(bpy, rays=32, tolerance=0.05, direct_samples=32)
    return floor


def test_refined_copy_leaves_originals_bit_for_bit_and_rebake_replaces_copies(bpy_clean):
    bpy = bpy_clean
    small_scene(bpy)
    names = ("Floor", "Light", "Block")
    before = {n: mesh_state(bpy.data.objects[n].data) for n in names}
    mats = {n: [tuple(r) for r in bpy.data.objects[n].matrix_world] for n in names}
    st = bpy.context.scene.radiosity
    st.refine, st.refine_max_vertices, st.refine_passes, st.refine_min_edge = "COPY", 120, 3, 0.02
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    vl = bpy.context.view_layer
    for n in names:
        ob, cp = bpy.data.objects[n], bpy.data.objects[n + ".refined"]
        assert mesh_state(ob.data) == before[n], f"original mesh {n} changed"
        assert [tuple(r) for r in ob.matrix_world] == mats[n]
        assert ob.hide_get(view_layer=vl) and ob.hide_render
        assert not cp.hide_get(view_layer=vl) and cp.data is not ob.data
        assert cp["radiosity_refined_from"] == n and "Radiosity" in cp.data.color_attributes
        assert ob.data.color_attributes.get("Radiosity") is None
    floor_cp = bpy.data.objects["Floor.refined"].data
    assert len(floor_cp.vertices) > len(bpy.data.objects["Floor"].data.vertices)
    assert st.last_vertices_after - st.last_vertices_before == 120
    assert "refined" in st.last_refine_status
    n_objects, n_meshes = len(bpy.data.objects), len(bpy.data.meshes)
    # Baking again refines the originals afresh and replaces the copies.
    st.refine_max_vertices = 40
    assert bpy.ops.radiosity.bake() == {"FINISHED"}
    assert len(bpy.data.objects) == n_objects and len(bpy.data.meshes) == n_meshes
    assert st.last_vertices_after - st.last_vertices_before == 40
    for n in names:
        assert mesh_state(bpy.data.objects[n].data) == before[n]
        cp = bpy.data.objects.get(n + ".refined")
        assert cp is not None
        # Renders show the new copies (not their hidden originals), as after the first bake.
        assert not cp.hide_render and not cp.hide_get(view_layer=vl)
        assert bpy.data.objects[n].hide_render


def test_in_place_topology_valid_and_attributes_interpolated(bpy_clean):
    from radiosity_addon.blender import pipeline

    bpy = bpy_clean
    floor = small_scene(bpy)
    me = floor.data
    n0 = len(me.vertices)
    report = pipeline.bake(bpy.context.scene, settings=settings(
        bpy, refine="IN_PLACE", refine_max_vertices=150, refine_threshold=0.02, refine_min_edge=0.02,
        refine_passes=4, show_in_viewport=False))
    assert report.refine["objects"] and len(me.vertices) > n0 + 20
    assert bpy.data.objects.get("Floor.refined") is None and floor.data is me
    for ob in bpy.data.objects:
        if ob.type == "MESH":
            assert_valid_topology(ob.data)
    t, P = topology_arrays(me)
    cv = t.corner_vert
    uv = np.empty(len(me.loops) * 2, np.float32)
    me.uv_layers["UVMap"].uv.foreach_get("vector", uv)
    np.testing.assert_allclose(uv.reshape(-1, 2), 0.25 * P[cv, :2] + 0.5, atol=1e-5)
    h = np.empty(len(me.vertices), np.float32)
    me.attributes["height"].data.foreach_get("value", h)
    np.testing.assert_allclose(h, 0.3 * P[:, 0] - 0.2 * P[:, 1] + 1, atol=1e-5)
    paint = np.empty(len(me.loops) * 4, np.float32)
    me.attributes["paint"].data.foreach_get("color", paint)
    np.testing.assert_allclose(paint.reshape(-1, 4)[:, :2], 0.5 + 0.25 * P[cv, :2], atol=1e-5)
    # Materials: every face keeps the material of the original quad it lies in.
    cen = np.stack([np.bincount(t.corner_face, weights=P[cv, c]) for c in range(3)], 1) / t.face_size[:, None]
    q = (np.floor((cen[:, 0] + 1)).astype(int) * 2 + np.floor(cen[:, 1] + 1).astype(int))
    mi = np.empty(len(me.polygons), np.int32)
    me.attributes["material_index"].data.foreach_get("value", mi)
    np.testing.assert_array_equal(mi, q % 2)
    # Seams and sharp flags: exactly the edges along the original border x = -1.
    on_border = np.all(np.abs(P[t.edge_verts, 0] + 1) < 1e-6, axis=1)
    seam = np.empty(len(me.edges), bool)
    me.edges.foreach_get("use_seam", seam)
    sharp = np.empty(len(me.edges), bool)
    me.attributes["sharp_edge"].data.foreach_get("value", sharp)
    assert on_border.sum() > 2
    np.testing.assert_array_equal(seam, on_border)
    np.testing.assert_array_equal(sharp, on_border)
    assert len(me.color_attributes["Radiosity"].data) == len(me.loops)


def test_budget_respected_exactly(bpy_clean):
    from radiosity_addon.blender import pipeline

    bpy = bpy_clean
    small_scene(bpy)
    scene = bpy.context.scene
    r = pipeline.bake(scene, settings=settings(bpy, refine="IN_PLACE", refine_threshold=0.0,
                                               refine_max_vertices=37, refine_passes=3, refine_min_edge=1e-3))
    assert r.refine["added"] == 37 and r.refine["stop_reason"] == "budget"
    assert r.refine["vertices_after"] - r.refine["vertices_before"] == 37
    for budget in (1, 2, 5):       # tiny budgets: a quad with all four sides split costs five
        r = pipeline.bake(scene, settings=settings(bpy, refine="COPY", refine_method="UNIFORM",
                                                   refine_max_edge=0.1, refine_max_vertices=budget))
        assert r.refine["added"] == budget, r.refine
    r = pipeline.bake(scene, settings=settings(bpy, refine="COPY", refine_threshold=0.02,
                                               refine_max_vertices=100000, refine_min_edge=0.25,
                                               refine_passes=30))
    assert r.refine["stop_reason"] in ("converged", "min_edge") and 0 < r.refine["added"] < 100000


@pytest.mark.parametrize("kw, message", [
    (dict(refine_threshold=-0.1), "refine threshold must be >= 0"),
    (dict(refine_min_edge=0.0), "minimum edge length must be > 0"),
    (dict(refine_min_edge=-1.0), "minimum edge length must be > 0"),
    (dict(refine_max_vertices=-5), "vertex budget must be >= 0"),
    (dict(refine_max_edge=-1.0), "maximum edge length must be >= 0"),
    (dict(refine_method="UNIFORM", refine_max_edge=0.0), "uniform refinement needs a maximum edge"),
    (dict(refine_threshold=0.0, refine_max_vertices=0), "set a vertex budget"),
    (dict(refine="SIDEWAYS"), "unknown refine mode"),
    (dict(refine_passes=0), "refine passes must be at least 1"),
])
def test_bad_values_rejected_and_nothing_changed(bpy_clean, kw, message):
    from radiosity_addon.blender import pipeline

    bpy = bpy_clean
    small_scene(bpy)
    before = mesh_state(bpy.data.objects["Floor"].data)
    n = len(bpy.data.objects)
    with pytest.raises(pipeline.BakeError, match=message):
        pipeline.bake(bpy.context.scene, settings=settings(bpy, **{"refine": "COPY", **kw}))
    assert len(bpy.data.objects) == n and mesh_state(bpy.data.objects["Floor"].data) == before
    assert not bpy.data.objects["Floor"].hide_get()


def test_operator_reports_bad_value(bpy_clean):
    bpy = bpy_clean
    small_scene(bpy)
    st = bpy.context.scene.radiosity
    st.refine = "IN_PLACE"
    st.refine_threshold = 0.0
    st.refine_max_vertices = 0
    with pytest.raises(RuntimeError, match="set a vertex budget"):
        bpy.ops.radiosity.bake()


def test_cli_refine_options(bpy_clean, tmp_path):
    import json

    from radiosity_addon import cli

    bpy = bpy_clean
    small_scene(bpy)
    src, out, rep = tmp_path / "in.blend", tmp_path / "out.blend", tmp_path / "r.json"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    code = cli.main([str(src), "--refine", "uniform", "--max-edge", "0.5", "--output", str(out),
                     "--report", str(rep), "-q"])
    assert code == 0
    data = json.loads(rep.read_text())
    assert data["refine"]["method"] == "UNIFORM" and data["refine"]["vertices_after"] > data["refine"]["vertices_before"]
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert bpy.data.objects["Floor.refined"] and bpy.data.objects["Floor"].hide_get()
    code = cli.main([str(src), "--refine", "in-place", "--refine-threshold", "0.02", "--min-edge", "0.1",
                     "--max-vertices", "30", "--refine-passes", "2", "--report", str(rep), "-q"])
    assert code == 0
    data = json.loads(rep.read_text())
    assert data["refine"]["mode"] == "IN_PLACE" and 0 < data["refine"]["added"] <= 30
    for args, msg in ((["--min-edge", "0"], "minimum edge length must be > 0"),
                      (["--max-vertices", "-1"], "vertex budget must be >= 0"),
                      (["--refine-threshold", "-0.5"], "refine threshold must be >= 0")):
        code = cli.main([str(src), "--refine", "copy", *args, "-q", "--report", str(rep)])
        assert code == 2                                # bad arguments: refused before baking
        assert msg in json.loads(rep.read_text())["error"]


def test_panel_shows_refine_settings_and_counts(bpy_clean):
    from types import SimpleNamespace

    from radiosity_addon.blender import panel
    from test_blender_register import _Layout

    bpy = bpy_clean
    st = bpy.context.scene.radiosity
    st.refine = "COPY"
    st.last_vertices_before, st.last_vertices_after = 74, 1374
    st.last_refine_status = "refined 74 -> 1374 vertices (5 passes, vertex budget spent)"
    log = []
    panel.VIEW3D_PT_radiosity_refine.draw(SimpleNamespace(layout=_Layout(bpy, log)),
                                           SimpleNamespace(scene=bpy.context.scene))
    props = {n for k, n in log if k == "prop"}
    assert {"refine", "refine_method", "refine_threshold", "refine_min_edge", "refine_max_vertices",
            "refine_max_edge", "refine_passes"} <= props
    labels = [n for k, n in log if k == "label"]
    assert "74" in labels and "1374 (+1300)" in labels


@pytest.mark.parametrize("mode", ["COPY", "IN_PLACE"])
def test_cancel_restores_meshes_and_visibility(bpy_clean, mode):
    from radiosity_addon.blender import pipeline

    bpy = bpy_clean
    small_scene(bpy)
    names = ("Floor", "Light", "Block")
    before = {n: mesh_state(bpy.data.objects[n].data) for n in names}
    n_objects, n_meshes = len(bpy.data.objects), len(bpy.data.meshes)
    from radiosity_addon.blender import refine

    passes = []

    orig_bake_once = refine._Session.bake_once

    def counting(self, st, prog):
        passes.append(1)
        # let the first pass finish, cancel the second
        return orig_bake_once(self, st, (lambda i: None) if len(passes) == 1 else (lambda i: False))

    refine._Session.bake_once = counting
    try:
        report = pipeline.bake(bpy.context.scene, settings=settings(
            bpy, refine=mode, refine_max_vertices=50, refine_threshold=0.0, refine_passes=3))
    finally:
        refine._Session.bake_once = orig_bake_once
    assert len(passes) == 2 and report.cancelled and report.refine["stop_reason"] == "cancelled"
    assert len(bpy.data.objects) == n_objects and len(bpy.data.meshes) == n_meshes
    for n in names:
        ob = bpy.data.objects[n]
        assert not ob.hide_get() and not ob.hide_render
        state = mesh_state(ob.data)
        assert state["counts"] == before[n]["counts"]
        for key, val in before[n].items():
            assert state.get(key) == val, (n, key)


def test_copy_of_shared_mesh_and_topology_modifiers(bpy_clean):
    from radiosity_addon.blender import pipeline

    bpy = bpy_clean
    floor = small_scene(bpy)
    twin = floor.copy()                       # a second user of the Floor mesh
    twin.location = (0, 0, 0.8)
    twin.scale = (0.3, 0.3, 1.0)
    bpy.context.scene.collection.objects.link(twin)
    block = bpy.data.objects["Block"]
    block.modifiers.new("Subdivision", "SUBSURF")
    before = {n: mesh_state(bpy.data.objects[n].data) for n in ("Floor", "Block")}
    for apply in (False, True, True):         # the last bake replaces the previous copies
        pipeline.bake(bpy.context.scene, settings=settings(
            bpy, refine="COPY", refine_max_vertices=40, apply_modifiers=apply, show_in_viewport=False))
        copies = [ob for ob in bpy.data.objects if ob.get("radiosity_refined_from")]
        assert all(not ob.hide_get() for ob in copies)
        for ob in bpy.data.objects:              # originals hidden (Block only when copied)
            if ob not in copies:
                assert ob.hide_get() == (ob is not block or apply), (ob.name, apply)
        by_src = {}
        for ob in copies:
            by_src.setdefault(ob["radiosity_refined_from"], []).append(ob)
        assert all(len(v) == 1 for v in by_src.values()), by_src
        assert by_src[floor.name][0].data is by_src[twin.name][0].data
        assert by_src[floor.name][0].data.name == "Floor.refined"
        assert ("Block" in by_src) == apply
        if apply:
            assert not by_src["Block"][0].modifiers and block.modifiers
        for n, st in before.items():
            assert mesh_state(bpy.data.objects[n].data) == st


# ---------------------------------------------------------------- the modal operator's way
class _Event:
    def __init__(self, type, value="NOTHING"):
        self.type, self.value = type, value


class _FakeOp:
    """Stands in for the operator instance: modal() is called as the event loop would."""

    def __init__(self, runner, timer):
        self._runner, self._timer, self._shown = runner, timer, False
        self.reports = []

    def report(self, kind, msg):
        self.reports.append((set(kind), msg))

    def _end(self, context):
        from radiosity_addon.blender.operators import RADIOSITY_OT_bake
        return RADIOSITY_OT_bake._end(self, context)


def _refine_props(bpy, mode):
    st = bpy.context.scene.radiosity
    st.refine = mode
    st.refine_max_vertices = 50
    st.refine_threshold = 0.0
    st.refine_passes = 3


def _scene_state(bpy, selection=True):
    """Every object's visibility, mesh and that mesh's bits (vertices, attributes, colors;
    without the selection attributes, which differ between two builds of one scene)."""
    def state(me):
        return {k: v for k, v in mesh_state(me).items()
                if selection or not (isinstance(k, tuple) and k[0].startswith(".select"))}
    return {ob.name: (ob.hide_get(), ob.hide_render, ob.data.name if ob.data else None,
                      state(ob.data) if ob.type == "MESH" else None)
            for ob in bpy.data.objects}


def _drive_modal(bpy, cancel_at=None, cancel_scoring=False):
    """Run the scene's bake through the modal operator's code -- ``start_runner``, the worker
    thread for each pass's solve and shade (and for its edge scoring), ``modal()`` on TIMER
    events doing the main-thread steps -- as Blender's event loop would; Esc during the bake
    of pass ``cancel_at`` (``cancel_scoring``: during the scoring before it).  Returns
    (result, operator, [(pass, number of passes, status text)], the worker threads as
    (thread, a bake?), and the refined meshes' vertices (before the refinement, when the
    Esc came))."""
    import threading

    from radiosity_addon.blender import operators

    wm, ctx = bpy.context.window_manager, bpy.context
    runner = operators.start_runner(ctx.scene, ctx.view_layer)
    op = _FakeOp(runner, wm.event_timer_add(0.1, window=ctx.window))
    operators._ACTIVE = runner
    wm.progress_begin(0, 1000)
    texts, workers, at_cancel = [], [], None
    status_text = operators.status_text
    operators.status_text = lambda item, *a: texts.append(
        (item.get("bake"), item.get("bakes"), status_text(item, *a))) or texts[-1][2]
    try:
        runner.start()
        result = {"RUNNING_MODAL"}
        while result == {"RUNNING_MODAL"}:
            r = op._runner
            if (r.thread, r.scoring is None) not in workers:
                workers.append((r.thread, r.scoring is None))
            if (cancel_at is not None and r.bake == cancel_at and (r.scoring is not None) == cancel_scoring
                    and not r.cancel_event.is_set()):
                at_cancel = (r.refinement.before,
                             sum(len(ob.data.vertices) for ob in r.refinement.session.meshes()))
                operators.RADIOSITY_OT_bake.modal(op, ctx, _Event("ESC", "PRESS"))
            r.done.wait(0.05)
            result = operators.RADIOSITY_OT_bake.modal(op, ctx, _Event("TIMER"))
    finally:
        operators.status_text = status_text
    assert operators._ACTIVE is None
    assert all(t is not threading.current_thread() for t, _bake in workers)
    return result, op, texts, workers, at_cancel


@pytest.mark.parametrize("mode", ["COPY", "IN_PLACE"])
def test_modal_refinement_bakes_in_passes_like_the_synchronous_bake(bpy_clean, mode):
    """The operator runs a Refine Mesh bake in the background, one worker per pass, and
    leaves the meshes and colors bit for bit as the synchronous bake does."""
    from radiosity_addon.blender import operators, pipeline, refine

    bpy = bpy_clean
    small_scene(bpy)
    _refine_props(bpy, mode)
    sync = pipeline.bake(bpy.context.scene)
    want = _scene_state(bpy, selection=False)
    assert sync.refine["bakes"] >= 3 and not sync.cancelled

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    small_scene(bpy)
    _refine_props(bpy, mode)
    result, op, texts, workers, _ = _drive_modal(bpy)
    assert result == {"FINISHED"}, op.reports
    bakes = [t for t, bake in workers if bake]
    assert len(bakes) == sync.refine["bakes"]              # a worker thread per pass,
    assert len(workers) == 2 * len(bakes) - 1              # and one for each scoring
    assert _scene_state(bpy, selection=False) == want
    st = bpy.context.scene.radiosity
    assert st.last_vertices_after == sync.refine["vertices_after"]
    assert st.last_refine_status == refine.summary(sync.refine)
    n = texts[0][1]
    assert n == 4 and {t[0] for t in texts} == set(range(1, len(bakes) + 1))
    assert any(f"refinement pass 2 of {n}" in t[2] for t in texts)
    fractions = [operators.bar_fraction({"bake": k, "bakes": n, "step": "gather", "fraction": 0.5}, 0.05)
                 for k in range(1, n + 1)]
    assert fractions == sorted(fractions) and 0 < fractions[0] < fractions[-1] < 1
    assert any("INFO" in k and "refined" in m for k, m in op.reports)


@pytest.mark.parametrize("mode,scoring", [("COPY", False), ("IN_PLACE", False), ("IN_PLACE", True)])
def test_modal_refinement_escape_restores_meshes_and_colors(bpy_clean, mode, scoring):
    """Esc during the second pass's bake (or the scoring before it), after the meshes were
    split once: the meshes, objects and colors are as they were, bit for bit."""
    bpy = bpy_clean
    floor = small_scene(bpy)
    _refine_props(bpy, mode)
    buf = np.full(len(floor.data.loops) * 4, 0.25, np.float32)
    floor.data.color_attributes.new("Radiosity", "FLOAT_COLOR", "CORNER").data.foreach_set("color", buf)
    before = _scene_state(bpy)
    n_objects, n_meshes = len(bpy.data.objects), len(bpy.data.meshes)
    cancel_at = 3 if scoring else 2
    result, op, texts, workers, (v_before, v_at_cancel) = _drive_modal(bpy, cancel_at, scoring)
    assert result == {"CANCELLED"}
    assert [bake for _t, bake in workers] == [True, False, True] + [False] * scoring
    assert v_at_cancel > v_before                         # Esc came after a split
    assert {t[0] for t in texts} <= {1, 2}
    assert len(bpy.data.objects) == n_objects and len(bpy.data.meshes) == n_meshes
    assert _scene_state(bpy) == before
    assert any("cancelled" in m for _k, m in op.reports)
    assert "cancelled" in bpy.context.scene.radiosity.last_refine_status
