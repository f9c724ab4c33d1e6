"""Two-sided reflection (``PatchScene(two_sided=True)``): a face reflects on both sides,
as Cycles' diffuse shader does, so which way a plane's normal points does not change the
light it bounces onto the rest of the scene."""
import numpy as np
import pytest

from radiosity_addon.core import PatchScene, PointLight, scenes, solve
from radiosity_addon.core.reconstruct import corner_radiance

FLOOR_V, FLOOR_T = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 8, 8)   # faces up
NF = len(FLOOR_T)


def floor_and_ceiling(ceiling_faces_down, two_sided):
    """A floor and a ceiling plane 1 above it, a point light between them."""
    u, v = ([0, 2, 0], [2, 0, 0]) if ceiling_faces_down else ([2, 0, 0], [0, 2, 0])
    cv, ct = scenes.grid([-1, -1, 1], u, v, 8, 8)
    T = NF + len(ct)
    return PatchScene(np.vstack([FLOOR_V, cv]), np.vstack([FLOOR_T, ct + len(FLOOR_V)]),
                      np.full((T, 3), 0.8), np.zeros((T, 3)),
                      lights=[PointLight([0, 0, 0.5], [100, 100, 100])], two_sided=two_sided)


def floor_light(sc, seeds=4):
    """Mean floor radiance over a few seeds: patch level and corners (final gather)."""
    patch, corner = [], []
    for seed in range(seeds):
        sol = solve(sc, tolerance=0.001, seed=seed, light_samples=256)
        patch.append(sol.radiance[:NF].mean())
        corner.append(corner_radiance(sc, sol, samples=64, final_gather=2, seed=seed)[:NF].mean())
    return np.mean(patch), np.mean(corner), sol


def test_a_plane_bounces_the_same_light_whichever_way_it_faces():
    down = floor_and_ceiling(True, True)
    up = floor_and_ceiling(False, True)
    assert down.normal[NF, 2] == -1 and up.normal[NF, 2] == 1
    p_down, c_down, s_down = floor_light(down)
    p_up, c_up, s_up = floor_light(up)
    # Measured: patch level 2.974 vs 2.975 (20 seeds, +-0.0025); corners 2.944 vs 2.953.
    assert abs(p_up / p_down - 1) < 0.01, (p_up, p_down)
    assert abs(c_up / c_down - 1) < 0.015, (c_up, c_down)
    # The ceiling's lit side is its back when it faces up: the bake shows the front (dark,
    # as Cycles bakes it), and the back's radiosity is what it bounces.
    assert s_up.stats["back_patches"] > 0
    assert s_up.radiosity[NF:].max() == 0.0
    lit_down = s_down.radiosity[NF:].mean()
    assert abs(s_up.back_radiosity[NF:].mean() / lit_down - 1) < 0.02
    # One-sided, the same upward plane absorbs the light: the floor gets only the lamp.
    p_one, c_one, _ = floor_light(floor_and_ceiling(False, False), seeds=1)
    assert p_one < 0.7 * p_down and c_one < 0.7 * c_down


def test_closed_box_has_no_back_patches_and_solves_bit_identically():
    """The backs of a closed room's walls face the void and nothing lights them there: no
    back patches, and the solve is the one-sided one, bit for bit."""
    one = scenes.closed_box(n=2, rho=0.6, emission=1.0)
    two = PatchScene(one.vertices, one.triangles, one.reflectance, one.emission, two_sided=True)
    a = solve(one, tolerance=0.01, seed=3)
    b = solve(two, tolerance=0.01, seed=3)
    assert b.stats["back_patches"] == 0
    assert np.array_equal(a.radiosity, b.radiosity)
    assert not b.back_radiosity.any()


