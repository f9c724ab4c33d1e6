"""Export: Blender scene -> PatchScene + ExportMap (bpy wheel)."""

import numpy as np
import pytest

from conftest import cornell_box, diffuse, emission, grid_mesh, new_material, planar_uv, principled

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender



def passed_on(base):
    """What a Principled BSDF of ``base`` at its defaults (roughness 0.5, F0 0.04) passes
    on: its base under the specular layer plus the layer's white gloss."""
    from radiosity_addon.core import principled as P
    k, g = P.transport_layer(0.5, 0.04)
    return np.asarray(base, np.float64) * k + g

def _export(bpy, **kw):
    from radiosity_addon.blender.export import export_scene

    dg = bpy.context.evaluated_depsgraph_get()
    return export_scene(dg, view_layer=bpy.context.view_layer, **kw)


def _slice(emap, name):
    o = next(o for o in emap.objects if o.label == name)
    return slice(o.tri_start, o.tri_stop), o


def test_cornell_counts_areas_materials(bpy_clean):
    bpy = bpy_clean
    cornell_box(bpy, n=3)
    scene, emap = _export(bpy)
    assert scene.n_triangles == 6 * 3 * 3 * 2 + 2
    assert len(emap.tri_object) == len(emap.tri_polygon) == len(emap.tri_loops) == scene.n_triangles
    for name in ("Floor", "Left", "Back"):
        s, o = _slice(emap, name)
        assert scene.area[s].sum() == pytest.approx(4.0)
        assert o.write and o.corners == 9 * 4
    s, _ = _slice(emap, "Floor")
    np.testing.assert_allclose(scene.normal[s], np.tile([0, 0, 1.0], (18, 1)), atol=1e-6)
    np.testing.assert_allclose(scene.reflectance[s], passed_on(0.75))          # Principled
    np.testing.assert_allclose(scene.emission[s], 0.0)
    s, _ = _slice(emap, "Left")
    np.testing.assert_allclose(scene.reflectance[s], np.tile([0.75, 0.05, 0.05], (18, 1)))  # Diffuse
    s, _ = _slice(emap, "Light")
    assert scene.area[s].sum() == pytest.approx(0.25)
    np.testing.assert_allclose(scene.emission[s], 8.0)                        # Emission shader
    np.testing.assert_allclose(scene.normal[s], np.tile([0, 0, -1.0], (2, 1)), atol=1e-6)
    assert scene.emits()
    assert emap.warnings == []
    assert emap.emissive_triangles == 2


def test_principled_emission_mix_add_and_viewport_fallback(bpy_clean):
    bpy = bpy_clean
    p = principled(bpy, "Glow", (0.2, 0.4, 0.6), emission=(1.0, 0.5, 0.0), strength=3.0)
    mix = new_material(bpy, "Mix")
    nt = mix.node_tree
    nt.nodes.remove(nt.nodes["Principled BSDF"])
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (0.8, 0.0, 0.0, 1)
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (0.0, 0.0, 1.0, 1)
    e.inputs["Strength"].default_value = 4.0
    m = nt.nodes.new("ShaderNodeMixShader")
    m.inputs["Fac"].default_value = 0.25
    nt.links.new(d.outputs[0], m.inputs[1])
    nt.links.new(e.outputs[0], m.inputs[2])
    add = nt.nodes.new("ShaderNodeAddShader")
    d2 = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d2.inputs["Color"].default_value = (0.0, 0.1, 0.0, 1)
    nt.links.new(m.outputs[0], add.inputs[0])
    nt.links.new(d2.outputs[0], add.inputs[1])
    nt.links.new(add.outputs[0], nt.nodes["Material Output"].inputs["Surface"])
    gloss = new_material(bpy, "Shiny")
    gloss.diffuse_color = (0.1, 0.2, 0.3, 1.0)
    gt = gloss.node_tree
    gt.nodes.remove(gt.nodes["Principled BSDF"])
    g = gt.nodes.new("ShaderNodeBsdfGlossy")
    gt.links.new(g.outputs[0], gt.nodes["Material Output"].inputs["Surface"])
    grid_mesh(bpy, "A", (0, 0, 0), (1, 0, 0), (0, 1, 0), 1, p)
    grid_mesh(bpy, "B", (2, 0, 0), (1, 0, 0), (0, 1, 0), 1, mix)
    grid_mesh(bpy, "C", (4, 0, 0), (1, 0, 0), (0, 1, 0), 1, gloss)
    grid_mesh(bpy, "D", (6, 0, 0), (1, 0, 0), (0, 1, 0), 1, None)       # no material
    scene, emap = _export(bpy)
    s, _ = _slice(emap, "A")
    np.testing.assert_allclose(scene.reflectance[s], passed_on([[0.2, 0.4, 0.6]] * 2), rtol=1e-6)
    np.testing.assert_allclose(scene.emission[s], [[3.0, 1.5, 0.0]] * 2, rtol=1e-6)
    s, _ = _slice(emap, "B")
    np.testing.assert_allclose(scene.reflectance[s], [[0.6, 0.1, 0.0]] * 2, rtol=1e-6)
    np.testing.assert_allclose(scene.emission[s], [[0.0, 0.0, 1.0]] * 2, rtol=1e-6)
    s, _ = _slice(emap, "C")
    np.testing.assert_allclose(scene.reflectance[s], [[0.1, 0.2, 0.3]] * 2, rtol=1e-6)
    s, _ = _slice(emap, "D")
    np.testing.assert_allclose(scene.reflectance[s], 0.8)
    assert emap.warnings == ["materials not understood, using their viewport color: Shiny"]
    # Different materials get different ids (reconstruction keeps their corners apart).
    ids = {emap.materials[scene.material_index[_slice(emap, n)[0]][0]] for n in "ABC"}
    assert ids == {"Glow", "Mix", "Shiny"}


