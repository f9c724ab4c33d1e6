"""Textured scenes (issue 14): light-only bakes, textured material inputs, alpha
cut-outs, against Cycles' own bake (tests/cycles_ref.py).

Errors are noise-corrected: with two Cycles bakes R1, R2 of different seeds,
sqrt(mean((X - R1)(X - R2))) / mean(R) estimates the add-on's own error without the
reference's noise.
"""

import numpy as np
import pytest

from conftest import color_array, diffuse, grid_mesh, new_material, planar_uv, principled

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from cycles_ref import cycles_bake  # noqa: E402

LIGHT_PASS = dict(bake_type="DIFFUSE", pass_filter={"DIRECT", "INDIRECT"})


def corrected_error(x, r1, r2):
    """sqrt(mean((x - r1)(x - r2))) / mean(r): the error of x without the reference noise."""
    m = float(np.mean((x - r1) * (x - r2)))
    return float(np.sqrt(max(m, 0.0)) / np.mean(0.5 * (r1 + r2)))


def cycles_pair(bpy, objects, samples, **kw):
    a = cycles_bake(bpy, objects, samples=samples, seed=1, **kw)
    b = cycles_bake(bpy, objects, samples=samples, seed=2, **kw)
    return (np.concatenate([a[o.name] for o in objects]),
            np.concatenate([b[o.name] for o in objects]))


def addon(bpy, objects, **kw):
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    kw.setdefault("domain", "POINT")
    kw.setdefault("show_in_viewport", False)
    st = BakeSettings.from_scene(bpy.context.scene, **kw)
    report = bake(bpy.context.scene, settings=st)
    return np.concatenate([color_array(o.data, st.attribute_name)[:, :3] for o in objects]
                          ).astype(np.float64), report


def image(bpy, name, rgba):
    h, w = rgba.shape[:2]
    img = bpy.data.images.new(name, w, h, alpha=rgba.shape[2] == 4)
    img.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).ravel())
    img.pack()
    return img


def stripes(bpy, n=16):
    c = (np.arange(n) + 0.5) / n
    U, V = np.meshgrid(c, c, indexing="xy")
    pix = np.ones((n, n, 4))
    pix[..., 0] = 0.1 + 0.85 * U
    pix[..., 1] = 0.1 + 0.3 * (np.sin(6 * np.pi * V) > 0)
    pix[..., 2] = 0.9 - 0.8 * V
    return image(bpy, "Stripes", pix)


def textured_material(bpy, img, bsdf="ShaderNodeBsdfDiffuse"):
    mat = new_material(bpy, "Textured")
    nt = mat.node_tree
    nt.nodes.remove(nt.nodes["Principled BSDF"])
    b = nt.nodes.new(bsdf)
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], b.inputs["Color" if "Diffuse" in bsdf else "Base Color"])
    nt.links.new(b.outputs[0], nt.nodes["Material Output"].inputs["Surface"])
    return mat


def add_light(bpy, kind, loc, **props):
    ld = bpy.data.lights.new("Lamp", kind)
    for k, v in props.items():
        setattr(ld, k, v)
    ob = bpy.data.objects.new("Lamp", ld)
    ob.location = loc
    bpy.context.scene.collection.objects.link(ob)
    return ob


def sky_world(bpy, color):
    """A World of one ``color`` (the sky), and the view layer updated."""
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (*color, 1.0)
    bpy.context.view_layer.update()
    return world


def textured_room(bpy, n=12):
    """A stripe-textured floor, a white wall and a glowing panel (its light only goes
    into a light-only bake as light arriving), under an area light."""
    floor = grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), n, textured_material(bpy, stripes(bpy)))
    planar_uv(floor)
    wall = grid_mesh(bpy, "Wall", (-1, 1, 0), (2, 0, 0), (0, 0, 1.5), n, diffuse(bpy, "W", (0.85, 0.6, 0.4)))
    from conftest import emission
    grid_mesh(bpy, "Panel", (0.6, -0.9, 0.9), (0, 0.3, 0), (0.3, 0, 0), 1, emission(bpy, "Glow", (1, 1, 1), 3.0))
    add_light(bpy, "AREA", (0, -0.3, 1.2), energy=60.0, shape="SQUARE", size=0.5)
    bpy.context.view_layer.update()
    return floor, wall


# ---------------------------------------------------------------- light only
def test_light_only_matches_cycles_diffuse_bake_without_color(bpy_clean):
    """Content = Light Only against Cycles' Diffuse bake with Color off (direct +
    indirect), per vertex on a textured floor and a colored wall."""
    bpy = bpy_clean
    floor, wall = textured_room(bpy)
    r1, r2 = cycles_pair(bpy, [floor, wall], 256, **LIGHT_PASS)
    x, _ = addon(bpy, [floor, wall], content="LIGHT")
    full, _ = addon(bpy, [floor, wall], content="FULL")
    err = corrected_error(x, r1, r2)
    ratio = x.mean() / (0.5 * (r1 + r2)).mean()
    print(f"\n[light only] noise-corrected relative error {err:.4f}, add-on/Cycles {ratio:.4f}; "
          f"full/light mean {full.mean() / x.mean():.3f}")
    assert err < 0.03 and abs(ratio - 1) < 0.02, (err, ratio)
    # The full bake is darker (albedo < 1): light only is not the full colors.
    assert full.mean() < 0.8 * x.mean()


