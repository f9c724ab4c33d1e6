"""Physical accuracy: the add-on's bake against Cycles' own bake of the same scene.

Two kinds of tests (bpy wheel, CPU Cycles, see tests/cycles_ref.py for the recipe):

- ``test_convention_*`` pin one unit convention each: Cycles' bake of a plane lit by one
  source equals a closed form (or a dense quadrature of the source) within 0.5 %, and the
  add-on equals Cycles.  A failure of the first assert means Cycles changed; of the
  second, the add-on's light export or core.
- the scene tests compare per vertex over the receiving vertices and channels:
  relative RMSE = sqrt(mean((x - ref)^2)) / mean(ref), within 3 % (5 % for the Cornell
  box at the default quality).  Cycles' sample counts keep its own noise (estimated by
  baking twice with different seeds) well under the thresholds.
"""

import math

import numpy as np
import pytest

from conftest import color_array, diffuse, emission, grid_mesh, new_material, planar_uv, principled

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from cycles_ref import cycles_bake, rel_rmse  # noqa: E402

RHO = 0.8


# ---------------------------------------------------------------- helpers
def addon_bake(bpy, objects, **kw):
    """The add-on's bake (POINT domain, through the pipeline); {name: (V,3)}."""
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    kw.setdefault("domain", "POINT")
    kw.setdefault("show_in_viewport", False)
    st = BakeSettings.from_scene(bpy.context.scene, **kw)
    report = bake(bpy.context.scene, settings=st)
    out = {ob.name: color_array(ob.data, st.attribute_name)[:, :3].astype(np.float64) for ob in objects}
    return out, report


def compare(bpy, objects, samples=256, **kw):
    """(relative RMSE add-on vs Cycles, add-on/Cycles mean ratio, add-on, Cycles) arrays."""
    ref = cycles_bake(bpy, objects, samples=samples)
    ours, _ = addon_bake(bpy, objects, **kw)
    x = np.concatenate([ours[o.name] for o in objects])
    r = np.concatenate([ref[o.name] for o in objects])
    err, ratio = rel_rmse(x, r), float(x.mean() / r.mean())
    print(f"\n[accuracy] relative RMSE {err:.4f}  add-on/Cycles {ratio:.4f}")   # pytest -s shows it
    return err, ratio, x, r


def vertices(ob):
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", co)
    M = np.array(ob.matrix_world)
    return co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]


def floor_plane(bpy, n=10, rho=RHO):
    """A 2 x 2 m plane at z = 0 facing +z, an n x n grid, Diffuse BSDF of albedo rho."""
    return grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), n, diffuse(bpy, "Floor", (rho,) * 3))


def blocker(bpy, size=0.5, z=0.5, xy=(0.0, 0.0)):
    """A black (absorbing) square facing down: a shadow without reflected light."""
    h = size / 2
    ob = grid_mesh(bpy, "Blocker", (xy[0] - h, xy[1] - h, z), (0, size, 0), (size, 0, 0), 1,
                   diffuse(bpy, "Black", (0.0, 0.0, 0.0)))
    ob.radiosity.mode = "OCCLUDER"
    return ob


def add_light(bpy, kind, loc=(0, 0, 1), rot=(0, 0, 0), scale=(1, 1, 1), **props):
    ld = bpy.data.lights.new("Light", kind)
    for k, v in props.items():
        setattr(ld, k, v)
    ob = bpy.data.objects.new("Light", ld)
    ob.location, ob.rotation_euler, ob.scale = loc, rot, scale
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.update()
    return ob


def surface_irradiance(pts, M, shape, sx, sy, radiance, n=240):
    """Irradiance at pts (normal +z) from a one-sided Lambertian rectangle/ellipse (local
    sizes sx, sy, world matrix M) of uniform radiance emitting toward local -Z: a dense
    midpoint quadrature, independent of the add-on."""
    M = np.asarray(M, float)
    u = (np.arange(n) + 0.5) / n - 0.5
    U, V = (a.ravel() for a in np.meshgrid(u, u, indexing="ij"))
    if shape in ("DISK", "ELLIPSE"):
        keep = U ** 2 + V ** 2 <= 0.25
        U, V = U[keep], V[keep]
    P = np.stack([U * sx, V * sy, np.zeros_like(U), np.ones_like(U)], 1) @ M.T
    ax, ay = M[:3, 0], M[:3, 1]
    dA = sx * sy / n ** 2 * np.linalg.norm(np.cross(ax, ay))
    nl = -np.cross(ax, ay)
    nl /= np.linalg.norm(nl)
    out = np.empty(len(pts))
    for i, x in enumerate(pts):
        d = P[:, :3] - x
        r2 = (d * d).sum(1)
        r = np.sqrt(r2)
        out[i] = (np.clip(d[:, 2] / r, 0, None) * np.clip(-(d @ nl) / r, 0, None) / r2).sum()
    return radiance * out * dA