def test_only_backs_that_see_other_surfaces_get_patches():
    # A closed cube (outward normals) on the floor: its faces' backs are inside it, and the
    # floor's underside sees only the void: no back patches.  A ceiling facing up: its
    # back sees the floor, and those are the only back patches.
    cube = scenes.merge(scenes._box_faces([-0.2, -0.2, 0.1], [0.2, 0.2, 0.5], 1, inward=False))
    cv, ct = scenes.grid([-1, -1, 1], [2, 0, 0], [0, 2, 0], 4, 4)
    V = np.vstack([FLOOR_V, cube[0], cv])
    T = np.vstack([FLOOR_T, cube[1] + len(FLOOR_V), ct + len(FLOOR_V) + len(cube[0])])
    lamp = [PointLight([0, 0, 0.8], [50, 50, 50])]
    n = NF + len(cube[1])
    sc = PatchScene(V[:len(FLOOR_V) + len(cube[0])], T[:n], np.full((n, 3), 0.5),
                    np.zeros((n, 3)), lights=lamp, two_sided=True)
    assert solve(sc, tolerance=0.01, seed=0).stats["back_patches"] == 0
    sc = PatchScene(V, T, np.full((len(T), 3), 0.5), np.zeros((len(T), 3)), lights=lamp,
                    two_sided=True)
    sol = solve(sc, tolerance=0.01, seed=0)
    assert sol.stats["back_patches"] == len(ct)
    assert not sol.back_radiosity[:n].any() and sol.back_radiosity[n:].min() > 0


@pytest.mark.parametrize("method", ["gauss-seidel"])
def test_matrix_solvers_say_they_ignore_two_sided(method):
    sc = floor_and_ceiling(False, True)
    sol = solve(sc, method=method, tolerance=1e-3, seed=0, rays_per_patch=256)
    assert "ignored" in sol.stats["two_sided"]
    assert sol.back_radiosity is None


def test_a_parent_back_is_the_mean_of_its_elements_that_have_backs():
    """Element Size with two sides: a big upward ceiling quad hangs far past the floor;
    the elements over the void get no back patch, and must not darken their parent's
    back (the parent's back is what those with a back patch reflect)."""
    cv, ct = scenes.grid([-6, -6, 1], [12, 0, 0], [0, 12, 0], 1, 1)        # faces up
    T = NF + len(ct)
    sc = PatchScene(np.vstack([FLOOR_V, cv]), np.vstack([FLOOR_T, ct + len(FLOOR_V)]),
                    np.full((T, 3), 0.8), np.zeros((T, 3)),
                    lights=[PointLight([0, 0, 0.5], [100, 100, 100])], two_sided=True)
    sol = solve(sc, tolerance=0.01, seed=1, element_size=1.0)
    emap, el = sol.elements
    ceil_el = np.flatnonzero(emap.parent >= NF)
    has_back = np.isin(ceil_el, el.backs)
    assert 0 < has_back.sum() < 0.5 * len(ceil_el)          # only those over the floor
    area = emap.scene.area[ceil_el]
    lit = (area[has_back] @ el.back_radiosity[ceil_el[has_back]]) / area[has_back].sum()
    parents = sol.back_radiosity[NF:]
    assert np.all(parents > 0)
    # The two triangles of the quad each hold half of the backed elements: their mean is
    # the backed elements' mean (measured 4.14 and 4.43 against 4.28; 0.36 when the
    # elements over the void counted as black).
    np.testing.assert_allclose(parents.mean(0), lit, rtol=0.05)
    assert parents.mean() > 2 * (area @ el.back_radiosity[ceil_el]).mean() / area.sum()


def _wall_on_floor(shift):
    """A wall (facing +x, at x = -0.6) standing on a floor whose cells are ``shift`` off
    the wall's line; a point light in front of the wall."""
    fv, ft = scenes.grid([-1.5 - shift, -1.5, 0], [3, 0, 0], [0, 3, 0], 30, 30)
    wv, wt = scenes.grid([-0.6, -1.5, 0], [0, 3, 0], [0, 0, 1.5], 30, 15)
    T = len(ft) + len(wt)
    rho = np.full((T, 3), 0.8)
    rho[len(ft):] = (0.2, 0.5, 0.8)
    return PatchScene(np.vstack([fv, wv]), np.vstack([ft, wt + len(fv)]), rho, np.zeros((T, 3)),
                      lights=[PointLight([-0.2, 0.1, 0.4], [40, 12, 4], radius=0.3)],
                      two_sided=True), len(ft)