def test_full_is_albedo_times_light_only_per_corner(bpy_clean):
    """On diffuse surfaces Full = albedo (the texture at each corner) x Light Only -- within
    the gather's noise: a light-only bake spends its gather rays by the light it shows (every
    surface white), a full one by the colors (dark textures need fewer), so the two draw
    different rays (before, they were the same bake to 1e-4; now 0.8 % apart at the most,
    the means 0.003 %)."""
    bpy = bpy_clean
    floor, wall = textured_room(bpy, n=6)
    kw = dict(domain="CORNER", rays_per_patch=64, gather_samples=64, direct_samples=16)
    light, _ = addon(bpy, [floor], content="LIGHT", **kw)
    full, _ = addon(bpy, [floor], content="FULL", **kw)
    from radiosity_addon.blender.export import export_scene
    ps, emap = export_scene(bpy.context.evaluated_depsgraph_get(), view_layer=bpy.context.view_layer)
    o = next(o for o in emap.objects if o.name == "Floor")
    s = slice(o.tri_start, o.tri_stop)
    rho = np.zeros((o.corners, 3))
    rho[emap.tri_loops[s].ravel()] = ps.display_reflectance[s].reshape(-1, 3)
    assert np.ptp(rho[:, 0]) > 0.5                                     # textured
    np.testing.assert_allclose(full, rho * light, rtol=0.06, atol=1e-3)
    assert abs(full.mean() / (rho * light).mean() - 1) < 0.01


def test_light_only_preview_multiplies_base_color_by_the_bake(bpy_clean):
    bpy = bpy_clean
    floor, wall = textured_room(bpy, n=4)
    st = bpy.context.scene.radiosity
    st.content = "LIGHT"
    with bpy.context.temp_override(selected_objects=[floor, wall], active_object=floor):
        bpy.ops.radiosity.preview_material(action="ADD")
    nt = floor.active_material.node_tree
    out = nt.get_output_node("ALL")
    assert out.name.startswith("Radiosity Preview")
    emit = out.inputs["Surface"].links[0].from_node
    mix = emit.inputs["Color"].links[0].from_node
    assert mix.bl_idname == "ShaderNodeMix" and mix.blend_type == "MULTIPLY"
    a = next(s for s in mix.inputs if s.identifier == "A_Color")
    b = next(s for s in mix.inputs if s.identifier == "B_Color")
    assert a.links[0].from_node.bl_idname == "ShaderNodeTexImage"     # the texture
    assert b.links[0].from_node.layer_name == st.attribute_name        # times the bake
    # The unlinked base color of the wall's Diffuse BSDF is copied.
    wmix = [n for n in wall.active_material.node_tree.nodes if n.bl_idname == "ShaderNodeMix"][0]
    wa = next(s for s in wmix.inputs if s.identifier == "A_Color")
    assert tuple(wa.default_value)[:3] == pytest.approx((0.85, 0.6, 0.4))
    # A glowing material keeps its glow beside the light it receives.
    glow = bpy.data.materials["Glow"].node_tree
    add = glow.get_output_node("ALL").inputs["Surface"].links[0].from_node
    assert add.bl_idname == "ShaderNodeAddShader"
    own = add.inputs[1].links[0].from_node
    assert own.inputs["Strength"].default_value == pytest.approx(3.0)
    # A bake reads the material under the preview, not the preview itself.
    x, _ = addon(bpy, [floor], content="FULL", rays_per_patch=32, gather_samples=32, direct_samples=8)
    assert x[:, 0].std() > 0.05
    panel = bpy.data.objects["Panel"]
    x_emit, _ = addon(bpy, [panel], content="FULL", rays_per_patch=32, gather_samples=32, direct_samples=8)
    assert x_emit.min() > 2.9                       # still glows: the preview is not read
    with bpy.context.temp_override(selected_objects=[floor, wall], active_object=floor):
        bpy.ops.radiosity.preview_material(action="REMOVE")
    assert not any(n.name.startswith("Radiosity Preview") for n in nt.nodes)
    assert not any(n.name.startswith("Radiosity Preview") for n in glow.nodes)


def test_cli_content_option():
    from radiosity_addon import cli
    p = cli.build_parser()
    assert cli.settings_overrides(p.parse_args(["x.blend", "--content", "light"]), {})["content"] == "LIGHT"
    assert cli.settings_overrides(p.parse_args(["x.blend", "--content", "full"]), {})["content"] == "FULL"
    assert "content" not in cli.settings_overrides(p.parse_args(["x.blend"]), {})


# ---------------------------------------------------------------- textured material inputs
def data_image(bpy, name, rgba):
    img = image(bpy, name, rgba)
    img.colorspace_settings.name = "Non-Color"
    return img


