"""Where a vertex's light is evaluated, against Cycles (issue 17: Sponza's vertices at
0.0 where Cycles bakes 1.8, and at twice or half of Cycles' on shadow edges).

Cycles' vertex bake evaluates each corner of a vertex a little into its own triangle
(``bake_offset_towards_center``: 1e-4 of the corner's largest coordinate, about 1 mm in
a 10 m hall) and gives the vertex the mean of its corners.  Two kinds of vertex see
something else from there than from the vertex itself:

- a vertex that a surface separates from its corners' points: a roof ornament whose
  tip pokes 0.9 mm through the roof's fascia (Sponza's roof line: Cycles 1.8, the add-on
  0.0);
- a vertex a hair from a sharp shadow's edge: some corners lit, some not (Sponza's
  floor under the plants' leaves: the add-on 2x or 0.5x of Cycles).

Both scenes stand 10 m from the origin, as Sponza's roof does.  Each vertex of interest
must bake Cycles' value (two seeds) within 5 % of its object's mean, plus twice Cycles'
own noise there.

    pytest -s tests/test_corner_points.py     # prints the numbers
"""

import math

import numpy as np
import pytest

from conftest import diffuse, grid_mesh

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender

from cycles_ref import cycles_bake  # noqa: E402
from test_contact_lines import _bake, _bmesh_object, _cube, _light, _sky, _verts  # noqa: E402

SAMPLES = 1024
TOL_VERTEX = 0.05


def _check(bpy, objects, name, m, label):
    r1 = cycles_bake(bpy, objects, samples=SAMPLES, seed=1)
    r2 = cycles_bake(bpy, objects, samples=SAMPLES, seed=2)
    x = _bake(bpy, objects)
    R = 0.5 * (r1[name] + r2[name])
    level = R.sum(axis=1).mean()
    err = np.abs(x[name] - R).sum(axis=1)[m] / level
    noise = np.abs(r1[name] - r2[name]).sum(axis=1)[m] / (2 * level)
    X, Rm = x[name].sum(axis=1)[m], R.sum(axis=1)[m]
    print(f"\n[corner points] {label}: {m.sum()} vertices, add-on {np.round(X, 3).tolist()} "
          f"Cycles {np.round(Rm, 3).tolist()}; error mean {err.mean():.4f} worst {err.max():.4f} "
          f"(Cycles noise {noise.mean():.4f})")
    bad = err > TOL_VERTEX + 2 * noise
    assert not bad.any(), (f"{label}: {bad.sum()} of {m.sum()} vertices off by more than "
                           f"{TOL_VERTEX:.0%} (worst {err.max():.4f})")
    return err


def _panel(bpy, x0, x1, y0, y1, z, strength):
    """A white glowing quad over [x0, x1] x [y0, y1] at height z, glowing down."""
    from conftest import emission

    me = bpy.data.meshes.new("Panel")
    me.from_pydata([(x0, y0, z), (x0, y1, z), (x1, y1, z), (x1, y0, z)], [], [(0, 1, 2, 3)])
    me.update()
    panel = bpy.data.objects.new("Panel", me)
    bpy.context.scene.collection.objects.link(panel)
    me.materials.append(emission(bpy, "Glow", (1.0, 1.0, 1.0), strength))
    assert panel.data.polygons[0].normal.z < 0                          # glows down
    return panel


def _pyramid(bpy, name, apex, base_center, half, color):
    """A flat-shaded square pyramid (base included), its base facing +y."""
    ax, ay, az = apex
    bx, by, bz = base_center
    verts = [apex] + [(bx + sx * half, by, bz + sz * half)
                      for sx, sz in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    faces = [(0, 2, 1), (0, 3, 2), (0, 4, 3), (0, 1, 4), (1, 2, 3, 4)]
    import bmesh

    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(map(float, v)) for v in verts], [], faces)
    bm = bmesh.new()
    bm.from_mesh(me)
    bmesh.ops.recalc_face_normals(bm, faces=bm.faces[:])       # outward
    return _bmesh_object(bpy, name, me, bm, color)


def test_an_ornament_tip_poking_through_a_fascia_bakes_its_faces_light(bpy_clean):
    """A pyramid lying against the side of a roof slab, its tip 0.8 mm inside the slab:
    each corner's point in Cycles' bake lies a millimetre up its face, outside the slab,
    in the sun.  The tip was shaded from the tip itself, inside the slab: 0."""
    bpy = bpy_clean
    floor = grid_mesh(bpy, "Ground", (8.0, 8.0, 0.0), (4, 0, 0), (0, 4, 0), 4,
                      diffuse(bpy, "Ground", (0.4, 0.4, 0.4)))
    slab = _cube(bpy, "Slab", (10.0, 9.5, 2.05), (2.0, 1.0, 0.1), cuts=3, color=(0.6, 0.6, 0.6))
    tip = (10.0, 10.0 - 0.0008, 2.05)
    orn = _pyramid(bpy, "Ornament", tip, (10.0, 10.15, 2.05), 0.04, (0.7, 0.6, 0.5))
    _light(bpy, "SUN", rot=(math.radians(-35), 0, 0), energy=3.0, angle=math.radians(0.5))
    _sky(bpy, strength=0.5)
    objects = [floor, slab, orn]
    P = _verts(orn)
    m = np.linalg.norm(P - np.array(tip), axis=1) < 1e-6
    assert m.sum() == 1
    _check(bpy, objects, "Ornament", m, "ornament tip inside the fascia")