def point_irradiance(pts, pos, power):
    d = np.asarray(pos, float) - pts
    r2 = (d * d).sum(1)
    return power * np.clip(d[:, 2], 0, None) / np.sqrt(r2) / (4 * np.pi * r2)


def check_convention(bpy, plane, expected_L, samples=64, tol=0.03, pin=0.005, **kw):
    """Cycles == closed form within ``pin``; add-on == Cycles within ``tol``; the ratio."""
    err, ratio, x, r = compare(bpy, [plane], samples=samples, **kw)
    exp = np.asarray(expected_L, float)
    exp = np.broadcast_to(exp if exp.ndim == 2 else exp[:, None], r.shape)
    assert rel_rmse(r, exp) < pin, f"Cycles' convention changed: {r.mean() / exp.mean():.4f} x closed form"
    assert err < tol, f"add-on vs Cycles: relative RMSE {err:.4f}, mean ratio {ratio:.4f}"
    return ratio


def has(prop, kind="POINT"):
    import bpy

    ld = bpy.data.lights.new("probe", kind)
    try:
        return hasattr(ld, prop)
    finally:
        bpy.data.lights.remove(ld)


# ---------------------------------------------------------------- conventions
def test_convention_emission_strength_times_color(bpy_clean):
    """Emission shader strength S, color C: radiance S*C (a quad above a plane)."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    grid_mesh(bpy, "Panel", (-0.25, -0.25, 1), (0, 0.5, 0), (0.5, 0, 0), 1,
              emission(bpy, "Glow", (1.0, 0.5, 0.25), 5.0))
    M = np.eye(4)
    M[:3, 3] = (0, 0, 1)
    E = surface_irradiance(vertices(plane), M, "SQUARE", 0.5, 0.5, 5.0)
    exp = RHO / np.pi * E[:, None] * np.array([1.0, 0.5, 0.25])
    check_convention(bpy, plane, exp, samples=256)


def test_convention_point_light_power_over_4pi(bpy_clean):
    """Point light of P W, color C: E = P C cos(theta) / (4 pi r^2)."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    add_light(bpy, "POINT", loc=(0.2, 0.1, 1.0), energy=100.0, color=(1.0, 0.5, 0.25), shadow_soft_size=0.0)
    E = point_irradiance(vertices(plane), (0.2, 0.1, 1.0), 100.0)
    check_convention(bpy, plane, RHO / np.pi * E[:, None] * np.array([1.0, 0.5, 0.25]))


def test_convention_exposure_and_temperature(bpy_clean):
    """Every light: times 2^exposure; with use_temperature times its blackbody color (5.0+)."""
    bpy = bpy_clean
    if not has("exposure"):
        pytest.skip("Light.exposure / temperature exist from Blender 4.5/5.0 on")
    plane = floor_plane(bpy)
    ob = add_light(bpy, "POINT", energy=50.0, shadow_soft_size=0.0, exposure=1.5,
                   use_temperature=True, temperature=3000.0)
    tc = np.array(ob.data.temperature_color)
    E = point_irradiance(vertices(plane), (0, 0, 1), 50.0 * 2 ** 1.5)
    check_convention(bpy, plane, RHO / np.pi * E[:, None] * tc)


def test_convention_point_radius_soft_falloff(bpy_clean):
    """Point light with a radius, soft falloff (default): a disc of radius r facing the
    receiver, of radiance P / (4 pi^2 r^2)."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    r = 0.3
    add_light(bpy, "POINT", energy=100.0, shadow_soft_size=r)
    pts = vertices(plane)
    E = np.empty(len(pts))
    for i, x in enumerate(pts):
        w = np.array([0.0, 0.0, 1.0]) - x
        w /= np.linalg.norm(w)
        a = np.cross(w, [1.0, 0, 0])
        a /= np.linalg.norm(a)
        M = np.eye(4)
        M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = a, np.cross(w, a), w, (0, 0, 1)
        E[i] = surface_irradiance(x[None], M, "DISK", 2 * r, 2 * r, 100.0 / (4 * np.pi ** 2 * r * r), n=100)[0]
    check_convention(bpy, plane, RHO / np.pi * E, samples=256)


def test_convention_point_radius_without_soft_falloff(bpy_clean):
    """Soft falloff off: a sphere of radius r, which (fully visible) lights like the point."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    add_light(bpy, "POINT", energy=100.0, shadow_soft_size=0.3, use_soft_falloff=False)
    E = point_irradiance(vertices(plane), (0, 0, 1), 100.0)
    check_convention(bpy, plane, RHO / np.pi * E, samples=256)