def metal_rough_material(bpy, variant):
    """A Principled BSDF whose inputs are driven by textures, as glTF's importer builds them
    (metallicRoughness texture -> Separate Color: Green -> Roughness (x factor), Blue ->
    Metallic), or a grey map into Specular IOR Level and its alpha into Coat Weight."""
    n = 8
    c = (np.arange(n) + 0.5) / n
    U, V = np.meshgrid(c, c, indexing="xy")
    mat = new_material(bpy, "MetalRough")
    nt = mat.node_tree
    p = nt.nodes["Principled BSDF"]
    p.inputs["Base Color"].default_value = (0.8, 0.6, 0.4, 1.0)
    tex = nt.nodes.new("ShaderNodeTexImage")
    uvn = nt.nodes.new("ShaderNodeUVMap")
    uvn.uv_map = "UVMap"
    nt.links.new(uvn.outputs["UV"], tex.inputs["Vector"])
    pix = np.ones((n, n, 4))
    if variant == "gltf":
        pix[..., 0] = 0.0
        pix[..., 1] = 0.1 + 0.8 * V                              # roughness
        pix[..., 2] = (np.floor(U * n / 2) % 2 == 0) * 1.0       # metallic stripes
        tex.image = data_image(bpy, "MR", pix)
        sep = nt.nodes.new("ShaderNodeSeparateColor")
        nt.links.new(tex.outputs["Color"], sep.inputs[0])
        nt.links.new(sep.outputs["Blue"], p.inputs["Metallic"])
        mul = nt.nodes.new("ShaderNodeMath")
        mul.operation = "MULTIPLY"
        mul.inputs[1].default_value = 0.9
        nt.links.new(sep.outputs["Green"], mul.inputs[0])
        nt.links.new(mul.outputs[0], p.inputs["Roughness"])
    else:
        pix[..., :3] = (0.2 + 0.8 * U)[..., None]                 # specular level 0.2..1
        pix[..., 3] = (np.floor(V * n / 2) % 2 == 0) * 0.8        # coat 0 / 0.8
        tex.image = data_image(bpy, "SpecCoat", pix)
        p.inputs["Roughness"].default_value = 0.2
        p.inputs["IOR"].default_value = 2.0
        nt.links.new(tex.outputs["Color"], p.inputs["Specular IOR Level"])
        nt.links.new(tex.outputs["Alpha"], p.inputs["Coat Weight"])
        tr = nt.nodes.new("ShaderNodeMath")
        tr.operation = "MULTIPLY"
        tr.inputs[1].default_value = 0.5
        nt.links.new(tex.outputs["Alpha"], tr.inputs[0])
        nt.links.new(tr.outputs[0], p.inputs["Transmission Weight"])
    return mat


@pytest.mark.parametrize("variant", ["gltf", "spec_coat_transmission"])
def test_textured_principled_inputs_match_cycles(bpy_clean, variant):
    """Metallic / Roughness (glTF's split through Separate Color) or Specular IOR Level,
    Coat and Transmission driven by textures: read per corner, as Cycles bakes them."""
    bpy = bpy_clean
    plane = grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 16, metal_rough_material(bpy, variant))
    planar_uv(plane)
    ld = add_light(bpy, "SUN", (0, 0, 2), energy=3.0)
    ld.rotation_euler = (0.5, 0.2, 0.0)
    bpy.context.view_layer.update()
    r1, r2 = cycles_pair(bpy, [plane], 64)
    x, report = addon(bpy, [plane])
    err = corrected_error(x, r1, r2)
    ratio = x.mean() / (0.5 * (r1 + r2)).mean()
    print(f"\n[{variant}] noise-corrected relative error {err:.4f}, add-on/Cycles {ratio:.4f}, "
          f"min/max {x.min():.3f}/{x.max():.3f}")
    assert err < 0.02 and abs(ratio - 1) < 0.01, (err, ratio)
    assert not any("not read" in w or "does not read" in w for w in report.warnings), report.warnings


def test_unread_texture_inputs_are_named_in_a_warning(bpy_clean):
    bpy = bpy_clean
    mat = new_material(bpy, "Bumpy")
    nt = mat.node_tree
    p = nt.nodes["Principled BSDF"]
    noise = nt.nodes.new("ShaderNodeTexNoise")
    nt.links.new(noise.outputs["Fac"], p.inputs["Roughness"])
    bump = nt.nodes.new("ShaderNodeBump")
    nt.links.new(bump.outputs["Normal"], p.inputs["Normal"])
    grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 2, mat)
    add_light(bpy, "SUN", (0, 0, 2), energy=3.0)
    from radiosity_addon.blender.export import export_scene
    _, emap = export_scene(bpy.context.evaluated_depsgraph_get(), view_layer=bpy.context.view_layer)
    w = [m for m in emap.warnings if "does not read" in m]
    assert len(w) == 1 and "'Bumpy'" in w[0] and "Roughness" in w[0] and "Normal" in w[0], emap.warnings


