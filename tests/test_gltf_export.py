"""Export glTF (issue 14): the .glb read back with NumPy (JSON chunk and binary buffer),
COLOR_0 against the baked attribute, the unlit materials, and Blender's importer."""

import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, color_array, cornell_box

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender


def corner_table(ob, name):
    """(corner positions in glTF axes (x, z, -y), their colors (RGB)) of a mesh object."""
    me = ob.data
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3).astype(np.float64)
    M = np.array(ob.matrix_world)
    co = co @ M[:3, :3].T + M[:3, 3]
    lv = np.empty(len(me.loops), np.int64)
    me.loops.foreach_get("vertex_index", lv)
    attr = me.color_attributes[name]
    col = color_array(me, name)[:, :3].astype(np.float64)
    pos = co[lv] if attr.domain == "CORNER" else co
    return pos[:, [0, 2, 1]] * [1, 1, -1], col


def check_colors_match(gl_pos, gl_col, pos, col, tol=1e-5):
    """Every glTF vertex's color is the attribute's color at one corner at its position."""
    d = np.linalg.norm(gl_pos[:, None, :] - pos[None, :, :], axis=2)
    same = d < 1e-5
    assert same.any(axis=1).all(), "a glTF vertex matches no Blender vertex"
    err = np.where(same, np.abs(gl_col[:, None, :3] - col[None, :, :]).max(axis=2), np.inf).min(axis=1)
    assert err.max() < tol, err.max()


def bake(bpy, **kw):
    from radiosity_addon.blender.pipeline import BakeSettings
    from radiosity_addon.blender.pipeline import bake as run
    kw.setdefault("show_in_viewport", False)
    return run(bpy.context.scene, settings=BakeSettings.from_scene(bpy.context.scene, **kw))


def gltf_nodes(js, binary):
    """{node name: (positions, COLOR_0, material dict)} of every mesh node."""
    from radiosity_addon.blender.gltf import accessor_array
    out = {}
    for node in js["nodes"]:
        if "mesh" not in node:
            continue
        pos, col, mats = [], [], []
        for prim in js["meshes"][node["mesh"]]["primitives"]:
            pos.append(accessor_array(js, binary, prim["attributes"]["POSITION"]))
            col.append(accessor_array(js, binary, prim["attributes"]["COLOR_0"]))
            mats.append(js["materials"][prim["material"]])
        out[node["name"]] = (np.concatenate(pos).astype(np.float64),
                             np.concatenate(col).astype(np.float64), mats)
    return out


def test_full_bake_exports_float_color0_and_unlit_white_materials(bpy_clean, tmp_path):
    bpy = bpy_clean
    from radiosity_addon.blender.gltf import read_glb
    obs = cornell_box(bpy, n=4)
    bake(bpy, rays_per_patch=48, tolerance=0.03, gather_samples=64, direct_samples=16)
    mats_before = sorted(m.name for m in bpy.data.materials)
    slots_before = {n: [s.material.name for s in o.material_slots] for n, o in obs.items()}
    obs["Floor"].data.color_attributes.new("Other", "FLOAT_COLOR", "CORNER")
    obs["Floor"].data.color_attributes.active_color_name = "Other"
    path = str(tmp_path / "box.glb")
    assert bpy.ops.radiosity.export_gltf(filepath=path) == {"FINISHED"}
    js, binary = read_glb(path)
    assert "KHR_materials_unlit" in js["extensionsUsed"]
    nodes = gltf_nodes(js, binary)
    assert set(nodes) == set(obs)
    for name, (gp, gc, mats) in nodes.items():
        for m in mats:
            assert "KHR_materials_unlit" in m["extensions"]
            pbr = m.get("pbrMetallicRoughness", {})
            assert "baseColorTexture" not in pbr and pbr.get("baseColorFactor", [1, 1, 1, 1]) == [1, 1, 1, 1]
        acc = [js["accessors"][p["attributes"]["COLOR_0"]] for p in
               js["meshes"][next(n["mesh"] for n in js["nodes"] if n["name"] == name)]["primitives"]]
        assert all(a["componentType"] == 5126 and not a.get("normalized") for a in acc)   # floats
        pos, col = corner_table(obs[name], "Radiosity")
        check_colors_match(gp, gc, pos, col)
    light = nodes["Light"][1]
    assert light.max() > 4.0                                # above 1 survives
    # The .blend is as it was.
    assert sorted(m.name for m in bpy.data.materials) == mats_before
    assert {n: [s.material.name for s in o.material_slots] for n, o in obs.items()} == slots_before
    assert obs["Floor"].data.color_attributes.active_color_name == "Other"

    # Blender's importer reads the same colors back -- into an 8-bit sRGB attribute (its
    # importer always makes BYTE_COLOR): equal within half a step of 8-bit sRGB, values
    # above 1 clipped there (the file holds them).
    from radiosity_addon.core.color import srgb_to_linear
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    bpy.ops.import_scene.gltf(filepath=path)
    imported = {ob.name: ob for ob in bpy.context.scene.objects if ob.type == "MESH"}
    assert set(imported) == set(obs)
    for name, ob in imported.items():
        ca = ob.data.color_attributes
        assert len(ca) >= 1 and ca[ca.render_color_index].name == "Color"
        pos, col = corner_table(ob, "Color")
        gp, gc, _ = nodes[name]
        srgb = np.empty(len(ob.data.color_attributes["Color"].data) * 4, np.float32)
        ob.data.color_attributes["Color"].data.foreach_get("color_srgb", srgb)
        srgb = srgb.reshape(-1, 4)[:, :3].astype(np.float64)
        want = np.clip(gc[:, :3], 0.0, 1.0)
        want_srgb = np.where(want <= 0.0031308, 12.92 * want, 1.055 * want ** (1 / 2.4) - 0.055)
        check_colors_match(pos, srgb, gp, want_srgb, tol=0.5 / 255 + 1e-4)
        assert np.allclose(srgb_to_linear(srgb).max(), min(gc.max(), 1.0), atol=0.01)