def test_convention_spot_cone_and_blend(bpy_clean):
    """Spot: the point light times smoothstep((cos a - cos(size/2)) / (blend (1 - cos(size/2)))),
    a the angle to the spot's axis (no extra cosine)."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    size, blend = math.radians(70.0), 0.3
    add_light(bpy, "SPOT", loc=(0.1, 0, 1), rot=(math.radians(10), 0, 0), energy=100.0,
              shadow_soft_size=0.0, spot_size=size, spot_blend=blend)
    pts = vertices(plane)
    axis = np.array([0.0, math.sin(math.radians(10)), -math.cos(math.radians(10))])
    d = pts - np.array([0.1, 0, 1])
    cosa = d @ axis / np.linalg.norm(d, axis=1)
    ch = math.cos(size / 2)
    t = np.clip((cosa - ch) / (blend * (1 - ch)), 0, 1)
    E = point_irradiance(pts, (0.1, 0, 1), 100.0) * t * t * (3 - 2 * t)
    check_convention(bpy, plane, RHO / np.pi * E)


def test_convention_sun_strength_is_irradiance(bpy_clean):
    """Sun of strength S tilted by theta: E = S cos(theta) W/m^2 (any angular size)."""
    bpy = bpy_clean
    plane = floor_plane(bpy, n=4)
    add_light(bpy, "SUN", rot=(math.radians(30), 0, 0), energy=3.0, angle=math.radians(10))
    E = np.full(len(plane.data.vertices), 3.0 * math.cos(math.radians(30)))
    check_convention(bpy, plane, RHO / np.pi * E)


@pytest.mark.parametrize("shape,sx,sy", [("SQUARE", 0.5, 0.5), ("RECTANGLE", 0.6, 0.2),
                                         ("DISK", 0.5, 0.5), ("ELLIPSE", 0.6, 0.3)])
def test_convention_area_light_power_over_pi_area(bpy_clean, shape, sx, sy):
    """Area light of P W: radiance P / (pi A), one-sided toward local -Z, A scaled by the
    object's scale."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    ob = add_light(bpy, "AREA", loc=(0.2, 0, 1), rot=(math.radians(20), 0, 0), scale=(1.5, 1, 1),
                   energy=100.0, shape=shape, size=sx, size_y=sy)
    if shape in ("SQUARE", "DISK"):
        sy = sx
    A = 1.5 * sx * sy * (math.pi / 4 if shape in ("DISK", "ELLIPSE") else 1.0)
    E = surface_irradiance(vertices(plane), ob.matrix_world, shape, sx, sy, 100.0 / (math.pi * A))
    check_convention(bpy, plane, RHO / np.pi * E, samples=256)


def test_convention_world_background_color_times_strength(bpy_clean):
    """World Background color C, strength S: uniform sky radiance S*C (open plane: L = rho S C)."""
    bpy = bpy_clean
    plane = floor_plane(bpy, n=4)
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.5, 0.6, 0.7, 1.0)
    bg.inputs["Strength"].default_value = 2.0
    exp = np.tile(RHO * 2.0 * np.array([0.5, 0.6, 0.7]), (len(plane.data.vertices), 1))
    check_convention(bpy, plane, exp)


def test_convention_unnormalized_lights(bpy_clean):
    """normalize off (5.0+): point x 4 pi r^2, area x its area, sun x pi sin^2(angle/2)."""
    bpy = bpy_clean
    if not has("normalize"):
        pytest.skip("Light.normalize exists from Blender 5.0 on")
    plane = floor_plane(bpy, n=6)
    add_light(bpy, "POINT", loc=(0, 0, 1.5), energy=100.0, shadow_soft_size=0.0, normalize=False)
    add_light(bpy, "AREA", loc=(0.3, 0, 1), energy=20.0, size=0.5, normalize=False)
    ob_sun = add_light(bpy, "SUN", energy=3.0, angle=0.2, normalize=False)
    pts = vertices(plane)
    M = np.array(bpy.data.objects["Light.001"].matrix_world)
    E = (point_irradiance(pts, (0, 0, 1.5), 4 * 100.0)
         + surface_irradiance(pts, M, "SQUARE", 0.5, 0.5, 20.0 / math.pi)
         + 3.0 * math.pi * math.sin(0.1) ** 2)
    assert ob_sun.data.type == "SUN"
    check_convention(bpy, plane, RHO / np.pi * E, samples=256)