# ---------------------------------------------------------------- alpha cut-outs
def leaf_material(bpy, pattern):
    """A leaf-like cut-out: an RGBA image, opaque where the leaf is, with round holes and
    a half-transparent band; through a Principled BSDF's Alpha or mixed with a
    Transparent BSDF."""
    n = 32
    c = (np.arange(n) + 0.5) / n
    U, V = np.meshgrid(c, c, indexing="xy")
    pix = np.ones((n, n, 4))
    pix[..., 0], pix[..., 1], pix[..., 2] = 0.2, 0.5, 0.1
    leaf = ((U - 0.5) / 0.48) ** 2 + ((V - 0.5) / 0.3) ** 2 < 1.0        # an ellipse
    holes = ((U - 0.3) ** 2 + (V - 0.5) ** 2 < 0.1 ** 2) | ((U - 0.7) ** 2 + (V - 0.45) ** 2 < 0.07 ** 2)
    alpha = np.where(leaf & ~holes, 1.0, 0.0)
    alpha[(np.abs(U - 0.5) < 0.06) & leaf] = 0.5                           # a half-transparent vein
    pix[..., 3] = alpha
    img = image(bpy, "Leaf", pix)
    mat = new_material(bpy, "Leaf")
    nt = mat.node_tree
    out = nt.nodes["Material Output"]
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    p = nt.nodes["Principled BSDF"]
    nt.links.new(tex.outputs["Color"], p.inputs["Base Color"])
    if pattern == "principled":
        nt.links.new(tex.outputs["Alpha"], p.inputs["Alpha"])
    elif pattern == "gltf_mask":
        # The glTF importer's alphaMode MASK: Alpha = 1 - (alpha < cutoff).
        lt = nt.nodes.new("ShaderNodeMath")
        lt.operation = "LESS_THAN"
        lt.inputs[1].default_value = 0.5
        sub = nt.nodes.new("ShaderNodeMath")
        sub.operation = "SUBTRACT"
        sub.inputs[0].default_value = 1.0
        nt.links.new(tex.outputs["Alpha"], lt.inputs[0])
        nt.links.new(lt.outputs[0], sub.inputs[1])
        nt.links.new(sub.outputs[0], p.inputs["Alpha"])
    else:
        nt.nodes.remove(p)
        d = nt.nodes.new("ShaderNodeBsdfDiffuse")
        nt.links.new(tex.outputs["Color"], d.inputs["Color"])
        tr = nt.nodes.new("ShaderNodeBsdfTransparent")
        mix = nt.nodes.new("ShaderNodeMixShader")
        nt.links.new(tex.outputs["Alpha"], mix.inputs["Fac"])
        nt.links.new(tr.outputs[0], mix.inputs[1])
        nt.links.new(d.outputs[0], mix.inputs[2])
        nt.links.new(mix.outputs[0], out.inputs["Surface"])
    return mat


def leaf_scene(bpy, pattern, n=24):
    floor = grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), n, diffuse(bpy, "F", (0.8, 0.8, 0.8)))
    leaf = grid_mesh(bpy, "Leaf", (-0.6, -0.6, 0.6), (1.2, 0, 0), (0, 1.2, 0), 1, leaf_material(bpy, pattern))
    planar_uv(leaf, lo=-0.6, size=1.2)
    sun = add_light(bpy, "SUN", (0, 0, 3), energy=3.0)
    sun.rotation_euler = (0.25, 0.15, 0.0)
    sky_world(bpy, (0.1, 0.12, 0.15))
    return floor, leaf


@pytest.mark.parametrize("pattern", ["principled", "mix_transparent", "gltf_mask"])
def test_alpha_cutout_leaf_casts_a_patterned_shadow_like_cycles(bpy_clean, pattern):
    """A leaf-like alpha-textured quad over a fine floor grid, per floor vertex against
    Cycles: light passes the holes, half of it the half-transparent vein (the glTF
    importer's mask, Alpha = 1 - (alpha < 0.5), makes the vein opaque: Sponza's foliage
    and chains)."""
    bpy = bpy_clean
    floor, leaf = leaf_scene(bpy, pattern)
    r1, r2 = cycles_pair(bpy, [floor], 128)
    x, report = addon(bpy, [floor])
    err = corrected_error(x, r1, r2)
    ratio = x.mean() / (0.5 * (r1 + r2)).mean()
    ref = 0.5 * (r1 + r2)
    shadow = ref.mean(axis=1) < 0.5 * ref.mean(axis=1).max()
    print(f"\n[alpha {pattern}] noise-corrected relative error {err:.4f}, add-on/Cycles {ratio:.4f}, "
          f"shadowed vertices {shadow.sum()} / {len(shadow)}")
    assert err < 0.03 and abs(ratio - 1) < 0.01, (err, ratio)
    # The shadow is patterned (holes and the vein let light through), not the quad's.
    assert 0 < shadow.sum() < 0.5 * len(shadow)


def test_fully_transparent_cutout_is_as_if_absent_for_bounced_light(bpy_clean):
    """A quad whose alpha is 0 everywhere inside a closed, lamp-lit box: the light the
    walls bounce and the lamp's shadows pass it, and it reflects nothing -- the box's
    colors are those of the box without it (within the bakes' noise)."""
    bpy = bpy_clean
    from conftest import cornell_box
    obs = cornell_box(bpy, n=6)
    kw = dict(rays_per_patch=256, tolerance=0.005, gather_samples=128, direct_samples=32)
    receivers = [obs[n] for n in ("Floor", "Left", "Back", "Ceiling")]
    without, _ = addon(bpy, receivers, **kw)
    other_seed, _ = addon(bpy, receivers, seed=1, **kw)
    noise = np.sqrt(np.mean((other_seed - without) ** 2)) / without.mean()
    pix = np.ones((4, 4, 4))
    pix[..., 3] = 0.0
    mat = new_material(bpy, "Invisible")
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = image(bpy, "Clear", pix)
    nt.links.new(tex.outputs["Alpha"], nt.nodes["Principled BSDF"].inputs["Alpha"])
    nt.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.9, 0.9, 0.9, 1.0)
    q = grid_mesh(bpy, "Sheet", (-0.8, -0.8, 1.2), (1.6, 0, 0), (0, 1.6, 0), 2, mat)
    planar_uv(q, lo=-0.8, size=1.6)
    bpy.context.view_layer.update()
    with_sheet, _ = addon(bpy, receivers, **kw)
    with_other, _ = addon(bpy, receivers, seed=1, **kw)
    diff = np.sqrt(np.mean((with_sheet - without) ** 2)) / without.mean()
    # The means of two seeds each: one seed's mean moves by up to 1 % with the sample set.
    ratio = (with_sheet.mean() + with_other.mean()) / (without.mean() + other_seed.mean())
    print(f"\n[transparent sheet] relative RMS difference {diff:.4f} (two seeds without it: "
          f"{noise:.4f}), mean ratio {ratio:.4f}")
    assert diff < 1.3 * noise and abs(ratio - 1) < 0.01, (diff, noise, ratio)


