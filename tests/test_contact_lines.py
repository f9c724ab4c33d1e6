"""Where objects meet: per-vertex checks against Cycles at contact lines (issue 12).

Three scenes built as a user would model them, none of whose grids follow the other
objects: a rotated box standing on a floor, a wall standing on the ground, a box pushed
against a wall.  Lit by a sun or a lamp and a sky, baked at the default quality.

For each scene, the vertices on the contact line (the foot of the box or wall, the floor
and wall vertices right beside it, outside the solid) are compared one by one with the
mean of two Cycles bakes (seeds 1 and 2), relative to the mean brightness of the vertex's
object: ``|X - R| / mean(R_object)``.  The references' own noise at those vertices is
printed and added to the allowance, so the check is on the bake, not on Cycles' noise.
Before the shade stage was reworked (near hits, Cycles' shading-point rules, contact
corners) the box's foot row was 20-30 % off and these failed.

    pytest -s tests/test_contact_lines.py     # prints the numbers
"""

import math

import numpy as np
import pytest

from conftest import color_array, diffuse, grid_mesh

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from cycles_ref import cycles_bake  # noqa: E402

#: Cycles' samples per vertex and seed (two seeds): per-vertex noise about 1 % there.
SAMPLES = 2048
#: a contact vertex may be this far off Cycles, relative to its object's mean brightness
#: (issue 12's target), plus twice the references' own noise at that vertex
TOL_VERTEX = 0.05
#: ... and the contact vertices' mean error at most this
TOL_MEAN = 0.025


def _sky(bpy, color=(0.45, 0.55, 0.75), strength=1.0):
    world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world = world
    if world.node_tree is None:
        world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*color, 1.0)
    bg.inputs["Strength"].default_value = strength


def _light(bpy, kind, loc=(0, 0, 2), rot=(0, 0, 0), **props):
    ld = bpy.data.lights.new("Light", kind)
    for k, v in props.items():
        setattr(ld, k, v)
    ob = bpy.data.objects.new("Light", ld)
    ob.location, ob.rotation_euler = loc, rot
    bpy.context.scene.collection.objects.link(ob)


def _cube(bpy, name, location, size, rot_z=0.0, cuts=3, color=(0.6, 0.6, 0.6)):
    """A closed, flat-shaded box (one welded mesh, bottom included), its sides cut
    ``cuts`` times, scaled to ``size`` and turned ``rot_z`` about its vertical axis; the
    transform is applied, so its vertices are in world space."""
    import bmesh

    me = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=cuts, use_grid_fill=True)
    M = np.diag([*size, 1.0])
    c, s = math.cos(rot_z), math.sin(rot_z)
    R = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    T = np.eye(4)
    T[:3, 3] = location
    from mathutils import Matrix

    bmesh.ops.transform(bm, matrix=Matrix((T @ R @ M).tolist()), verts=bm.verts[:])
    return _bmesh_object(bpy, name, me, bm, color)


def _bmesh_object(bpy, name, me, bm, color):
    """The bmesh ``bm`` written to the mesh ``me`` (and freed), as a new object in the
    scene with a diffuse material of ``color``."""
    bm.to_mesh(me)
    bm.free()
    me.update()
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    me.materials.append(diffuse(bpy, name, color))
    return ob


def _verts(ob):
    co = np.empty(len(ob.data.vertices) * 3, np.float32)
    ob.data.vertices.foreach_get("co", co)
    M = np.array(ob.matrix_world)
    return co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]


def _inside_box(p, center, size, rot_z, pad=0.0):
    """(N,) bool: points inside the turned box's footprint grown by ``pad``."""
    c, s = math.cos(-rot_z), math.sin(-rot_z)
    d = p[:, :2] - np.asarray(center[:2])
    loc = d @ np.array([[c, s], [-s, c]])
    return np.all(np.abs(loc) <= np.asarray(size[:2]) / 2 + pad, axis=1)


def _bake(bpy, objects):
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    st = BakeSettings.from_scene(bpy.context.scene, domain="POINT", show_in_viewport=False)
    bake(bpy.context.scene, settings=st)
    return {o.name: color_array(o.data, st.attribute_name)[:, :3].astype(np.float64) for o in objects}


def check_contact(bpy, objects, contact, label):
    """Bake the add-on and Cycles (two seeds) and check the ``contact`` vertices
    ({object name: (V,) bool}) one by one; returns the per-vertex errors."""
    r1 = cycles_bake(bpy, objects, samples=SAMPLES, seed=1)
    r2 = cycles_bake(bpy, objects, samples=SAMPLES, seed=2)
    x = _bake(bpy, objects)
    errs, noises = [], []
    for ob in objects:
        m = contact.get(ob.name)
        if m is None or not m.any():
            continue
        R = 0.5 * (r1[ob.name] + r2[ob.name])
        level = R.sum(axis=1).mean()
        err = np.abs(x[ob.name] - R).sum(axis=1)[m] / level
        noise = np.abs(r1[ob.name] - r2[ob.name]).sum(axis=1)[m] / (2 * level)
        worst = int(np.argmax(err))
        print(f"\n[contact] {label} {ob.name}: {m.sum()} contact vertices, mean error "
              f"{err.mean():.4f}, worst {err[worst]:.4f} (Cycles noise there {noise[worst]:.4f}, "
              f"mean {noise.mean():.4f}); object mean ratio "
              f"{x[ob.name].mean() / R.mean():.4f}")
        errs.append(err)
        noises.append(noise)
    err, noise = np.concatenate(errs), np.concatenate(noises)
    assert err.mean() < TOL_MEAN + noise.mean(), f"{label}: mean contact error {err.mean():.4f}"
    bad = err > TOL_VERTEX + 2 * noise
    assert not bad.any(), (f"{label}: {bad.sum()} of {len(err)} contact vertices off by more than "
                           f"{TOL_VERTEX:.0%} (worst {err.max():.4f})")
    return err