def test_convention_light_node_emission_multiplies(bpy_clean):
    """A light's node tree: its constant Emission color x strength multiply the light."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    ob = add_light(bpy, "POINT", energy=100.0, shadow_soft_size=0.0)
    ld = ob.data
    if ld.node_tree is None:
        ld.use_nodes = True
    em = next(n for n in ld.node_tree.nodes if n.bl_idname == "ShaderNodeEmission")
    em.inputs["Strength"].default_value = 3.0
    em.inputs["Color"].default_value = (1.0, 0.5, 0.5, 1.0)
    E = point_irradiance(vertices(plane), (0, 0, 1), 300.0)
    check_convention(bpy, plane, RHO / np.pi * E[:, None] * np.array([1.0, 0.5, 0.5]))


# ---------------------------------------------------------------- scenes vs Cycles
LIGHT_CASES = {
    "point": ("POINT", dict(energy=100.0, shadow_soft_size=0.0), 64),
    "point_radius": ("POINT", dict(energy=100.0, shadow_soft_size=0.25), 256),
    "spot": ("SPOT", dict(energy=150.0, shadow_soft_size=0.1, spot_size=math.radians(80), spot_blend=0.4), 256),
    "sun": ("SUN", dict(energy=3.0, angle=math.radians(15)), 256),
    "area_square": ("AREA", dict(energy=100.0, shape="SQUARE", size=0.6), 256),
    "area_rectangle": ("AREA", dict(energy=100.0, shape="RECTANGLE", size=0.8, size_y=0.3), 256),
    "area_disk": ("AREA", dict(energy=100.0, shape="DISK", size=0.6), 256),
}


@pytest.mark.parametrize("case", list(LIGHT_CASES))
def test_light_with_shadow_matches_cycles(bpy_clean, case):
    """Each light type over a plane, with a black blocker casting a (soft) shadow."""
    bpy = bpy_clean
    kind, props, samples = LIGHT_CASES[case]
    plane = floor_plane(bpy)
    blocker(bpy, size=0.5, z=0.45, xy=(0.15, 0.0))
    rot = (math.radians(25), 0, 0) if kind == "SUN" else (0, 0, 0)
    add_light(bpy, kind, loc=(0.1, 0.05, 1.2), rot=rot, **props)
    err, ratio, _, _ = compare(bpy, [plane], samples=samples)
    assert err < 0.03, f"{case}: relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def test_emissive_quad_above_plane_matches_cycles(bpy_clean):
    bpy = bpy_clean
    plane = floor_plane(bpy)
    grid_mesh(bpy, "Panel", (-0.3, -0.3, 0.8), (0, 0.6, 0), (0.6, 0, 0), 1, emission(bpy, "Glow", (1, 1, 1), 4.0))
    err, ratio, _, _ = compare(bpy, [plane], samples=256)
    assert err < 0.03, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def test_image_textured_floor_matches_cycles(bpy_clean):
    """An 8-bit sRGB image through a UV map: Cycles reads it at each vertex's UV,
    bilinearly, in the image's own sRGB values (turned linear after the lookup), wrapping
    at the borders.  Measured: floor 1.1 % RMSE, wall 2.3 %.  Read at face centroids,
    nearest texel, the floor was 39 % off (the stripes' edges and the borders)."""
    bpy = bpy_clean
    N = 16
    img = bpy.data.images.new("Stripes", N, N, alpha=False)
    c = (np.arange(N) + 0.5) / N
    U, V = np.meshgrid(c, c, indexing="xy")                   # rows are v
    pix = np.ones((N, N, 4))
    pix[..., 0] = 0.1 + 0.85 * U
    pix[..., 1] = 0.1 + 0.3 * (np.sin(6 * np.pi * V) > 0)
    pix[..., 2] = 0.9 - 0.8 * V
    img.pixels.foreach_set(pix.ravel().astype(np.float32))
    mat = new_material(bpy, "Textured")
    nt = mat.node_tree
    nt.nodes.remove(nt.nodes["Principled BSDF"])
    bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Color"])
    nt.links.new(bsdf.outputs["BSDF"], nt.nodes["Material Output"].inputs["Surface"])
    floor = grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 16, mat)
    me = floor.data
    planar_uv(floor)
    wall = grid_mesh(bpy, "Wall", (-1, 1, 0), (2, 0, 0), (0, 0, 1.5), 16, diffuse(bpy, "W", (0.85,) * 3))
    add_light(bpy, "AREA", loc=(0, -0.3, 1.2), energy=60.0, shape="SQUARE", size=0.5)
    _, _, x, r = compare(bpy, [floor, wall], samples=512)
    n = len(me.vertices)
    for part, (tol, tol_ratio) in ((slice(0, n), (0.03, 0.01)), (slice(n, None), (0.04, 0.02))):
        err, ratio = rel_rmse(x[part], r[part]), x[part].mean() / r[part].mean()
        print(f"[accuracy] {'floor' if part.start == 0 else 'wall'}: relative RMSE {err:.4f}  "
              f"add-on/Cycles {ratio:.4f}")
        assert err < tol and abs(ratio - 1) < tol_ratio, (err, ratio)


@pytest.mark.parametrize("params", [dict(), dict(Roughness=0.1, IOR=1.33), dict(Metallic=0.4),
                                    {"Transmission Weight": 0.3, "Specular IOR Level": 1.0},
                                    {"Coat Weight": 0.6, "Roughness": 0.9}])