def test_alpha_cutout_in_a_closed_box_matches_cycles_bounced_light(bpy_clean):
    """The leaf cut-out hung under the lamp of a closed box: its patterned shadow and the
    light the walls bounce through its holes, per vertex on every wall against Cycles."""
    bpy = bpy_clean
    from conftest import cornell_box
    obs = cornell_box(bpy, n=8)
    # An area lamp instead of the glowing panel a hair under the ceiling (whose hot spot
    # on the coarse ceiling is a known limitation, not what this test is about).
    bpy.data.objects.remove(obs.pop("Light"))
    add_light(bpy, "AREA", (0, 0, 1.9), energy=60.0, shape="SQUARE", size=0.5)
    leaf = grid_mesh(bpy, "Leaf", (-0.6, -0.6, 1.4), (1.2, 0, 0), (0, 1.2, 0), 1,
                     leaf_material(bpy, "principled"))
    planar_uv(leaf, lo=-0.6, size=1.2)
    bpy.context.view_layer.update()
    walls = [obs[n] for n in ("Floor", "Ceiling", "Left", "Right", "Back")]
    r1, r2 = cycles_pair(bpy, walls, 256)
    x, _ = addon(bpy, walls)
    err = corrected_error(x, r1, r2)
    ratio = x.mean() / (0.5 * (r1 + r2)).mean()
    print(f"\n[alpha in a box] noise-corrected relative error {err:.4f}, add-on/Cycles {ratio:.4f}")
    assert err < 0.04 and abs(ratio - 1) < 0.02, (err, ratio)


def gloss_room(bpy, base, roughness):
    """A 4 x 4 x 3 m room (inward faces, 12 x 12 quads a side) with a window a sun
    shines through onto the floor, a 1 m block standing in the light's way, under a blue
    world; every surface a Principled BSDF of grey ``base`` at the default specular
    layer (IOR 1.5, Specular IOR Level 0.5) -- most of the room lit only by bounced light."""
    import bmesh

    mat = new_material(bpy, "Plaster")
    p = mat.node_tree.nodes["Principled BSDF"]
    p.inputs["Base Color"].default_value = (base, base, base, 1.0)
    p.inputs["Roughness"].default_value = roughness
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    bmesh.ops.scale(bm, vec=(4, 4, 3), verts=bm.verts)
    bmesh.ops.translate(bm, vec=(0, 0, 1.5), verts=bm.verts)
    bmesh.ops.reverse_faces(bm, faces=bm.faces)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges, cuts=11, use_grid_fill=True)
    window = [f for f in bm.faces if abs(f.calc_center_median().x - 2) < 1e-6
              and abs(f.calc_center_median().y) < 1.0 and 0.9 < f.calc_center_median().z < 2.3]
    bmesh.ops.delete(bm, geom=window, context="FACES")
    me = bpy.data.meshes.new("Room")
    bm.to_mesh(me)
    bm.free()
    room = bpy.data.objects.new("Room", me)
    bpy.context.scene.collection.objects.link(room)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    bmesh.ops.translate(bm, vec=(-0.5, 0.3, 0.5), verts=bm.verts)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges, cuts=7, use_grid_fill=True)
    bmesh.ops.delete(bm, geom=[f for f in bm.faces if f.normal.z < -0.9], context="FACES")   # stands on the floor
    me = bpy.data.meshes.new("Block")
    bm.to_mesh(me)
    bm.free()
    block = bpy.data.objects.new("Block", me)
    bpy.context.scene.collection.objects.link(block)
    for ob in (room, block):
        ob.data.materials.append(mat)
    sun = add_light(bpy, "SUN", (0, 0, 5), energy=5.0, angle=0.01)
    sun.rotation_euler = (0.0, np.radians(60), 0.0)          # through the window, 30 deg up
    sky_world(bpy, (0.3, 0.35, 0.45))
    return [room, block]


def test_dark_principled_room_passes_on_its_gloss_like_cycles(bpy_clean):
    """A Principled BSDF passes on its specular layer's reflection as well as its base
    color (Cycles' path tracer carries both; core.principled.GLOSS): in a sunlit room
    of base 0.3, the walls lit only by bounced light got 0.92 of Cycles' light when the
    add-on passed on the base color alone (error 4.4 %)."""
    bpy = bpy_clean
    objects = gloss_room(bpy, 0.3, 0.8)
    r1, r2 = cycles_pair(bpy, objects, 512, **LIGHT_PASS)
    x, _ = addon(bpy, objects, content="LIGHT")
    r = 0.5 * (r1 + r2)
    err = corrected_error(x, r1, r2)
    bounced = r.mean(axis=1) < 0.3 * r.mean()               # no direct sun, little sky
    ratio = x[bounced].mean() / r[bounced].mean()
    print(f"\n[gloss room] noise-corrected relative error {err:.4f}, add-on/Cycles {x.mean() / r.mean():.4f}, "
          f"bounced-light vertices ({bounced.sum()}) {ratio:.4f}")
    assert bounced.sum() > 300
    assert abs(ratio - 1) < 0.04 and err < 0.035, (ratio, err)