def test_light_only_export_keeps_the_base_color_texture(bpy_clean, tmp_path):
    bpy = bpy_clean
    from radiosity_addon.blender.gltf import export_gltf, read_glb
    from test_textured_scenes import textured_room
    floor, wall = textured_room(bpy, n=4)
    bake(bpy, content="LIGHT", rays_per_patch=32, gather_samples=32, direct_samples=8)
    path = str(tmp_path / "room.glb")
    res = export_gltf(path, content="LIGHT")
    assert not res["warnings"], res["warnings"]
    js, binary = read_glb(path)
    nodes = gltf_nodes(js, binary)
    fm = nodes["Floor"][2][0]
    assert "KHR_materials_unlit" in fm["extensions"]
    tex = fm["pbrMetallicRoughness"]["baseColorTexture"]["index"]
    assert js["images"][js["textures"][tex]["source"]]["name"] == "Stripes"
    wm = nodes["Wall"][2][0]["pbrMetallicRoughness"]
    assert wm["baseColorFactor"][:3] == pytest.approx([0.85, 0.6, 0.4])
    for name, ob in (("Floor", floor), ("Wall", wall)):
        pos, col = corner_table(ob, "Radiosity")
        check_colors_match(nodes[name][0], nodes[name][1], pos, col)


def test_16_bit_colors_get_an_exposure_and_name_what_was_clipped(bpy_clean, tmp_path):
    bpy = bpy_clean
    from radiosity_addon.blender.gltf import export_gltf, read_glb
    obs = cornell_box(bpy, n=8, light_strength=40.0)
    bake(bpy, rays_per_patch=32, tolerance=0.05, gather_samples=32, direct_samples=8)
    path = str(tmp_path / "box16.glb")
    res = export_gltf(path, colors="UNORM16")
    js, binary = read_glb(path)
    nodes = gltf_nodes(js, binary)
    accs = [js["accessors"][p["attributes"]["COLOR_0"]] for m in js["meshes"] for p in m["primitives"]]
    assert all(a["componentType"] == 5123 and a["normalized"] for a in accs)
    stops = res["exposure"]
    assert stops < 0
    clipped = [w for w in res["warnings"] if "clipped" in w]
    assert len(clipped) == 1 and "Light" in clipped[0] and "Floor" not in clipped[0], res["warnings"]
    pos, col = corner_table(obs["Floor"], "Radiosity")
    check_colors_match(nodes["Floor"][0], nodes["Floor"][1], pos, np.clip(col * 2 ** stops, 0, 1),
                       tol=1.0 / 65535 + 1e-6)


def test_cli_export_gltf(bpy_clean, tmp_path):
    bpy = bpy_clean
    from radiosity_addon.blender.gltf import read_glb
    src, out = tmp_path / "in.blend", tmp_path / "out.glb"
    cornell_box(bpy, n=3)
    st = bpy.context.scene.radiosity
    st.rays_per_patch, st.tolerance, st.gather_samples, st.direct_samples = 32, 0.05, 32, 8
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    res = subprocess.run([sys.executable, "-m", "radiosity_addon.cli", str(src), "--content", "light",
                          "--export-gltf", str(out), "--quiet"], cwd=REPO, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "exported glTF" in res.stderr
    js, binary = read_glb(str(out))
    assert "KHR_materials_unlit" in js["extensionsUsed"]
    assert all("COLOR_0" in p["attributes"] for m in js["meshes"] for p in m["primitives"])
    res = subprocess.run([sys.executable, "-m", "radiosity_addon.cli", str(src), "--gltf-colors",
                          "8bit", "--export-gltf", str(tmp_path / "x.gltf")], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and ".glb" in res.stderr


def test_light_only_export_keeps_alpha_cutouts(bpy_clean, tmp_path):
    bpy = bpy_clean
    from radiosity_addon.blender.gltf import export_gltf, read_glb
    from test_textured_scenes import leaf_scene
    floor, leaf = leaf_scene(bpy, "mix_transparent", n=4)
    bake(bpy, content="LIGHT", rays_per_patch=32, gather_samples=32, direct_samples=8)
    path = str(tmp_path / "leaf.glb")
    res = export_gltf(path, content="LIGHT")
    assert not res["warnings"], res["warnings"]
    js, binary = read_glb(path)
    nodes = gltf_nodes(js, binary)
    m = nodes["Leaf"][2][0]
    assert m["alphaMode"] == "BLEND" and "KHR_materials_unlit" in m["extensions"]
    tex = m["pbrMetallicRoughness"]["baseColorTexture"]["index"]
    assert js["images"][js["textures"][tex]["source"]]["name"] == "Leaf"
    pos, col = corner_table(leaf, "Radiosity")
    check_colors_match(nodes["Leaf"][0], nodes["Leaf"][1], pos, col)
    res = export_gltf(str(tmp_path / "leaf_full.glb"), content="FULL")
    assert any("alpha" in w and "Leaf" in w for w in res["warnings"])