def test_principled_bsdf_bakes_its_diffuse_part_like_cycles(bpy_clean, params):
    """Cycles bakes the diffuse lobe of a Principled BSDF: the base color times what
    metallic, transmission, the specular layer and the coat leave of it."""
    bpy = bpy_clean
    from conftest import principled
    mat = principled(bpy, "P", (0.8, 0.6, 0.4))
    for k, v in params.items():
        mat.node_tree.nodes["Principled BSDF"].inputs[k].default_value = v
    plane = grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 4, mat)
    add_light(bpy, "SUN", rot=(0.5, 0.2, 0.0), energy=3.0)
    err, ratio, _, _ = compare(bpy, [plane], samples=64)
    assert err < 0.01, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def test_box_standing_across_floor_cells_matches_cycles(bpy_clean):
    """A sunlit box whose base cuts through floor triangles: the floor corners it buries
    must not darken the floor the gather sees at the box's foot (its bottom row of
    vertices came out 20-30 % dark before)."""
    bpy = bpy_clean
    plane = grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 12, diffuse(bpy, "Floor", (0.7,) * 3))
    cube = box(bpy, "Box", (0.3, 0.2, 0.25), (0.4, 0.4, 0.5), diffuse(bpy, "Grey", (0.7, 0.7, 0.7)), n=3)
    add_light(bpy, "SUN", rot=(0.7, 0.3, 2.2), energy=3.0)
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.5, 0.6, 0.8, 1.0)
    sides = cube[2:]
    err, ratio, x, r = compare(bpy, [plane] + sides, samples=512)
    assert err < 0.03, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"
    n = len(plane.data.vertices)
    z = np.concatenate([vertices(ob)[:, 2] for ob in sides])
    foot = z < 1e-6
    assert abs(x[n:][foot].mean() / r[n:][foot].mean() - 1) < 0.05


def test_emissive_quad_lights_from_both_sides_like_cycles(bpy_clean):
    """Cycles' emission shader emits from the back too: a panel facing the floor also
    lights a ceiling above it, and the add-on bakes both."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    ceiling = grid_mesh(bpy, "Ceiling", (-1, -1, 1.6), (0, 2, 0), (2, 0, 0), 10,
                        diffuse(bpy, "Ceiling", (RHO,) * 3))                  # faces down
    grid_mesh(bpy, "Panel", (-0.3, -0.3, 0.8), (0, 0.6, 0), (0.6, 0, 0), 1,
              emission(bpy, "Glow", (1, 1, 1), 4.0))                          # faces down
    err, ratio, x, r = compare(bpy, [plane, ceiling], samples=256)
    assert err < 0.03, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"
    n = len(plane.data.vertices)
    assert x[n:].mean() > 0.5 * x[:n].mean()            # the ceiling is lit, not just bounce


def test_plane_facing_away_still_bounces_light_like_cycles(bpy_clean):
    """Cycles' diffuse shader reflects on both sides: a ceiling plane whose normal points
    up, away from the lamp below it, still bounces the lamp's light onto the floor.  The
    add-on's Two-Sided Surfaces (the default) do the same; one-sided, the floor loses
    that bounce."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    grid_mesh(bpy, "Ceiling", (-1, -1, 1.0), (2, 0, 0), (0, 2, 0), 10,
              diffuse(bpy, "Ceiling", (RHO,) * 3))                           # faces up
    add_light(bpy, "POINT", loc=(0.1, 0.05, 0.5), energy=100.0, shadow_soft_size=0.0)
    err, ratio, x, r = compare(bpy, [plane], samples=512)
    assert err < 0.03, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"
    one, _ = addon_bake(bpy, [plane], two_sided=False)
    assert one[plane.name].mean() < 0.85 * r.mean()          # without the bounce: too dark


@pytest.mark.parametrize("faces_down", [True, False])
def test_one_quad_ceiling_just_above_a_lamp_matches_cycles(bpy_clean, faces_down):
    """Low-poly: the ceiling is one quad, and the lamp 0.2 under it lights a hot spot that
    none of its corners sees.  The final gather takes the lamp's light at its hit points
    on such a face (else the floor's bounce light came out 43 % too dark)."""
    bpy = bpy_clean
    plane = floor_plane(bpy, n=8)
    u, v = ((0, 2, 0), (2, 0, 0)) if faces_down else ((2, 0, 0), (0, 2, 0))
    grid_mesh(bpy, "Ceiling", (-1, -1, 1.0), u, v, 1, diffuse(bpy, "Ceiling", (RHO,) * 3))
    add_light(bpy, "POINT", loc=(0.3, 0.2, 0.8), energy=100.0, shadow_soft_size=0.0)
    err, ratio, x, r = compare(bpy, [plane], samples=1024)
    assert err < 0.05 and abs(ratio - 1) < 0.04, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def test_one_quad_ceiling_just_above_a_glowing_panel_matches_cycles(bpy_clean):
    """The same with an emissive quad 0.2 under the one-quad ceiling for the lamp."""
    bpy = bpy_clean
    plane = floor_plane(bpy, n=8)
    grid_mesh(bpy, "Ceiling", (-1, -1, 1.0), (0, 2, 0), (2, 0, 0), 1, diffuse(bpy, "Ceiling", (RHO,) * 3))
    grid_mesh(bpy, "Panel", (0.2, 0.1, 0.8), (0.2, 0, 0), (0, 0.2, 0), 1,
              emission(bpy, "Glow", (1, 1, 1), 50.0))                         # faces up
    err, ratio, x, r = compare(bpy, [plane], samples=1024)
    assert err < 0.05 and abs(ratio - 1) < 0.05, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def box(bpy, name, center, size, material, n=2):
    """An axis-aligned box of quads facing outward (n x n per side)."""
    c = np.asarray(center, float)
    h = np.asarray(size, float) / 2
    obs = []
    faces = [((-1, -1, -1), (0, 2, 0), (2, 0, 0)), ((-1, -1, 1), (2, 0, 0), (0, 2, 0)),   # bottom, top
             ((-1, -1, -1), (2, 0, 0), (0, 0, 2)), ((-1, 1, -1), (0, 0, 2), (2, 0, 0)),   # -y, +y
             ((-1, -1, -1), (0, 0, 2), (0, 2, 0)), ((1, -1, -1), (0, 2, 0), (0, 0, 2))]   # -x, +x
    for k, (o, u, v) in enumerate(faces):
        obs.append(grid_mesh(bpy, f"{name}{k}", c + np.multiply(o, h), np.multiply(u, h), np.multiply(v, h),
                             n, material))
    return obs