def wall_on_a_sunlit_glossy_floor(bpy, base=0.15, roughness=0.5):
    """A 6 m Principled floor (12 x 12 quads) and a white diffuse wall (2.4 x 1.2 m, 8 x
    8 quads) standing on it, under a sun straight overhead and no sky: the wall gets no
    direct light, only what the floor reflects toward it (a courtyard's walls)."""
    fm = principled(bpy, "F", (base, base, base))
    fm.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = roughness
    grid_mesh(bpy, "Floor", (-3, -3, 0), (6, 0, 0), (0, 6, 0), 12, fm)
    wall = grid_mesh(bpy, "Wall", (-1.2, 0.0, 0), (2.4, 0, 0), (0, 0, 1.2), 8,
                     diffuse(bpy, "W", (0.8, 0.8, 0.8)))                     # faces -y
    add_light(bpy, "SUN", (0, 0, 3), energy=3.0, angle=0.0)                  # travels -z
    bpy.context.view_layer.update()
    return wall


def test_a_sunlit_glossy_floor_sends_its_gloss_up_not_onto_the_wall_beside_it(bpy_clean):
    """A Principled floor's specular layer reflects the sun toward the mirror direction
    (straight up, into the open sky), not evenly: the wall standing on it sees little of
    it.  Passed on as diffuse light, the floor's gloss (a fifth of what a base-0.15 floor
    passes on) lit the wall 15 % too bright (error 15.7 %; roughness 0.3 on base 0.35:
    9 %, roughness 0.65: 6 %).  Now the suns' gloss goes along the GGX lobe (core.gloss),
    widened as Cycles' Filter Glossy widens it: 1.001 of Cycles, error 3.6 %."""
    bpy = bpy_clean
    wall = wall_on_a_sunlit_glossy_floor(bpy)
    r1, r2 = cycles_pair(bpy, [wall], 256, **LIGHT_PASS)
    x, _ = addon(bpy, [wall], content="LIGHT")
    r = 0.5 * (r1 + r2)
    err = corrected_error(x, r1, r2)
    ratio = x.mean() / r.mean()
    print(f"\n[glossy floor] wall {err:.4f}, add-on/Cycles {ratio:.4f}")
    assert abs(ratio - 1) < 0.05 and err < 0.06, (ratio, err)


def disc_image(bpy, clear=1.0, size=32):
    """A cut-out's texture: a dark green disc (alpha 1) on a background of color
    ``clear`` with alpha 0 (foliage textures' clear background is often white)."""
    c = (np.arange(size) + 0.5) / size
    U, V = np.meshgrid(c, c, indexing="xy")
    pix = np.ones((size, size, 4))
    pix[..., :3] = clear
    disc = ((U - 0.5) / 0.45) ** 2 + ((V - 0.5) / 0.45) ** 2 < 1.0
    pix[disc, :3] = (0.05, 0.25, 0.03)
    pix[..., 3] = disc
    return image(bpy, "Disc", pix)