def test_turned_box_on_a_floor_whose_grid_does_not_follow_it(bpy_clean):
    """A box turned 25 degrees on a 12 x 12 floor: its base cuts floor cells diagonally,
    some floor vertices are buried under it, and the box's bottom row of vertices lies on
    the floor.  Sun and sky."""
    bpy = bpy_clean
    floor = grid_mesh(bpy, "Floor", (-1.5, -1.5, 0), (3, 0, 0), (0, 3, 0), 12,
                      diffuse(bpy, "Floor", (0.7, 0.7, 0.7)))
    center, size, rot = (0.11, -0.07, 0.3), (0.7, 0.5, 0.6), math.radians(25)
    cube = _cube(bpy, "Box", center, size, rot_z=rot)
    _light(bpy, "SUN", rot=(0.8, 0.2, 2.0), energy=3.0, angle=0.05)
    _sky(bpy)
    p_box, p_floor = _verts(cube), _verts(floor)
    foot = p_box[:, 2] < 1e-6
    near = (_inside_box(p_floor, center, size, rot, pad=0.3)
            & ~_inside_box(p_floor, center, size, rot, pad=0.0))
    check_contact(bpy, [floor, cube], {"Box": foot, "Floor": near}, "turned box")
    # Floor vertices buried under the box get no light, as in Cycles (its rays from there
    # meet the box's inside); before, they took a few percent of the lit floor.
    buried = _inside_box(p_floor, center, size, rot, pad=-0.02)
    assert buried.sum() >= 4
    x = color_array(floor.data, "Radiosity")[:, :3]
    ref = cycles_bake(bpy, [floor], samples=64, seed=1)["Floor"]
    assert np.all(ref[buried] < 1e-6) and np.all(x[buried] == 0.0), x[buried]


def test_wall_standing_on_the_ground(bpy_clean):
    """A 10 cm thick wall on a ground grid that does not follow it (the wall's foot runs
    across ground cells), one side in the sun, the other in the sky's light only."""
    bpy = bpy_clean
    ground = grid_mesh(bpy, "Ground", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 14,
                       diffuse(bpy, "Ground", (0.6, 0.55, 0.5)))
    center, size, rot = (0.05, 0.13, 0.6), (2.6, 0.1, 1.2), math.radians(8)
    wall = _cube(bpy, "Wall", center, size, rot_z=rot, cuts=5, color=(0.7, 0.7, 0.7))
    _light(bpy, "SUN", rot=(0.9, 0.0, 0.4), energy=3.0, angle=0.05)
    _sky(bpy)
    p_wall, p_ground = _verts(wall), _verts(ground)
    foot = p_wall[:, 2] < 1e-6
    near = (_inside_box(p_ground, center, size, rot, pad=0.35)
            & ~_inside_box(p_ground, center, size, rot, pad=0.0))
    check_contact(bpy, [ground, wall], {"Wall": foot, "Ground": near}, "wall on ground")


def test_box_pushed_against_a_wall(bpy_clean):
    """A box standing on the floor and touching the back wall of a room corner lit by a
    lamp: contact lines on the floor and on the wall, and a three-surface corner."""
    bpy = bpy_clean
    floor = grid_mesh(bpy, "Floor", (-1.5, -1.5, 0), (3, 0, 0), (0, 3, 0), 11,
                      diffuse(bpy, "Floor", (0.7, 0.7, 0.7)))
    back = grid_mesh(bpy, "Back", (-1.5, 1.5, 0), (3, 0, 0), (0, 0, 2), 9,
                     diffuse(bpy, "Back", (0.75, 0.7, 0.6)))              # faces -y
    size = (0.6, 0.5, 0.55)
    center = (0.23, 1.5 - size[1] / 2, size[2] / 2)
    cube = _cube(bpy, "Box", center, size, color=(0.5, 0.6, 0.7))
    _light(bpy, "POINT", loc=(-0.4, 0.2, 1.6), energy=250.0, shadow_soft_size=0.1)
    _sky(bpy, strength=0.3)
    p_box, p_floor, p_back = _verts(cube), _verts(floor), _verts(back)
    foot = (p_box[:, 2] < 1e-6) | (p_box[:, 1] > 1.5 - 1e-6)
    # Outside the box: floor vertices around its foot, wall vertices around its back.
    lo, hi = np.asarray(center) - np.asarray(size) / 2, np.asarray(center) + np.asarray(size) / 2
    pad = 0.3
    near_floor = (np.all((p_floor[:, :2] >= lo[:2] - pad) & (p_floor[:, :2] <= hi[:2] + pad), axis=1)
                  & ~np.all((p_floor[:, :2] >= lo[:2]) & (p_floor[:, :2] <= hi[:2]), axis=1))
    xz = p_back[:, [0, 2]]
    near_back = (np.all((xz >= lo[[0, 2]] - pad) & (xz <= hi[[0, 2]] + pad), axis=1)
                 & ~np.all((xz >= lo[[0, 2]]) & (xz <= hi[[0, 2]]), axis=1))
    check_contact(bpy, [floor, back, cube], {"Box": foot, "Floor": near_floor, "Back": near_back},
                  "box against wall")