def test_world_over_open_plane_with_occluder_matches_cycles(bpy_clean):
    """A uniform sky over a plane with a grey box on it: ambient occlusion and
    inter-reflection, no light but the World."""
    bpy = bpy_clean
    plane = floor_plane(bpy)
    # The box stands on grid lines of the floor (0.2 m cells): no patch is half under it.
    cube = box(bpy, "Box", (0, 0, 0.2), (0.4, 0.4, 0.4), diffuse(bpy, "Grey", (0.5, 0.5, 0.5)), n=2)
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.4, 0.6, 1.0, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    receivers = [plane] + cube[1:]            # the box's bottom sits on the floor: black in both
    err, ratio, x, r = compare(bpy, receivers, samples=512)
    assert err < 0.03, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"
    # The sky's light from its light samples and the gather's escaping rays together:
    # 0.58 % (1.33 % with the light samples alone, Cycles' own noise included in both).
    assert err < 0.009, f"relative RMSE {err:.4f}"
    # The box's sides see the floor right at their foot: the gather must read the floor's
    # own corner values there, not vertex averages darkened by the floor under the box.
    n = len(plane.data.vertices)
    assert abs(x[n:].mean() / r[n:].mean() - 1) < 0.015


def _welded_smooth_cube_over_a_floor(bpy):
    """A welded, smooth-shaded grey cube 5 cm over the floor plane; the cube."""
    floor_plane(bpy)
    bpy.ops.mesh.primitive_cube_add(size=0.5, location=(0.1, 0.0, 0.3))       # 5 cm up
    cube = bpy.context.object
    bpy.ops.object.shade_smooth()
    cube.data.materials.append(diffuse(bpy, "Grey", (0.6, 0.6, 0.6)))
    bpy.ops.object.select_all(action="DESELECT")
    return cube


def test_welded_smooth_shaded_box_matches_cycles(bpy_clean):
    """A welded, smooth-shaded box (every vertex shared by three faces, one vertex normal):
    Cycles shades each corner with that normal, so must the bake.  Measured: 0.5 % (94 %
    with the faces' own normals; 13.3 % before the shading points took Cycles' rules:
    light from below a corner's own face counts 0, rays leave along the face normal)."""
    bpy = bpy_clean
    cube = _welded_smooth_cube_over_a_floor(bpy)
    add_light(bpy, "POINT", loc=(0.6, -0.5, 1.1), energy=150.0, shadow_soft_size=0.1)
    err, ratio, x, r = compare(bpy, [cube], samples=1024)
    assert err < 0.04 and abs(ratio - 1) < 0.03, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def test_welded_smooth_shaded_box_under_a_sky_matches_cycles(bpy_clean):
    """The same box under a uniform sky alone.  Cycles does not sample a uniform World
    as a light: only the diffuse BSDF's own rays find it, and those below the corner's
    face are rejected -- the top face's corner sees the sky above the top only, though
    its shading normal leans 55 degrees off it.  The three points of one vertex (one per
    face plane) shared one estimate of the sky from an origin above all three planes, as
    for a lamp: the box came out 23 % off, 1.21 x Cycles; measured now 1.2 %, 0.998."""
    bpy = bpy_clean
    cube = _welded_smooth_cube_over_a_floor(bpy)
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.5, 0.6, 0.8, 1.0)
    err, ratio, x, r = compare(bpy, [cube], samples=1024)
    assert err < 0.03 and abs(ratio - 1) < 0.02, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def cornell_diffuse(bpy, n=8, strength=15.0):
    """A closed 2 x 2 x 2 Cornell-like box with Diffuse BSDFs; the light is a 0.5 x 0.5
    emissive panel set into the ceiling (so its back, which Cycles also lights with, faces
    out of the box)."""
    white = diffuse(bpy, "White", (0.75, 0.75, 0.75))
    red = diffuse(bpy, "Red", (0.75, 0.05, 0.05))
    green = diffuse(bpy, "Green", (0.05, 0.75, 0.05))
    glow = emission(bpy, "Glow", (1.0, 1.0, 1.0), strength)
    obs = {
        "Floor": grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), n, white),
        "Left": grid_mesh(bpy, "Left", (-1, -1, 0), (0, 2, 0), (0, 0, 2), n, red),
        "Right": grid_mesh(bpy, "Right", (1, -1, 0), (0, 0, 2), (0, 2, 0), n, green),
        "Back": grid_mesh(bpy, "Back", (-1, 1, 0), (2, 0, 0), (0, 0, 2), n, white),
        "Front": grid_mesh(bpy, "Front", (-1, -1, 0), (0, 0, 2), (2, 0, 0), n, white),
    }
    # Ceiling: an n x n grid facing down with the middle 0.5 x 0.5 cut out for the light
    # (n divisible by 4 puts the hole on grid lines).
    ceil = grid_mesh(bpy, "Ceiling", (-1, -1, 2), (0, 2, 0), (2, 0, 0), n, white)
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(ceil.data)
    hole = [f for f in bm.faces if max(abs(v.co.x) for v in f.verts) <= 0.25 + 1e-6
            and max(abs(v.co.y) for v in f.verts) <= 0.25 + 1e-6]
    bmesh.ops.delete(bm, geom=hole, context="FACES")
    bm.to_mesh(ceil.data)
    bm.free()
    obs["Ceiling"] = ceil
    obs["Light"] = grid_mesh(bpy, "Light", (-0.25, -0.25, 2), (0, 0.5, 0), (0.5, 0, 0), 1, glow)
    return obs