def test_a_cut_out_s_clear_texels_reflect_nothing_whatever_their_color(bpy_clean):
    """A sunlit 1 m leaf quad (a disc cut out of a texture whose clear background is
    white) lying 0.3 m over a dark floor, a white wall standing beside it.  Cycles reads a
    straight-alpha image as black where its alpha is 0, and its rays meet only the disc.
    The add-on's leaf reflected the mean of its texture over the whole quad, white
    background included, and its bright-face shots left from the clear part as well: the
    wall baked 3.67x Cycles.  Now the clear texels read black, a cut-out's faces reflect
    the mean over the part of them that is there, and the shots carry the alpha under
    their origin: 0.98, the same as with a dark background."""
    bpy = bpy_clean
    mat = new_material(bpy, "Leaf")
    nt = mat.node_tree
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = disc_image(bpy)
    p = nt.nodes["Principled BSDF"]
    nt.links.new(tex.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(tex.outputs["Alpha"], p.inputs["Alpha"])
    grid_mesh(bpy, "Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 8, diffuse(bpy, "F", (0.02, 0.02, 0.02)))
    leaf = grid_mesh(bpy, "Leaf", (-0.5, -0.5, 0.3), (1, 0, 0), (0, 1, 0), 4, mat)
    planar_uv(leaf, lo=-0.5, size=1.0)
    wall = grid_mesh(bpy, "Wall", (-1, 0.55, 0.3), (2, 0, 0), (0, 0, 1), 8,
                     diffuse(bpy, "W", (0.8, 0.8, 0.8)))                     # faces -y
    add_light(bpy, "SUN", (0, 0, 3), energy=3.0, angle=0.0)
    bpy.context.view_layer.update()
    r1, r2 = cycles_pair(bpy, [wall], 256, **LIGHT_PASS)
    x, _ = addon(bpy, [wall], content="LIGHT")
    ratio = x.mean() / (0.5 * (r1 + r2)).mean()
    print(f"\n[white clear texels] wall add-on/Cycles {ratio:.4f}")
    assert abs(ratio - 1) < 0.06, ratio


def test_a_straight_alpha_image_reads_black_where_it_is_clear_as_in_cycles(bpy_clean):
    """The colors a bake shows from an image whose alpha is not used: Cycles associates
    a straight alpha with a color image before reading (the clear texels' color is black;
    measured: a quad's clear white corners bake 0), but not a Channel Packed one or a
    Non-Color data image (they bake 1: textured_principled_inputs' specular map)."""
    from radiosity_addon.blender.export import export_scene

    bpy = bpy_clean
    img = disc_image(bpy)
    mat = textured_material(bpy, img)                       # Diffuse BSDF, Color only
    quad = grid_mesh(bpy, "Quad", (-0.5, -0.5, 0), (1, 0, 0), (0, 1, 0), 4, mat)
    planar_uv(quad, lo=-0.5, size=1.0)
    add_light(bpy, "SUN", (0, 0, 3), energy=3.0)
    got = {}
    for mode in ("STRAIGHT", "CHANNEL_PACKED", "DATA"):
        if mode == "DATA":
            img.alpha_mode = "STRAIGHT"
            img.colorspace_settings.name = "Non-Color"
        else:
            img.alpha_mode = mode
        bpy.context.view_layer.update()
        scene, _ = export_scene(bpy.context.evaluated_depsgraph_get())
        shown = np.asarray(scene.display_reflectance).reshape(-1, 3, 3)
        got[mode] = float(shown[:, :, 0].max()), float(scene.reflectance[:, 0].max())
    assert got["STRAIGHT"][0] < 0.1 and got["STRAIGHT"][1] < 0.3, got       # (the disc's 0.05)
    assert got["CHANNEL_PACKED"][0] > 0.9 and got["DATA"][0] > 0.9, got


def test_a_sunlit_metal_floor_sends_its_reflection_along_the_lobe(bpy_clean):
    """A metal floor (Principled, Metallic 1, base 0.6, roughness 0.4) under a sun
    straight overhead, a white wall standing on it: a metal's whole reflection is gloss,
    and it was passed on as diffuse light: the wall 1.60x Cycles (roughness 0.7: 1.37x;
    0.5 with the sun 60 deg up: 2.82x).  Now the suns' light on a metal goes along its
    GGX lobe as Cycles' paths see it after a diffuse bounce (its Filter Glossy widens
    every lobe to alpha 0.44: core.gloss.blur_alpha), what the single scattering loses
    spread as its further bounces (Kulla-Conty): 1.04 (0.7: 1.04, 60 deg: 1.08, a mirror
    of base 0.8: 1.07)."""
    bpy = bpy_clean
    wall = wall_on_a_sunlit_glossy_floor(bpy, base=0.6, roughness=0.4)
    bpy.data.materials["F"].node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    r1, r2 = cycles_pair(bpy, [wall], 256, **LIGHT_PASS)
    x, _ = addon(bpy, [wall], content="LIGHT")
    ratio = x.mean() / (0.5 * (r1 + r2)).mean()
    err = corrected_error(x, r1, r2)
    print(f"\n[metal floor] wall {err:.4f}, add-on/Cycles {ratio:.4f}")
    assert abs(ratio - 1) < 0.1 and err < 0.1, (ratio, err)


# ---------------------------------------------------------------- texture detail up close
def banded_wall_on_a_floor(bpy, dark=0.03, light=0.9):
    """A white floor (10 x 10 quads over 2.4 m) and, standing on it off its grid lines,
    a wall of one quad (2.4 x 1.2 m) whose texture is ``dark`` in its lower half and
    ``light`` above (Extend: no wrap at the edges), under a sun 40 deg up that lights the
    wall's textured face and the floor before it."""
    floor = grid_mesh(bpy, "Floor", (-1.2, -1.2, 0), (2.4, 0, 0), (0, 2.4, 0), 10, diffuse(bpy, "F", (0.8, 0.8, 0.8)))
    wall = grid_mesh(bpy, "Wall", (-1.2, 0.37, 0), (2.4, 0, 0), (0, 0, 1.2), 1)    # faces -y
    h = 32
    pix = np.ones((h, 8, 4))
    pix[..., :3] = np.where((np.arange(h) + 0.5) / h < 0.5, dark, light)[:, None, None]
    mat = textured_material(bpy, image(bpy, "Band", pix))
    for nd in mat.node_tree.nodes:
        if nd.type == "TEX_IMAGE":
            nd.extension = "EXTEND"
    wall.data.materials.append(mat)
    planar_uv(wall, lo=np.array([-1.2, 0.0]), size=np.array([2.4, 1.2]), axes=(0, 2))    # v: height
    sun = add_light(bpy, "SUN", (0, 0, 3), energy=3.0, angle=0.0)
    sun.rotation_euler = (np.radians(50), 0.0, 0.0)           # travels +y and down
    bpy.context.view_layer.update()
    return floor, wall


def test_a_big_textured_face_reflects_its_texels_not_its_mean_like_cycles(bpy_clean):
    """One quad of wall, dark in its lower half and bright above, standing on a floor:
    the floor before its foot sees the dark half up close.  Cycles reads the texels where
    its rays land; the add-on took the face's mean albedo there (0.47), in the solve, the
    wall's elements and the gather's near hits alike, and baked the floor before the wall
    1.135 x Cycles (14 % per vertex, the floor 7.2 %).  Now each element reflects its own
    part of the texture and a near hit the texel under it (core.textures.ReflectanceGrid)."""
    bpy = bpy_clean
    floor, wall = banded_wall_on_a_floor(bpy)
    r1, r2 = cycles_pair(bpy, [floor, wall], 256)
    x, _ = addon(bpy, [floor, wall])
    nf = len(floor.data.vertices)
    P = np.array([v.co for v in floor.data.vertices])
    before = (P[:, 1] > 0.0) & (P[:, 1] < 0.37)                 # the floor row before the wall
    r = 0.5 * (r1 + r2)
    err_floor = corrected_error(x[:nf], r1[:nf], r2[:nf])
    err_before = corrected_error(x[:nf][before], r1[:nf][before], r2[:nf][before])
    ratio_before = x[:nf][before].mean() / r[:nf][before].mean()
    wall_dev = np.abs(x[nf:] - r[nf:]).max() / r[nf:].mean()
    print(f"\n[banded wall] floor {err_floor:.4f}, the row before the wall {err_before:.4f} "
          f"(ratio {ratio_before:.4f}), wall's vertices at most {wall_dev:.4f} of its mean off")
    assert before.sum() == 11
    assert abs(ratio_before - 1) < 0.02 and err_before < 0.02, (ratio_before, err_before)
    assert err_floor < 0.015, err_floor
    assert wall_dev < 0.02, wall_dev


def wall_beside_a_bright_strip(bpy, strip_texels=8, n_tex=128):
    """One floor quad (2.4 m) whose texture is dark (0.2) but for a bright strip (0.9,
    ``strip_texels`` of ``n_tex`` texels: 15 cm) along its far edge, and a white wall
    (8 x 8 quads) standing on that edge facing the floor, under a sun straight overhead:
    the wall gets no direct light, only what the floor reflects, and its foot mostly
    what the strip right beside it reflects (Sponza's wall tops beside its big roof
    faces, a gutter strip along their edge)."""
    pix = np.ones((n_tex, 8, 4))
    v = (np.arange(n_tex) + 0.5) / n_tex
    pix[..., :3] = np.where(v > 1.0 - strip_texels / n_tex, 0.9, 0.2)[:, None, None]
    mat = textured_material(bpy, image(bpy, "Strip", pix))
    for nd in mat.node_tree.nodes:
        if nd.type == "TEX_IMAGE":
            nd.extension = "EXTEND"
    floor = grid_mesh(bpy, "Floor", (-1.2, -1.2, 0), (2.4, 0, 0), (0, 2.4, 0), 1, mat)
    planar_uv(floor, lo=np.array([-1.2, -1.2]), size=np.array([2.4, 2.4]))   # v: along y
    wall = grid_mesh(bpy, "Wall", (-1.2, 1.2, 0), (2.4, 0, 0), (0, 0, 1.2), 8,
                     diffuse(bpy, "W", (0.8, 0.8, 0.8)))                    # faces -y
    add_light(bpy, "SUN", (0, 0, 3), energy=3.0, angle=0.0)                 # travels -z
    bpy.context.view_layer.update()
    return floor, wall


def test_a_wall_beside_a_thin_bright_strip_of_a_big_floor_face_sees_its_texels(bpy_clean):
    """The light a wall gets from a 15 cm bright strip of a big textured floor face beside
    it.  The floor reflected the mean of its texture at 3 points inside (the dark part
    only), its elements a grid cell's mean (a quarter of the face across) and the gather's
    near hits the same cells: the wall's foot baked at 0.07 of Cycles, the wall 150-190 %
    off per vertex.  Now the face reflects its texture's mean over all of it, each element
    the mean of 16 texel reads over itself, and a near hit the texel where it lands
    (ReflectanceGrid.lookup), as Cycles reads it.  (The rows above 0.4 m, whose hits are
    farther than an element, read the elements' means: 8-18 % bright.)"""
    bpy = bpy_clean
    floor, wall = wall_beside_a_bright_strip(bpy)
    r1, r2 = cycles_pair(bpy, [wall], 256, **LIGHT_PASS)
    x, _ = addon(bpy, [wall], content="LIGHT")
    z = np.array([v.co.z for v in wall.data.vertices])
    r = 0.5 * (r1 + r2)
    foot = z < 0.01
    low = (z > 0.1) & (z < 0.2)
    err = corrected_error(x, r1, r2)
    ratios = [x[s].mean() / r[s].mean() for s in (foot, low)]
    print(f"\n[bright strip] wall {err:.4f}, bottom row / Cycles {ratios[0]:.3f}, "
          f"second row {ratios[1]:.3f}")
    assert foot.sum() == 9 and low.sum() == 9
    assert abs(ratios[0] - 1) < 0.05 and abs(ratios[1] - 1) < 0.05, ratios
    assert err < 0.12, err


def test_a_big_textured_face_with_broken_uvs_bakes_finite_colors(bpy_clean):
    """The banded wall with NaN, huge and infinite UVs at its corners (a broken import):
    the bake stopped with "reflectance: contains NaN or inf (2 rows)"; now those
    coordinates read as 0, the colors are finite and a warning names the mesh."""
    bpy = bpy_clean
    floor, wall = banded_wall_on_a_floor(bpy)
    uv = wall.data.uv_layers["UVMap"].uv
    buf = np.empty(len(uv) * 2, np.float32)
    uv.foreach_get("vector", buf)
    buf[0], buf[3], buf[4] = np.nan, 3e38, -np.inf
    uv.foreach_set("vector", buf)
    wall.data.update()
    x, report = addon(bpy, [floor, wall])
    assert np.isfinite(x).all() and (x >= 0).all()
    assert x[:len(floor.data.vertices)].mean() > 0.1          # the floor is still lit
    assert any("UV maps with NaN or infinite coordinates" in w and "Wall" in w for w in report.warnings)