def _textured_plane(bpy, with_uv=True):
    img = bpy.data.images.new("Tex", 2, 2)
    # bottom-left red, bottom-right green, top-left blue, top-right white (sRGB bytes)
    px = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1], [0.5, 0.5, 0.5, 1]], np.float32)
    img.pixels.foreach_set(px.ravel())
    mat = new_material(bpy, "Textured")
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    ob = grid_mesh(bpy, "Plane", (0, 0, 0), (1, 0, 0), (0, 1, 0), 2, mat)
    if with_uv:
        me = ob.data
        uv = me.uv_layers.new(name="UVMap")
        pos = np.array([v.co[:2] for v in me.vertices])
        corner_vert = np.array([lp.vertex_index for lp in me.loops])
        uv.uv.foreach_set("vector", pos[corner_vert].astype(np.float32).ravel())
    return ob


def test_image_texture_read_like_cycles(bpy_clean):
    """Cycles reads an Image Texture bilinearly between texel centers, wrapping (Repeat):
    the baked colors take it at each corner's UV; the light a face reflects takes its
    mean over the face."""
    from radiosity_addon.core.color import srgb_to_linear

    bpy = bpy_clean
    ob = _textured_plane(bpy)
    scene, emap = _export(bpy)
    assert emap.warnings == []
    stored = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0.5]])
    # Every corner's UV is a multiple of 1/2 -- a texel corner of the 2 x 2 image: the
    # bilinear read blends its 4 texels (across the border too) equally, as stored (8-bit
    # sRGB), and turns the result linear, as Cycles does.
    texels = srgb_to_linear(stored.mean(0, keepdims=True))
    # (What the baked colors show of a Principled BSDF is its diffuse part: the base
    # color less its specular layer's share, one factor for all channels.)
    dr = scene.display_reflectance
    assert dr.shape == (8, 3, 3)
    k = dr / texels.mean(0)
    assert 0.9 < k.min() <= k.max() < 1.0 and np.ptp(k) < 1e-6, (k.min(), np.ptp(k))
    # Over a face, its own quadrant's texel weighs most.
    c = scene.centroid
    quadrant = (c[:, 0] > 0.5).astype(int) + 2 * (c[:, 1] > 0.5).astype(int)
    for q in range(3):
        sel = quadrant == q
        assert np.all(np.argmax(scene.reflectance[sel], axis=1) == q)
    assert ob.data.color_attributes.get("Radiosity") is None   # export changes nothing