CORNELL_SAMPLES = 1024



def test_cornell_box_default_quality_matches_cycles(bpy_clean):
    bpy = bpy_clean
    obs = cornell_diffuse(bpy)
    walls = [o for k, o in obs.items() if k != "Light"]
    err, ratio, _, _ = compare(bpy, walls, samples=CORNELL_SAMPLES)
    assert err < 0.05, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


def test_cornell_box_high_quality_matches_cycles(bpy_clean):
    bpy = bpy_clean
    obs = cornell_diffuse(bpy)
    walls = [o for k, o in obs.items() if k != "Light"]
    st = bpy.context.scene.radiosity
    st.quality = "HIGH"
    err, ratio, _, _ = compare(bpy, walls, samples=CORNELL_SAMPLES, direct_samples=256)
    assert err < 0.03, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"


# ---------------------------------------------------------------- furnace, nothing emits
def test_closed_box_furnace_through_blender(bpy_clean):
    """Every wall of a closed box emits Le and reflects rho: L = Le / (1 - rho) everywhere."""
    bpy = bpy_clean
    rho, le = 0.5, 1.0
    mat = principled(bpy, "Furnace", (rho,) * 3, emission=(1.0, 1.0, 1.0), strength=le)
    # No specular layer: a purely diffuse surface (else the bake shows only its diffuse lobe).
    mat.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    n = 4
    walls = [grid_mesh(bpy, f"W{k}", o, u, v, n, mat) for k, (o, u, v) in enumerate([
        ((-1, -1, 0), (2, 0, 0), (0, 2, 0)), ((-1, -1, 2), (0, 2, 0), (2, 0, 0)),
        ((-1, -1, 0), (0, 2, 0), (0, 0, 2)), ((1, -1, 0), (0, 0, 2), (0, 2, 0)),
        ((-1, 1, 0), (2, 0, 0), (0, 0, 2)), ((-1, -1, 0), (0, 0, 2), (2, 0, 0))])]
    ours, report = addon_bake(bpy, walls, tolerance=0.001)
    x = np.concatenate(list(ours.values()))
    np.testing.assert_allclose(x, le / (1 - rho), rtol=0.01)


def test_nothing_emits_fails_with_clear_error(bpy_clean):
    bpy = bpy_clean
    from radiosity_addon.blender.pipeline import BakeError, BakeSettings, bake

    floor_plane(bpy, n=2)
    world = bpy.data.worlds.new("Black")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    bpy.context.scene.world = world
    add_light(bpy, "POINT", energy=0.0)
    with pytest.raises(BakeError, match="nothing emits"):
        bake(bpy.context.scene, settings=BakeSettings.from_scene(bpy.context.scene))
    with pytest.raises(RuntimeError, match="nothing emits"):
        bpy.ops.radiosity.bake()


def test_a_light_or_the_world_alone_is_enough(bpy_clean):
    bpy = bpy_clean
    plane = floor_plane(bpy, n=2)
    ob = add_light(bpy, "SUN", energy=1.0)
    ours, _ = addon_bake(bpy, [plane])
    assert ours["Floor"].min() > 0
    bpy.data.objects.remove(ob)
    world = bpy.data.worlds.new("Grey")
    world.color = (0.5, 0.5, 0.5)
    if world.node_tree is not None:
        world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.5, 0.5, 0.5, 1)
    bpy.context.scene.world = world
    ours, _ = addon_bake(bpy, [plane])
    np.testing.assert_allclose(ours["Floor"], RHO * 0.5, rtol=0.02)