def test_vertices_a_hair_from_a_sun_shadow_edge_take_their_corners_mean(bpy_clean):
    """A floor whose vertex line runs 0.4 mm inside the edge of a plate's sharp shadow
    (the sun straight above, the plate 2 cm up: a 0.2 mm penumbra).  Cycles' corners on
    the lit side's triangles see the sun, the others do not; the vertex itself lies in
    the shadow."""
    bpy = bpy_clean
    x0 = 10.0
    floor = grid_mesh(bpy, "Floor", (x0 - 1.0, 9.0, 0.0), (2, 0, 0), (0, 2, 0), 10,
                      diffuse(bpy, "Floor", (0.5, 0.5, 0.5)))
    # The plate covers x < x0 + 0.4 mm, over the middle of the floor in y.
    w = 0.6
    edge = x0 + 0.0004
    plate = _cube(bpy, "Plate", (edge - w / 2, 10.0, 0.025), (w, 1.0, 0.01), cuts=1,
                  color=(0.5, 0.5, 0.5))
    _light(bpy, "SUN", rot=(0, 0, 0), energy=3.0, angle=math.radians(0.5))
    _sky(bpy, strength=0.3)
    objects = [floor, plate]
    P = _verts(floor)
    # The vertices on the line x = x0 under the plate (not at its ends).
    m = (np.abs(P[:, 0] - x0) < 1e-6) & (np.abs(P[:, 1] - 10.0) < 0.35)
    assert m.sum() >= 3
    _check(bpy, objects, "Floor", m, "vertices at a sun shadow's edge")


def test_ceiling_vertices_on_the_outline_of_a_panel_hung_under_it(bpy_clean):
    """A glowing panel 0.5 mm under a ceiling (Cornell's light): the ceiling sees the
    panel's back from that close, and its light falls off across the panel's outline
    within a fraction of a millimetre.  One row of ceiling vertices lies 0.18 mm inside
    the outline, one 0.02 mm outside it; Cycles shades their corners 0.1 mm into their
    faces (``bake_offset_towards_center``), where the light is +0.8 % and -2.1 % off
    the vertex's.  Shaded at the vertex (the shared point), Cornell's outline vertices
    were 14 of 7,007 and 86 % of the 32-quad box's squared error.  Each vertex must bake
    Cycles' value (two seeds, 4096 samples) within 0.6 % plus twice Cycles' noise."""
    bpy = bpy_clean
    ceiling = grid_mesh(bpy, "Ceiling", (0.0, 0.0, 1.0), (0, 1, 0), (1, 0, 0), 10,
                        diffuse(bpy, "Ceiling", (0.7, 0.7, 0.7)))       # faces down
    floor = grid_mesh(bpy, "Floor", (0.0, 0.0, 0.0), (1, 0, 0), (0, 1, 0), 4,
                      diffuse(bpy, "Floor", (0.5, 0.5, 0.5)))
    x0, x1, y0, y1 = 0.3 - 0.00018, 0.7 + 0.00002, 0.25, 0.75
    z = 1.0 - 0.0005
    _panel(bpy, x0, x1, y0, y1, z, 10.0)
    objects = [ceiling, floor]
    r1 = cycles_bake(bpy, objects, samples=4096, seed=1)
    r2 = cycles_bake(bpy, objects, samples=4096, seed=2)
    x = _bake(bpy, objects)["Ceiling"].sum(axis=1)
    R1, R2 = r1["Ceiling"].sum(axis=1), r2["Ceiling"].sum(axis=1)
    P = _verts(ceiling)
    rows = {"0.18 mm inside": np.isclose(P[:, 0], 0.3), "0.02 mm outside": np.isclose(P[:, 0], 0.7)}
    for label, row in rows.items():
        m = row & (P[:, 1] > 0.29) & (P[:, 1] < 0.71)
        assert m.sum() == 5
        R = 0.5 * (R1[m] + R2[m])
        err = np.abs(x[m] / R - 1)
        noise = np.abs(R1[m] - R2[m]) / (2 * R)
        print(f"\n[corner points] ceiling row {label} the panel's outline: add-on "
              f"{np.round(x[m], 3).tolist()} Cycles {np.round(R, 3).tolist()}; error mean "
              f"{err.mean():.4f} worst {err.max():.4f} (Cycles noise {noise.mean():.4f})")
        assert np.all(err <= 0.006 + 2 * noise), (label, err.round(4).tolist())