def test_image_texture_average_without_uv(bpy_clean):
    from radiosity_addon.core.color import srgb_to_linear

    bpy = bpy_clean
    _textured_plane(bpy, with_uv=False)
    scene, _ = _export(bpy)
    mean = srgb_to_linear(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0.5]])).mean(0)
    np.testing.assert_allclose(scene.reflectance, passed_on(np.tile(mean, (8, 1))), atol=2e-3)


def test_color_attribute_tints_reflectance(bpy_clean):
    bpy = bpy_clean
    mat = new_material(bpy, "Painted")
    nt = mat.node_tree
    ca = nt.nodes.new("ShaderNodeVertexColor")
    ca.layer_name = "Paint"
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.blend_type = "MULTIPLY"
    ins = {s.identifier: s for s in mix.inputs}
    ins["Factor_Float"].default_value = 1.0
    ins["A_Color"].default_value = (0.5, 0.5, 0.5, 1)
    nt.links.new(ca.outputs["Color"], ins["B_Color"])
    nt.links.new(mix.outputs[2], nt.nodes["Principled BSDF"].inputs["Base Color"])
    ob = grid_mesh(bpy, "Plane", (0, 0, 0), (1, 0, 0), (0, 1, 0), 2, mat)
    me = ob.data
    attr = me.color_attributes.new("Paint", "FLOAT_COLOR", "CORNER")
    # Paint each face a color given by its index (corners of face f: 4f..4f+3).
    face_cols = np.array([[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1], [1, 1, 0, 1]], np.float32)
    attr.data.foreach_set("color", np.repeat(face_cols, 4, axis=0).ravel())
    scene, emap = _export(bpy)
    expect = passed_on(0.5 * face_cols[emap.tri_polygon, :3])
    np.testing.assert_allclose(scene.reflectance, expect, atol=1e-6)
    # The bake target is never read back as albedo through an unnamed Color Attribute node.
    ca.layer_name = ""
    other = me.color_attributes.new("Radiosity", "FLOAT_COLOR", "CORNER")
    me.color_attributes.render_color_index = me.color_attributes.find("Radiosity")
    other.data.foreach_set("color", np.zeros(16 * 4, np.float32))
    scene, emap = _export(bpy)
    np.testing.assert_allclose(scene.reflectance, expect, atol=1e-6)