def test_coarse_cornell_box_as_an_obj_imports(bpy_clean, tmp_path):
    """The Cornell box as commonly distributed as an OBJ and as Blender imports it: one
    quad a wall, the light a quad 2.8 mm under the ceiling, each block one welded mesh,
    every face flat-shaded (an OBJ without smoothing groups).  Per vertex against two
    Cycles seeds, noise-corrected, for two seeds of the add-on: each within 5 % (issue
    12), and the two seeds' own difference small.  Its 36 vertices have no neighbours to
    share their noise with: a room-corner vertex's gather rays land beside it and take one
    more bounce there, and before the noisiest points took a new estimate with more rays
    (reconstruct._noisiest_again), seed 2 was 7.9 % off and the seeds' own noise 3.3 %
    (now 3.7 % and 1.5 %; seeds 0-5 against the mean of the Cycles seeds, not
    noise-corrected: 3.1-4.4 %)."""
    import os
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "benchmarks"))
    import scenes

    bpy = bpy_clean
    path = str(tmp_path / "coarse_flat.blend")
    scenes.make_cornell(path, 1, welded=True, light_drop_mm=2.8, flat=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    obs = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.name != "Light"]
    r1 = cycles_bake(bpy, obs, samples=8192, seed=1)
    r2 = cycles_bake(bpy, obs, samples=8192, seed=2)
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    A = np.concatenate([r1[o.name] for o in obs])
    B = np.concatenate([r2[o.name] for o in obs])
    R = 0.5 * (A + B)
    X = {}
    for seed in (1, 2):
        st = BakeSettings.from_scene(bpy.context.scene, domain="POINT", show_in_viewport=False, seed=seed)
        bake(bpy.context.scene, settings=st)
        X[seed] = np.concatenate([color_array(o.data, st.attribute_name)[:, :3] for o in obs]).astype(np.float64)
    errs = {s: float(np.sqrt(max(np.mean((x - A) * (x - B)), 0.0)) / R.mean()) for s, x in X.items()}
    own = float(np.sqrt(np.mean((X[1] - X[2]) ** 2) / 2) / R.mean())
    ratio = float(X[1].mean() / R.mean())
    print(f"\n[accuracy] coarse Cornell box (flat, as an OBJ imports): noise-corrected RMSE "
          f"{errs}, own noise {own:.4f}, add-on/Cycles {ratio:.4f}")
    assert max(errs.values()) <= 0.05, errs
    assert own <= 0.025, own
    assert abs(ratio - 1) < 0.03, ratio


def test_coarse_cornell_box_with_smooth_welded_blocks(bpy_clean, tmp_path):
    """The Cornell box as commonly distributed (one quad a wall, the light a quad 2.8 mm
    under the ceiling, each block one welded, smooth-shaded mesh), per vertex against
    two Cycles seeds, noise-corrected.  The two blocks' nearest corners are 3.5 cm
    apart: the short block's corner reads most of its bounce light off the tall block's
    side, where the light at the gather's hits must be shaded with the normal
    interpolated across the smooth face, as Cycles shades it.  With the face normal
    there: 16.3 %, mean ratio 0.939; then 12.2 %, 0.955; now 9.4 %, 0.986.  Most of what
    is left is Cycles' own: at a smooth box's top corner it shades the side whose plane
    faces away from the light with 38 % of the top's direct light (shadow rays from the
    edge that hit the top at t = 0 or not), where the smooth normal gives the top's."""
    import os
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "benchmarks"))
    import scenes

    bpy = bpy_clean
    path = str(tmp_path / "coarse.blend")
    scenes.make_cornell(path, 1, welded=True, light_drop_mm=2.8)
    bpy.ops.wm.open_mainfile(filepath=path)
    obs = [o for o in bpy.context.scene.objects if o.type == "MESH" and o.name != "Light"]
    r1 = cycles_bake(bpy, obs, samples=4096, seed=1)
    r2 = cycles_bake(bpy, obs, samples=4096, seed=2)
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    st = BakeSettings.from_scene(bpy.context.scene, domain="POINT", show_in_viewport=False)
    bake(bpy.context.scene, settings=st)
    X = np.concatenate([color_array(o.data, st.attribute_name)[:, :3] for o in obs]).astype(np.float64)
    A = np.concatenate([r1[o.name] for o in obs])
    B = np.concatenate([r2[o.name] for o in obs])
    R = 0.5 * (A + B)
    err = float(np.sqrt(max(np.mean((X - A) * (X - B)), 0.0)) / R.mean())
    ratio = float(X.mean() / R.mean())
    print(f"\n[accuracy] coarse Cornell box: noise-corrected RMSE {err:.4f}, add-on/Cycles {ratio:.4f}")
    assert err < 0.145 and ratio > 0.945, f"relative RMSE {err:.4f}, add-on/Cycles {ratio:.4f}"