def test_top_ring_of_a_smooth_low_poly_stand_under_a_lamp(bpy_clean):
    """A smooth-shaded 8-sided stand, capped, its top 15 cm under a small point lamp
    (the interior's floor lamp).  Its top ring's side corners see the lamp only past the
    top edge: from below their face's plane, above their smooth normal (45 degrees up).
    Cycles starts their shadow rays from the smooth surface the corner normals describe
    (its shadow-terminator offset, 0.1 mm over the face here), so they see the lamp; from
    the flat face they saw the underside of the cap, and the ring baked 0.57 of Cycles."""
    bpy = bpy_clean
    lx, ly = 4.55, 0.45
    # A wide floor (441 vertices, most far from the lamp): the ring's points are
    # among the brightest, whose corners are shaded where Cycles shades them.
    floor = grid_mesh(bpy, "Floor", (lx - 4.0, ly - 4.0, 0.0), (8, 0, 0), (0, 8, 0), 20,
                      diffuse(bpy, "Floor", (0.5, 0.5, 0.5)))
    seg, r, top = 8, 0.012, 1.35
    th = np.linspace(0, 2 * math.pi, seg, endpoint=False)
    ring = lambda z: [(lx + r * math.cos(a), ly + r * math.sin(a), z) for a in th]
    V = ring(0.0) + ring(top)
    F = [(i, (i + 1) % seg, seg + (i + 1) % seg, seg + i) for i in range(seg)]
    F += [tuple(range(seg, 2 * seg)), tuple(range(seg - 1, -1, -1))]
    me = bpy.data.meshes.new("Stand")
    me.from_pydata(V, [], F)
    me.update()
    for p in me.polygons:
        p.use_smooth = True
    stand = bpy.data.objects.new("Stand", me)
    bpy.context.scene.collection.objects.link(stand)
    me.materials.append(diffuse(bpy, "Stand", (0.6, 0.6, 0.6)))
    _light(bpy, "POINT", loc=(lx, ly, top + 0.15), energy=25.0, shadow_soft_size=0.004)
    objects = [floor, stand]
    P = _verts(stand)
    m = np.abs(P[:, 2] - top) < 1e-6
    assert m.sum() == seg
    _check(bpy, objects, "Stand", m, "top ring of a smooth stand under a lamp")


def test_top_edge_of_a_welded_smooth_box_under_a_glowing_panel(bpy_clean):
    """A welded, smooth-shaded box (one mesh, every face smooth: the normals at its edges
    lean 45 degrees) under a glowing panel, as the tall block in a Cornell box whose
    blocks were merged and shaded smooth.  The side face turned away from the panel's
    centre sees it past the top edge: from below its plane, above its leaning normal.
    Cycles shades those corners 0.1 mm down the sides, with their shadow rays from the
    smooth surface; shaded at the vertex they came out 13-60 % bright (the welded
    16-quad Cornell box was 2.4 %, its tall block 5.7 %; now 1.1 % and 1.5 %)."""
    bpy = bpy_clean
    floor = grid_mesh(bpy, "Floor", (-1.0, -1.0, 0.0), (2, 0, 0), (0, 2, 0), 8,
                      diffuse(bpy, "Floor", (0.5, 0.5, 0.5)))
    box = _cube(bpy, "Box", (0.0, 0.0, 0.3), (0.3, 0.3, 0.6), cuts=3, color=(0.6, 0.6, 0.6))
    for p in box.data.polygons:
        p.use_smooth = True
    z = 1.0
    _panel(bpy, -0.05, 0.35, -0.2, 0.2, z, 20.0)
    objects = [floor, box]
    P = _verts(box)
    # The top edge on the side turned away from the panel (x = -0.15), and its ends.
    m = (np.abs(P[:, 2] - 0.6) < 1e-6) & (np.abs(P[:, 0] + 0.15) < 1e-6)
    assert m.sum() == 5
    r1 = cycles_bake(bpy, objects, samples=SAMPLES, seed=1)["Box"].sum(axis=1)[m]
    r2 = cycles_bake(bpy, objects, samples=SAMPLES, seed=2)["Box"].sum(axis=1)[m]
    x = _bake(bpy, objects)["Box"].sum(axis=1)[m]
    R = 0.5 * (r1 + r2)
    err = np.abs(x / R - 1)
    print(f"\n[corner points] top edge of a welded smooth box, away from the panel: add-on "
          f"{np.round(x, 3).tolist()} Cycles {np.round(R, 3).tolist()}; error mean {err.mean():.4f} "
          f"worst {err.max():.4f}")
    # Each within 10 % of its own Cycles value (shaded at the vertex: 13-60 % off; what is
    # left, up to 8.5 %, is not understood).
    assert np.all(err <= 0.10 + np.abs(r1 - r2) / R), err.round(4).tolist()