def test_wall_foot_on_floor_cells_it_cuts_reads_the_lit_floor():
    """A floor triangle that runs under a wall (no vertex on the wall's line) has a corner
    behind the wall, in its shadow: interpolated, that corner darkened the floor the
    wall's foot sees (the bottom row was 15 % too dark against Cycles).  Now the gather
    takes the light at its hit points there: the foot matches the same wall on a floor
    with a vertex line under it."""
    foot = {}
    for shift in (0.05, 0.0):                      # cells cut by the wall / aligned with it
        sc, nf = _wall_on_floor(shift)
        sol = solve(sc, tolerance=0.01, seed=2)
        L = corner_radiance(sc, sol, samples=64, final_gather=2, gather_samples=256, seed=2)
        wall = L[nf:].reshape(-1, 3)
        at_foot = sc.vertices[sc.triangles[nf:].ravel(), 2] < 1e-9
        foot[shift] = wall[at_foot].mean()
    # Measured: 0.1393 against 0.1447 (0.1226 before: 15 % dark).  The 4 % left is the
    # indirect part at those hits, the cut face's patch average.
    assert abs(foot[0.05] / foot[0.0] - 1) < 0.06, foot


def _box_on_ground(emission=0.0, a=0.3):
    """A 1 m box (2 x 2 quads a side, turned by ``a``) standing on a 40 x 40 ground."""
    gv, gt = scenes.grid([-3, -3, 0], [6, 0, 0], [0, 6, 0], 40, 40)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    sides = [([0, 0, 0], [0, 1, 0], [1, 0, 0]), ([0, 0, 1], [1, 0, 0], [0, 1, 0]),
             ([0, 0, 0], [1, 0, 0], [0, 0, 1]), ([0, 1, 0], [0, 0, 1], [1, 0, 0]),
             ([0, 0, 0], [0, 0, 1], [0, 1, 0]), ([1, 0, 0], [0, 1, 0], [0, 0, 1])]
    V, Tr = [gv], [gt]
    for o, u, v in sides:
        vv, tt = scenes.grid(np.array(o) - [0.5, 0.5, 0], u, v, 2, 2)
        Tr.append(tt + sum(len(x) for x in V))
        V.append(vv @ R.T + [0.3, 0.2, 0])
    V, Tr = np.vstack(V), np.vstack(Tr)
    le = np.zeros((len(Tr), 3))
    le[len(gt):] = emission
    return PatchScene(V, Tr, np.full((len(Tr), 3), 0.6), le, lights=[],
                      sky=np.array([0.35, 0.5, 0.8]), two_sided=True), len(gt)


@pytest.mark.parametrize("glow", [0.0, 2.0])
def test_faces_pressed_together_get_only_each_others_glow(glow):
    """A box's bottom on the ground and the ground under it: light cannot get between
    them (Cycles bakes the bottom black; under a glowing box the ground shows what it
    reflects of the glow).  Their corner points, lifted off the surface, lay under the
    ground and saw the sky: the bottom came out rho x sky instead of 0."""
    sc, ng = _box_on_ground(glow)
    sol = solve(sc, tolerance=0.01, seed=0)
    L = corner_radiance(sc, sol, samples=16, final_gather=2, gather_samples=64, seed=0)
    bottom = np.flatnonzero(sc.normal[:, 2] < -0.99)
    assert len(bottom) == 8
    np.testing.assert_allclose(L[bottom], glow, atol=1e-12)
    # Ground vertices strictly inside the footprint (every corner pressed on the bottom).
    c = sc.vertices[sc.triangles[:ng]] - [0.3, 0.2, 0]
    a = 0.3
    loc = c[..., :2] @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    under = (np.abs(loc) < 0.45).all(axis=-1)
    assert under.sum() > 50
    np.testing.assert_allclose(L[:ng][under], 0.6 * glow, atol=1e-12)
    outside = (np.abs(loc) > 0.55).any(axis=-1)
    assert L[:ng][outside].min() > 0.1                     # the sky lights the ground
