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
