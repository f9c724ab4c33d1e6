"""Substructuring: elements receive light; the patches' corners are reconstructed from them."""
import numpy as np
import pytest

from radiosity_addon.core import corner_radiance, solve
from radiosity_addon.core.elements import subdivide
from test_core_solve import box_room


def corner_table(sc, colors):
    """{(rounded position, normal): mean color} for every corner."""
    pos = np.round(sc.tri_vertices.reshape(-1, 3), 6)
    nrm = np.round(np.repeat(sc.normal, 3, axis=0), 6)
    key = np.concatenate([pos, nrm], 1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    vals = np.zeros((len(uniq), 3))
    np.add.at(vals, inv.ravel(), colors.reshape(-1, 3))
    cnt = np.bincount(inv.ravel(), minlength=len(uniq))
    return {tuple(k): v / c for k, v, c in zip(uniq, vals, cnt)}


def test_subdivision_preserves_area_and_corners():
    sc = box_room(1)
    m = subdivide(sc, 0.3)
    assert m.scene.n_triangles == sc.n_triangles * 25          # ceil(sqrt(2) / 0.3) = 5 per edge
    np.testing.assert_allclose(np.bincount(m.parent, m.scene.area), sc.area)
    np.testing.assert_allclose(m.scene.normal, sc.normal[m.parent], atol=1e-12)
    ce = m.corner_element
    assert np.all((m.scene.triangles[ce] == sc.triangles[:, :, None]).any(2))
    with pytest.raises(ValueError, match="element_size"):
        subdivide(sc, 0.0)
    with pytest.raises(ValueError, match="elements"):
        subdivide(sc, 1e-4)


def test_elements_improve_coarse_corners():
    coarse = box_room(1)                     # one quad per wall: corners see patch averages
    fine = box_room(8)
    ref = corner_table(fine, corner_radiance(fine, solve(fine, tolerance=1e-3, seed=1), samples=512))
    plain = corner_table(coarse, corner_radiance(coarse, solve(coarse, tolerance=1e-3, seed=1), samples=512))
    sub = corner_table(coarse, corner_radiance(
        coarse, solve(coarse, tolerance=1e-3, seed=1, element_size=0.125), samples=512))
    keys = [k for k in plain if k in ref]
    assert len(keys) >= 20
    e_plain = np.mean([np.abs(plain[k] - ref[k]).mean() for k in keys])
    e_sub = np.mean([np.abs(sub[k] - ref[k]).mean() for k in keys])
    assert e_sub < 0.6 * e_plain, (e_plain, e_sub)


def test_element_solution_is_per_patch():
    sc = box_room(2)
    sol = solve(sc, tolerance=1e-3, element_size=0.2)
    assert sol.radiance.shape == (sc.n_triangles, 3)
    assert sol.stats["elements"] > sc.n_triangles
    infos = []
    solve(sc, tolerance=1e-2, element_size=0.2, progress=lambda i: infos.append(i.radiance().shape))
    assert infos and all(s == (sc.n_triangles, 3) for s in infos)


def test_element_corners_are_shaded_where_cycles_shades_their_parent_s_corners():
    """Cycles' vertex bake evaluates a face corner 1e-4 of its coordinates toward the
    centroid of *its own* triangle, and starts its shadow rays off the smooth surface
    that triangle's corner normals describe.  An element on a parent's corner took its
    small element's centroid and surface instead: on the one-quad Cornell box with
    smooth blocks the tall block's side corner on its top edge saw the light past the
    edge (0.57 where the parent's point, under the edge, gets 0.28), and the box was
    8.9 % off Cycles per vertex (6.5 % now)."""
    from radiosity_addon.core.direct import terminator_lift
    from radiosity_addon.core.geometry import PatchScene
    from radiosity_addon.core.reconstruct import _cycles_corners, _lift

    V = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.5, 0.3]])
    cn = np.array([[[0.3, 0.1, 1.0], [-0.2, 0.4, 1.0], [0.1, -0.3, 1.0]]])
    sc = PatchScene(V, [[0, 1, 2]], [[0.5] * 3], [[0.0] * 3], corner_normal=cn / np.linalg.norm(cn, axis=2, keepdims=True))
    m = subdivide(sc, 0.25)
    el = m.scene
    tris = np.arange(el.n_triangles)
    q_el = _cycles_corners(el, tris)
    q_parent = _cycles_corners(sc, [0])[0]
    checked = 0
    for k in range(3):                       # the element corner on each parent corner
        e, j = np.argwhere(np.all(np.abs(el.tri_vertices - V[k]) < 1e-12, axis=2))[0]
        np.testing.assert_allclose(q_el[e, j], q_parent[k], atol=1e-12)
        checked += 1
    assert checked == 3
    # inside the parent, elements' corners keep their own nudge (they are not written)
    # and every point's shadow-ray lift is the parent face's smooth surface
    P = el.tri_vertices.mean(axis=1)
    np.testing.assert_allclose(_lift(el, tris, P), terminator_lift(sc, np.zeros(len(tris), np.int64), P),
                               atol=1e-12)
    assert np.abs(_lift(el, tris, P)).max() > 0