def test_instances_modifiers_ngons_and_mirroring(bpy_clean):
    bpy = bpy_clean
    coll = bpy.data.collections.new("Parts")
    bpy.context.scene.collection.children.link(coll)
    part = grid_mesh(bpy, "Part", (0, 0, 0), (1, 0, 0), (0, 1, 0), 1, None, collection=coll)
    bpy.context.view_layer.layer_collection.children["Parts"].exclude = True
    for k, scale in enumerate((1.0, 2.0, -1.0)):
        empty = bpy.data.objects.new(f"Inst{k}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = coll
        empty.location = (10 * k, 0, 0)
        empty.scale = (scale, 1, 1)
        bpy.context.scene.collection.objects.link(empty)
    # A subdivided object (modifier applied in the export, same corner order kept? no:
    # subdivision changes the corner count, so it is exported but not written).
    sub = grid_mesh(bpy, "Sub", (0, 5, 0), (1, 0, 0), (0, 1, 0), 1, None)
    sub.modifiers.new("Subdiv", "SUBSURF").levels = 1
    # An n-gon: a single hexagon face.
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    me = bpy.data.meshes.new("Hex")
    me.from_pydata([(np.cos(a), np.sin(a) + 10, 0) for a in ang], [], [list(range(6))])
    hexo = bpy.data.objects.new("Hex", me)
    bpy.context.scene.collection.objects.link(hexo)
    scene, emap = _export(bpy)
    labels = [o.label for o in emap.objects]
    assert labels.count("Part") == 0   # the source collection is excluded from the view layer
    inst = [o for o in emap.objects if o.instance]
    assert sorted(o.name for o in inst) == ["Inst0", "Inst1", "Inst2"]
    assert all(not o.write for o in inst)
    assert any(w.startswith("instances cast and reflect light but receive no colors") and
               "Inst0, Inst1, Inst2" in w for w in emap.warnings)
    areas = {o.name: scene.area[o.tri_start:o.tri_stop].sum() for o in inst}
    assert areas == pytest.approx({"Inst0": 1.0, "Inst1": 2.0, "Inst2": 1.0})
    for o in inst:   # a mirrored instance still faces +z
        np.testing.assert_allclose(scene.normal[o.tri_start:o.tri_stop, 2], 1.0, atol=1e-6)
    s, o = _slice(emap, "Sub")
    assert o.triangles == 4 * 2 and o.corners == 16 and not o.write
    assert "Sub" in " ".join(emap.warnings) and "corner count" in " ".join(emap.warnings)
    s, o = _slice(emap, "Hex")
    assert o.triangles == 4 and o.write
    assert scene.area[s].sum() == pytest.approx(3 * np.sqrt(3) / 2)
    assert set(emap.tri_polygon[s]) == {0}
    assert sorted(set(emap.tri_loops[s].ravel())) == list(range(6))


def test_exclude_occluder_overrides_and_text(bpy_clean):
    bpy = bpy_clean
    a = grid_mesh(bpy, "Excluded", (0, 0, 0), (1, 0, 0), (0, 1, 0), 1, None)
    b = grid_mesh(bpy, "Blocker", (2, 0, 0), (1, 0, 0), (0, 1, 0), 1, emission(bpy, "E", (1, 1, 1), 5))
    c = grid_mesh(bpy, "Override", (4, 0, 0), (1, 0, 0), (0, 1, 0), 1, None)
    a.radiosity.mode = "EXCLUDE"
    b.radiosity.mode = "OCCLUDER"
    c.radiosity.override_reflectance = True
    c.radiosity.reflectance = (0.1, 0.2, 0.3)
    c.radiosity.override_emission = True
    c.radiosity.emission = (1.0, 0.5, 0.25)
    c.radiosity.emission_strength = 2.0
    txt = bpy.data.objects.new("Text", bpy.data.curves.new("Text", "FONT"))
    txt.data.body = "Hi"
    bpy.context.scene.collection.objects.link(txt)
    scene, emap = _export(bpy)
    labels = [o.label for o in emap.objects]
    assert "Excluded" not in labels
    s, o = _slice(emap, "Blocker")
    assert o.mode == "OCCLUDER" and not o.write
    assert not scene.receives[s].any()
    np.testing.assert_allclose(scene.reflectance[s], 0.0)
    np.testing.assert_allclose(scene.emission[s], 0.0)
    s, o = _slice(emap, "Override")
    assert o.write and scene.receives[s].all()
    np.testing.assert_allclose(scene.reflectance[s], [[0.1, 0.2, 0.3]] * 2, rtol=1e-6)
    np.testing.assert_allclose(scene.emission[s], [[2.0, 1.0, 0.5]] * 2, rtol=1e-6)
    s, o = _slice(emap, "Text")          # curves/text evaluate to meshes: they count
    assert o.triangles > 0 and not o.write and "font" in o.skip_reason


def test_no_meshes_is_an_error(bpy_clean):
    bpy = bpy_clean
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Empty", None))
    with pytest.raises(ValueError, match="no mesh objects"):
        _export(bpy)


def test_geometry_nodes_instances_read_once_per_mesh(bpy_clean, monkeypatch):
    from radiosity_addon.blender import export as ex

    bpy = bpy_clean
    base = grid_mesh(bpy, "Points", (0, 0, 0), (3, 0, 0), (0, 3, 0), 1, None)   # 4 points
    tree = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin = tree.nodes.new("NodeGroupInput")
    gout = tree.nodes.new("NodeGroupOutput")
    cube = tree.nodes.new("GeometryNodeMeshCube")
    inst = tree.nodes.new("GeometryNodeInstanceOnPoints")
    tree.links.new(gin.outputs[0], inst.inputs["Points"])
    tree.links.new(cube.outputs["Mesh"], inst.inputs["Instance"])
    tree.links.new(inst.outputs["Instances"], gout.inputs[0])
    base.modifiers.new("GN", "NODES").node_group = tree
    reads = []
    real = ex._MeshData.__init__

    def counting(self, me):
        reads.append(me.name)
        real(self, me)

    monkeypatch.setattr(ex._MeshData, "__init__", counting)
    scene, emap = _export(bpy)
    inst_entries = [o for o in emap.objects if o.instance]
    assert len(inst_entries) == 4 and all(o.triangles == 12 for o in inst_entries)
    assert len([r for r in reads if r != "Points"]) == 1   # the cube is read once for 4 instances
    assert scene.area.sum() == pytest.approx(4 * 6.0)
    centers = sorted(tuple(np.round(scene.centroid[o.tri_start:o.tri_stop].mean(0), 6))
                     for o in inst_entries)
    assert centers == sorted([(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 3.0, 0.0), (3.0, 3.0, 0.0)])


def test_text_and_metaballs_count_once_and_empty_meshes_are_skipped(bpy_clean):
    """Curves, text and metaballs come back from the depsgraph twice: as themselves and as
    an instance of their own evaluated mesh.  Their faces must count once; a mesh without
    vertices (and a metaball that joined another's family) must not stop the bake."""
    bpy = bpy_clean
    grid_mesh(bpy, "Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 2, None)
    txt = bpy.data.objects.new("Text", bpy.data.curves.new("Text", "FONT"))
    txt.data.body = "Hi"
    bpy.context.scene.collection.objects.link(txt)
    for name, x in (("Mball", 5.0), ("Mball.001", 5.5)):      # one family: one mesh
        mb = bpy.data.metaballs.new(name)
        mb.elements.new().radius = 1.0
        ob = bpy.data.objects.new(name, mb)
        ob.location = (x, 0, 0)
        bpy.context.scene.collection.objects.link(ob)
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Empty", bpy.data.meshes.new("E")))
    scene, emap = _export(bpy)
    dg = bpy.context.evaluated_depsgraph_get()
    ev = txt.evaluated_get(dg).to_mesh()
    ev.calc_loop_triangles()
    n_text = len(ev.loop_triangles)
    txt.evaluated_get(dg).to_mesh_clear()
    texts = [o for o in emap.objects if o.name == "Text"]
    assert len(texts) == 1 and texts[0].triangles == n_text and not texts[0].instance
    assert "font" in texts[0].skip_reason
    assert [o.name for o in emap.objects if o.name.startswith("Mball")] == ["Mball"]
    assert "Empty" not in [o.name for o in emap.objects]
    assert not any("instances" in w for w in emap.warnings)
    assert any(w.startswith("left out, no faces") and "Empty" in w for w in emap.warnings)


def test_what_renders_do_not_show_is_left_out_like_cycles(bpy_clean):
    """Cycles bakes by render visibility: an object or collection disabled in renders, and
    the original child of a vertex instancer, cast no shadow.  One the viewport hides but a
    render shows is left out (the viewport's depsgraph does not have it), with a warning."""
    bpy = bpy_clean
    grid_mesh(bpy, "Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 2, None)
    norender = grid_mesh(bpy, "Cutter", (0, 0, 1), (1, 0, 0), (0, 1, 0), 1, None)
    norender.hide_render = True
    col = bpy.data.collections.new("Helpers")
    bpy.context.scene.collection.children.link(col)
    col.hide_render = True
    grid_mesh(bpy, "InHelpers", (0, 0, 2), (1, 0, 0), (0, 1, 0), 1, None, collection=col)
    hidden = grid_mesh(bpy, "Hidden", (0, 0, 3), (1, 0, 0), (0, 1, 0), 1, None)
    hidden.hide_set(True)
    bpy.data.objects["Floor"].visible_shadow = False      # not followed: said so
    parent = grid_mesh(bpy, "Instancer", (5, 0, 0), (1, 0, 0), (0, 1, 0), 1, None)
    parent.instance_type = "VERTS"
    parent.show_instancer_for_render = False          # renders show only its instances
    child = grid_mesh(bpy, "Child", (5, 0, 1), (0.2, 0, 0), (0, 0.2, 0), 1, None)
    child.parent = parent
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.location = (0, 0, 4)
    lamp.hide_render = True
    bpy.context.scene.collection.objects.link(lamp)
    scene, emap = _export(bpy)
    names = [o.name for o in emap.objects if not o.instance]
    assert names == ["Floor"], names
    inst = [o for o in emap.objects if o.instance]
    assert len(inst) == 4 and all(o.name == "Instancer" for o in inst)
    assert emap.lights == 0
    text = " ".join(emap.warnings)
    assert "renders do not show them" in text
    for name in ("Cutter", "InHelpers", "Lamp"):
        assert name in text
    assert "hidden in the viewport" in text and "Hidden" in text
    assert any(w.startswith("Shadow or Diffuse ray visibility") and w.endswith(": Floor")
               for w in emap.warnings)
    assert "Child" not in text


def test_nan_vertices_name_their_object(bpy_clean):
    bpy = bpy_clean
    grid_mesh(bpy, "Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 2, None)
    bad = grid_mesh(bpy, "Broken", (0, 0, 1), (1, 0, 0), (0, 1, 0), 1, None)
    bad.data.vertices[0].co = (float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError, match="object 'Broken' has 1 vertices at NaN or infinite"):
        _export(bpy)
    bad.radiosity.mode = "EXCLUDE"                  # what the message offers works
    scene, emap = _export(bpy)
    assert [o.name for o in emap.objects] == ["Floor"]


def test_texture_corners_follow_a_mirrored_object(bpy_clean):
    """A mirrored object's triangles are re-wound (normals outward); the texture read at
    each corner must move with its corner."""
    bpy = bpy_clean
    ob = _textured_plane(bpy)
    uv = ob.data.uv_layers["UVMap"].uv
    buf = np.empty(2 * len(uv), np.float32)
    uv.foreach_get("vector", buf)
    uv.foreach_set("vector", 0.8 * buf + 0.05)            # corners between texel centers
    scene, _ = _export(bpy)
    assert np.ptp(scene.display_reflectance[:, :, 0]) > 0.05  # the corners differ
    plain = {tuple(np.round(p, 6)): c for p, c in zip(scene.vertices[scene.triangles].reshape(-1, 3),
                                                      scene.display_reflectance.reshape(-1, 3))}
    ob.scale = (-1, 1, 1)
    bpy.context.view_layer.update()
    scene, _ = _export(bpy)
    assert np.all(scene.normal[:, 2] > 0)
    for p, c in zip(scene.vertices[scene.triangles].reshape(-1, 3), scene.display_reflectance.reshape(-1, 3)):
        q = (round(-p[0], 6) + 0.0, round(p[1], 6), round(p[2], 6))
        np.testing.assert_allclose(c, plain[q], atol=1e-9)


def test_textured_roughness_sets_the_gloss_passed_on(bpy_clean):
    """A texture into Roughness (glTF's metallic-roughness map through Separate Color)
    sets what the material passes on per face: base x GLOSS_KEEP + GLOSS at that
    roughness, read through the textured ("PRINCIPLED", "gloss") source."""
    from radiosity_addon.core import principled as P

    bpy = bpy_clean
    img = bpy.data.images.new("MR", 2, 2, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"              # (before the pixels: it regenerates them)
    rough = np.array([0.1, 0.9, 0.1, 0.9])                    # per texel: left 0.1, right 0.9
    px = np.zeros((4, 4), np.float32)
    px[:, 1], px[:, 3] = rough, 1.0
    img.pixels.foreach_set(px.ravel())
    mat = new_material(bpy, "MetalRough")
    nt = mat.node_tree
    p = nt.nodes["Principled BSDF"]
    p.inputs["Base Color"].default_value = (0.02, 0.02, 0.02, 1.0)   # dark: the gloss is most of it
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Closest"
    sep = nt.nodes.new("ShaderNodeSeparateColor")
    nt.links.new(tex.outputs["Color"], sep.inputs[0])
    nt.links.new(sep.outputs["Green"], p.inputs["Roughness"])
    planar_uv(grid_mesh(bpy, "Plane", (0, 0, 0), (1, 0, 0), (0, 1, 0), 4, mat), lo=0.0, size=1.0)
    scene, _ = _export(bpy)
    left, right = scene.centroid[:, 0] < 0.25, scene.centroid[:, 0] > 0.75   # faces within one texel
    for sel, r in ((left, 0.1), (right, 0.9)):
        k, g = P.transport_layer(r, 0.04)
        np.testing.assert_allclose(scene.reflectance[sel], 0.02 * k + g, atol=1e-3)
    assert scene.reflectance[left].mean() > scene.reflectance[right].mean() + 0.01   # smoother: more gloss
