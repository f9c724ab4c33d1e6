"""Direct light at corners against closed forms (no bpy)."""
import numpy as np
import pytest

from radiosity_addon.core import (AreaLight, PatchScene, PointLight, SpotLight, SunLight,
                                  corner_radiance, scenes, solve, vertex_radiance)

RHO = 0.5


def plane(n=8, size=2.0, z=0.0):
    v, t = scenes.grid([-size / 2, -size / 2, z], [size, 0, 0], [0, size, 0], n, n)
    return v, t


def scene_with(lights=(), sky=None, emit_parts=()):
    v, t = plane()
    T = len(t)
    return PatchScene(v, t, np.full((T, 3), RHO), np.zeros((T, 3)), lights=list(lights), sky=sky)


def corner_points(sc):
    return sc.tri_vertices.reshape(-1, 3)


def bake(sc, samples=64):
    sol = solve(sc, tolerance=1e-3, seed=0)
    return corner_radiance(sc, sol, samples=samples).reshape(-1, 3), sol


def test_point_light_inverse_square_and_cosine():
    P = np.array([100.0, 50.0, 25.0])
    pos = np.array([0.3, -0.2, 1.5])
    sc = scene_with([PointLight(pos, P)])
    L, _ = bake(sc)
    X = corner_points(sc)
    d = pos - X
    r = np.linalg.norm(d, axis=1)
    want = RHO / np.pi * P[None, :] / (4 * np.pi) * (d[:, 2] / r / r ** 2)[:, None]
    np.testing.assert_allclose(L, want, rtol=5e-3)


def test_sun_irradiance_is_strength_times_cosine():
    S = np.array([3.0, 2.0, 1.0])
    direction = np.array([0.3, 0.4, -1.0])
    sc = scene_with([SunLight(direction, S, angle=0.0)])
    L, _ = bake(sc)
    cos = -direction[2] / np.linalg.norm(direction)
    np.testing.assert_allclose(L, np.broadcast_to(RHO / np.pi * S * cos, L.shape), rtol=1e-6)
    # With an angle the unoccluded value is the same on average (the cone is small).
    L2, _ = bake(scene_with([SunLight(direction, S, angle=np.radians(10))]))
    np.testing.assert_allclose(L2.mean(0), L.mean(0), rtol=5e-3)


def _f_corner(a, b, c):
    """Howell B-3: differential element below the corner of a parallel a x b rectangle at c."""
    A, B = a / c, b / c
    return (A / np.sqrt(1 + A * A) * np.arctan(B / np.sqrt(1 + A * A))
            + B / np.sqrt(1 + B * B) * np.arctan(A / np.sqrt(1 + B * B))) / (2 * np.pi)


def test_area_light_square_matches_point_to_rectangle_factor():
    size, h, P = 0.8, 1.2, 40.0
    M = np.eye(4)
    M[:3, 3] = [0, 0, h]                       # emits toward -Z: down onto the plane
    sc = scene_with([AreaLight(M, "SQUARE", size, size, [P, P, P])])
    L, _ = bake(sc, samples=1024)
    X = corner_points(sc)
    Lrad = P / (np.pi * size * size)
    # Superpose the four rectangles that share the corner below X (signed where X lies
    # outside the light's footprint).
    F = np.zeros(len(X))
    for sx in (-1, 1):
        for sy in (-1, 1):
            ex = np.abs(sx * size / 2 - X[:, 0])
            ey = np.abs(sy * size / 2 - X[:, 1])
            F += _f_corner(ex, ey, h) * (np.sign(sx * size / 2 - X[:, 0]) * sx) * (np.sign(sy * size / 2 - X[:, 1]) * sy)
    want = RHO / np.pi * np.pi * Lrad * F
    rel = np.abs(L[:, 0] / want - 1)
    assert rel.max() < 0.02 and rel.mean() < 0.005, (rel.max(), rel.mean())


def test_disk_area_light_on_axis():
    R, h, P = 0.5, 1.0, 30.0
    M = np.eye(4)
    M[:3, 3] = [0, 0, h]
    sc = scene_with([AreaLight(M, "DISK", 2 * R, 2 * R, [P, P, P])])
    L, _ = bake(sc, samples=4096)
    X = corner_points(sc)
    on_axis = np.all(np.isclose(X[:, :2], 0), axis=1)
    assert on_axis.any()
    Lrad = P / (np.pi * np.pi * R * R)
    want = RHO / np.pi * np.pi * Lrad * R * R / (R * R + h * h)
    np.testing.assert_allclose(L[on_axis, 0], want, rtol=0.01)


def test_spot_cone_and_blend():
    pos = np.array([0.0, 0.0, 1.0])
    size = np.radians(60)
    sc = scene_with([SpotLight(pos, [100.0] * 3, direction=[0, 0, -1], spot_size=size, spot_blend=0.0)])
    L, _ = bake(sc)
    X = corner_points(sc)
    d = pos - X
    r = np.linalg.norm(d, axis=1)
    ang = np.arccos(d[:, 2] / r)
    point = RHO / np.pi * 100 / (4 * np.pi) * d[:, 2] / r ** 3
    inside, outside = ang < size / 2 - 0.01, ang > size / 2 + 0.01
    assert inside.any() and outside.any()
    np.testing.assert_allclose(L[inside, 0], point[inside], rtol=5e-3)
    assert np.all(L[outside] == 0)
    blended = scene_with([SpotLight(pos, [100.0] * 3, direction=[0, 0, -1], spot_size=size, spot_blend=1.0)])
    Lb, _ = bake(blended)
    assert np.all(Lb[inside, 0] <= L[inside, 0] + 1e-9)
    assert np.any(Lb[inside, 0] < 0.9 * L[inside, 0])


def test_sky_over_open_plane_and_occluder():
    sky = np.array([0.2, 0.4, 0.8])
    sc = scene_with(sky=sky)
    L, sol = bake(sc)
    np.testing.assert_allclose(L, np.broadcast_to(RHO * sky, L.shape), rtol=1e-9)
    # A box above the middle blocks part of the sky: darker below it, never brighter.
    v, t = plane()
    bv, bt, _ = scenes.merge(scenes._box_faces([-0.3, -0.3, 0.2], [0.3, 0.3, 0.5], 1, inward=False))
    V, Tr, part = scenes.merge([(v, t), (bv, bt)])
    T = len(Tr)
    sc2 = PatchScene(V, Tr, np.where(part[:, None] == 0, RHO, 0.0) * np.ones((T, 3)), np.zeros((T, 3)), sky=sky)
    sol2 = solve(sc2, tolerance=1e-3)
    L2 = corner_radiance(sc2, sol2, samples=256)[part == 0].reshape(-1, 3)
    X = sc2.tri_vertices[part == 0].reshape(-1, 3)
    centre = np.linalg.norm(X[:, :2], axis=1) < 0.2
    assert np.all(L2 <= RHO * sky + 1e-9)
    assert L2[centre, 2].mean() < 0.75 * RHO * sky[2]


def test_emissive_patch_direct_at_corners_matches_closed_form():
    """Unit square of radiance 1 at height 1 above a unit square: E(x) = pi * F_dA->A."""
    low = scenes.grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 6, 6)
    up = scenes.grid([0, 0, 1], [0, 1, 0], [1, 0, 0], 1, 1)
    sc = scenes.make_scene([low, up], [RHO, 0.0], [0.0, 1.0])
    sol = solve(sc, tolerance=1e-4, seed=0)
    L = corner_radiance(sc, sol, samples=2048)[sc.material_index == 0].reshape(-1, 3)
    X = sc.tri_vertices[sc.material_index == 0].reshape(-1, 3)
    F = sum(_f_corner(np.abs(cx - X[:, 0]), np.abs(cy - X[:, 1]), 1.0) for cx in (0, 1) for cy in (0, 1))
    want = RHO / np.pi * np.pi * 1.0 * F
    rel = np.abs(L[:, 0] / want - 1)
    assert rel.max() < 0.02 and rel.mean() < 0.005, (rel.max(), rel.mean())


def test_vertex_radiance_is_mean_of_corners_and_deterministic():
    sc = scene_with([PointLight([0, 0, 1], [50.0] * 3, radius=0.2)])
    sol = solve(sc, tolerance=1e-3)
    a = vertex_radiance(sc, sol, seed=3)
    b = vertex_radiance(sc, sol, seed=3)
    assert a.shape == (len(sc.vertices), 3) and np.array_equal(a, b)
    c = corner_radiance(sc, sol, seed=3)
    vid = sc.triangles.ravel()
    k = int(vid[0])
    np.testing.assert_allclose(a[k], c.reshape(-1, 3)[vid == k].mean(0))


def test_lights_only_scene_solves_and_bad_lights_rejected():
    sc = scene_with([SunLight([0, 0, -1], [1, 1, 1])])
    sol = solve(sc)            # nothing emits as a patch: the sun alone lights it
    assert np.all(sol.radiance > 0)
    with pytest.raises(ValueError, match="power"):
        PointLight([0, 0, 0], [-1, 0, 0])
    with pytest.raises(ValueError, match="direction"):
        SunLight([0, 0, 0], [1, 1, 1])
    with pytest.raises(ValueError, match="shape"):
        AreaLight(np.eye(4), "TRIANGLE", 1, 1, [1, 1, 1])
    with pytest.raises(ValueError, match="spot_size"):
        SpotLight([0, 0, 0], [1, 1, 1], spot_size=0.0)


@pytest.mark.parametrize("rho", [0.3, 0.6, 0.9])
def test_furnace_at_corners_with_final_gather(rho):
    """Every wall emits and reflects: L = Le / (1 - rho) at every corner, edges included
    (the adjacent emitting wall is found by the gather rays, MIS-weighted)."""
    from radiosity_addon.core import scenes as sc_mod
    sc = sc_mod.closed_box(n=4, rho=rho, emission=1.0)
    sol = solve(sc, tolerance=1e-4, rays_per_patch=1024)
    c = corner_radiance(sc, sol, samples=256, final_gather=2)
    assert np.abs(c * (1 - rho) - 1).max() < 0.01


def test_final_gather_matches_nodal_reconstruction_in_the_interior():
    """Away from edges both indirect reconstructions agree; final gather stays finite."""
    from test_core_solve import box_room
    sc = box_room(6)
    sol = solve(sc, tolerance=1e-3, seed=2)
    a = corner_radiance(sc, sol, samples=32)
    b = corner_radiance(sc, sol, samples=32, final_gather=True, gather_samples=512)
    assert np.all(np.isfinite(b))
    cen = sc.tri_vertices.mean(axis=1)
    interior = np.all((cen > 0.3) & (cen < 0.7) | (np.abs(sc.normal) > 0.5), axis=1)
    interior &= sc.emission.sum(1) == 0
    rel = np.abs(b[interior] - a[interior]).mean() / a[interior].mean()
    assert rel < 0.05, rel


def test_point_radius_disc_and_sphere_closed_forms():
    """Soft falloff: a disc of radius r facing the receiver, radiance P/(4 pi^2 r^2): on its
    axis E = P / (4 pi (r^2 + h^2)).  Soft falloff off: a sphere, which (fully visible)
    gives exactly the point's P cos / (4 pi d^2)."""
    P, r, h = 80.0, 0.3, 1.0
    X = np.array([[0.0, 0.0, 0.0]])
    N = np.array([[0.0, 0.0, 1.0]])
    k = np.arange(4096)
    from radiosity_addon.core.sampling import r_sequence
    u = r_sequence(k, np.zeros((len(k), 4)), 4)
    Xs, Ns = np.repeat(X, len(k), 0), np.repeat(N, len(k), 0)
    disc = PointLight([0, 0, h], [P] * 3, radius=r)
    _, _, E = disc.sample(Xs, Ns, u[:, :2])
    np.testing.assert_allclose(E[:, 0].mean(), P / (4 * np.pi * (r * r + h * h)), rtol=2e-3)
    # Off axis, the sphere equals the point light (fully visible, any receiver tilt).
    sphere = PointLight([0.4, -0.2, h], [P] * 3, radius=r, soft_falloff=False)
    Nt = np.repeat([[0.3, 0.0, 0.95]], len(k), 0)
    Nt /= np.linalg.norm(Nt, axis=1, keepdims=True)
    d, dist, E = sphere.sample(Xs, Nt, u[:, :2])
    c = sphere.position
    want = P / (4 * np.pi) * (c @ Nt[0]) / np.linalg.norm(c) ** 3
    np.testing.assert_allclose(E[:, 0].mean(), want, rtol=2e-3)
    # Shadow distances end on the sphere's surface.
    Y = d * dist[:, None]
    np.testing.assert_allclose(np.linalg.norm(Y - c, axis=1), r, rtol=1e-6)


def test_sample_table_grows_safely_across_threads():
    from concurrent.futures import ThreadPoolExecutor
    from radiosity_addon.core import sampling
    sizes = [5000 + 997 * k for k in range(16)]
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda K: [len(a) >= K for a in sampling.r4_table(K)], sizes))
    assert all(all(g) for g in got)


def test_loose_tolerance_does_not_darken_the_corner_colors():
    """The power left unshot comes back through the ambient term: a 30 % tolerance solve
    still bakes the furnace's L = Le / (1 - rho), though its patch values are dark."""
    rho = 0.6
    sc = scenes.closed_box(n=4, rho=rho, emission=1.0)
    sol = solve(sc, tolerance=0.3, rays_per_patch=64)
    target = 1.0 / (1 - rho)
    assert sol.radiance.mean() < 0.9 * target                      # the solve alone is dark
    assert sol.stats["hit_fraction"] == pytest.approx(1.0, abs=1e-9)  # closed box
    c = corner_radiance(sc, sol, samples=64, final_gather=2, gather_samples=128)
    assert abs(c.mean() / target - 1) < 0.01


def test_ambient_term_counts_only_the_power_that_lands_in_an_open_scene():
    """Open scene (a glowing quad over a floor): most shot power escapes, so the ambient
    term is scaled by the hit fraction, and a loose solve bakes what a tight one does."""
    v, t = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 8, 8)
    lv, lt = scenes.grid([-0.25, 0.25, 0.5], [0.5, 0, 0], [0, -0.5, 0], 1, 1)   # faces down
    verts = np.vstack([v, lv])
    tris = np.vstack([t, lt + len(v)])
    T = len(tris)
    em = np.zeros((T, 3))
    em[len(t):] = 5.0
    rho = np.full((T, 3), 0.8)
    sc = PatchScene(verts, tris, rho, em)
    loose = solve(sc, tolerance=0.5, seed=1)
    tight = solve(sc, tolerance=1e-4, seed=1)
    h = loose.stats["hit_fraction"]
    assert 0.2 < h < 0.9
    a = corner_radiance(sc, loose, samples=64)[:len(t)].mean()
    b = corner_radiance(sc, tight, samples=64)[:len(t)].mean()
    assert abs(a / b - 1) < 0.02
    # Cohen's closed-room term (hit fraction 1) would overshoot here.
    from radiosity_addon.core.solve import _ambient
    closed = _ambient(sc.reflectance[:len(t)], sc.area[:len(t)], np.pi * np.ones((len(t), 3)))
    opened = _ambient(sc.reflectance[:len(t)], sc.area[:len(t)], np.pi * np.ones((len(t), 3)), h)
    assert np.all(opened < 0.5 * closed)


def test_cosine_rays_resolve_the_corners_of_a_glowing_box():
    """At a room's corner the adjacent emitting walls are found by the cosine rays; with
    ``gather_samples`` of them (the default) even 32 light samples give 1 % everywhere."""
    sc = scenes.closed_box(n=4, rho=0.5, emission=1.0)
    sol = solve(sc, tolerance=1e-3, rays_per_patch=256)
    err = {}
    for mis in (None, 32):
        c = corner_radiance(sc, sol, samples=32, final_gather=2, gather_samples=256, mis_rays=mis)
        err[mis] = np.abs(c * 0.5 - 1).max()
    assert err[None] < 0.01
    assert err[32] > err[None]


def test_corner_work_is_split_for_every_core():
    """Small batches are split for every core, in chunks big enough that their fixed cost
    (about a millisecond each) does not dominate: chunks of 64 points took a third of the
    16-quad Cornell box's bake."""
    from radiosity_addon.core.direct import _chunks, _MIN_CHUNK_RAYS, _MIN_CHUNKS
    small = _chunks(1000, 64, 2)
    assert len(small) >= 2                                 # both cores of 2
    assert min(b - a for a, b in small) * 64 >= _MIN_CHUNK_RAYS
    assert len(_chunks(8 * _MIN_CHUNK_RAYS // 64, 64, 8)) == 8      # 8 cores
    assert len(_chunks(10 ** 5, 64, 2)) >= _MIN_CHUNKS      # up to 4 chunks a thread of 8
    assert len(_chunks(10, 64, 2)) == 1
    ch = _chunks(10 ** 6, 64, 2)
    assert max(b - a for a, b in ch) * 64 <= 1 << 17        # large: bounded chunks
    assert ch[0][0] == 0 and ch[-1][1] == 10 ** 6
    assert all(b == c for (_, b), (c, _) in zip(ch[:-1], ch[1:]))


def test_two_sided_emission_lights_both_sides_alike():
    """A down-facing glowing quad halfway between a floor and a ceiling: with
    ``two_sided_emission`` (Cycles' convention) the set-up is mirror-symmetric, so the
    ceiling bakes like the floor; one-sided, the ceiling only gets bounced light."""
    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 6, 6)            # up
    cv, ct = scenes.grid([-1, -1, 1], [0, 2, 0], [2, 0, 0], 6, 6)            # down
    lv, lt = scenes.grid([-0.25, -0.25, 0.5], [0, 0.5, 0], [0.5, 0, 0], 1, 1)  # down
    verts = np.vstack([fv, cv, lv])
    tris = np.vstack([ft, ct + len(fv), lt + len(fv) + len(cv)])
    T, nf = len(tris), len(ft)
    em = np.zeros((T, 3))
    em[2 * nf:] = 3.0
    rho = np.full((T, 3), 0.5)
    rho[2 * nf:] = 0.0
    means = {}
    for two in (True, False):
        sc = PatchScene(verts, tris, rho, em, two_sided_emission=two)
        sol = solve(sc, tolerance=1e-3, seed=4)
        c = corner_radiance(sc, sol, samples=64, final_gather=2, gather_samples=128)
        means[two] = c[:nf].mean(), c[nf:2 * nf].mean()
    floor, ceiling = means[True]
    assert abs(ceiling / floor - 1) < 0.03
    assert means[False][1] < 0.5 * means[False][0]
    assert means[False][0] < floor                        # the lit ceiling bounces light down


def test_back_emission_is_skipped_when_nothing_is_behind_an_emitter():
    from radiosity_addon.core.solve import _behind_any
    v, t = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 4, 4)
    lv, lt = scenes.grid([-0.25, -0.25, 0.5], [0, 0.5, 0], [0.5, 0, 0], 1, 1)   # faces down
    T = len(t)
    em = np.zeros((T + 2, 3))
    em[T:] = 1.0
    sc = PatchScene(np.vstack([v, lv]), np.vstack([t, lt + len(v)]), np.full((T + 2, 3), 0.5), em,
                    two_sided_emission=True)
    emitters = np.arange(T, T + 2)
    assert not _behind_any(sc, emitters)                 # the floor is in front of the light
    cv, ct = scenes.grid([-1, -1, 1], [0, 2, 0], [2, 0, 0], 2, 2)
    sc2 = PatchScene(np.vstack([v, lv, cv]), np.vstack([t, lt + len(v), ct + len(v) + len(lv)]),
                     np.full((T + 2 + len(ct), 3), 0.5), np.vstack([em, np.zeros((len(ct), 3))]),
                     two_sided_emission=True)
    assert _behind_any(sc2, emitters)                    # a ceiling above it
    # A tilted panel that cuts a corner off the receivers' bounding box, where no vertex
    # lies (a triangular floor): the box test cannot decide, the vertices do.
    fv = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0.0]])
    pv = np.array([[0.5, 0.7, 0.1], [0.7, 0.5, 0.1], [0.7, 0.5, 0.5], [0.5, 0.7, 0.5]])
    tri = np.array([[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    sc3 = PatchScene(np.vstack([fv, pv]), tri, np.full((3, 3), 0.5),
                     np.array([[0.0] * 3, [1.0] * 3, [1.0] * 3]), two_sided_emission=True)
    if sc3.normal[1] @ [1, 1, 0] > 0:                    # the panel faces the floor's middle
        sc3 = PatchScene(np.vstack([fv, pv]), tri[:, [0, 2, 1]], np.full((3, 3), 0.5),
                         np.array([[0.0] * 3, [1.0] * 3, [1.0] * 3]), two_sided_emission=True)
    assert sc3.normal[0, 2] != 0 and sc3.normal[1] @ [1, 1, 0] < 0
    assert not _behind_any(sc3, np.array([1, 2]))
    far = sc3.vertices.copy()
    far[2] = [-1, 3, 0]                                  # now a floor corner lies behind it
    sc4 = PatchScene(far, sc3.triangles, sc3.reflectance, sc3.emission, two_sided_emission=True)
    assert _behind_any(sc4, np.array([1, 2]))


def test_patches_that_do_not_receive_still_reflect_into_the_gather():
    """Objects left out of the bake (Selected Only) still reflect light: the floor beside
    a bright wall bakes the same whether the wall receives colors or not."""
    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 8, 8)                 # floor, up
    wv, wt = scenes.grid([1, -1, 0], [0, 0, 2], [0, 2, 0], 4, 4)                  # wall, -x
    lv, lt = scenes.grid([-0.25, -0.25, 1.5], [0, 0.5, 0], [0.5, 0, 0], 1, 1)     # light, down
    verts = np.vstack([fv, wv, lv])
    tris = np.vstack([ft, wt + len(fv), lt + len(fv) + len(wv)])
    T, nf, nw = len(tris), len(ft), len(wt)
    rho = np.full((T, 3), 0.3)
    rho[nf:nf + nw] = 0.95
    em = np.zeros((T, 3))
    em[nf + nw:] = 20.0
    out = []
    for receives in (None, np.r_[np.ones(nf, bool), np.zeros(nw, bool), np.ones(len(lt), bool)]):
        sc = PatchScene(verts, tris, rho, em, receives=receives)
        sol = solve(sc, tolerance=1e-3, seed=5)
        out.append(corner_radiance(sc, sol, samples=64, final_gather=2, gather_samples=256, seed=5)[:nf])
    near = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 8, 8)[0][ft].mean(axis=1)[:, 0] > 0.5
    assert abs(out[1][near].mean() / out[0][near].mean() - 1) < 0.02


def test_display_reflectance_sets_the_baked_color_not_the_transport():
    """``display_reflectance`` scales what the bake shows of the irradiance; the light
    the surfaces pass on (the solve) still uses ``reflectance``."""
    v, t = plane()
    T = len(t)
    sun = SunLight([0, 0, -1], [2.0, 2.0, 2.0])
    full = PatchScene(v, t, np.full((T, 3), RHO), np.zeros((T, 3)), lights=[sun])
    half = PatchScene(v, t, np.full((T, 3), RHO), np.zeros((T, 3)), lights=[sun],
                      display_reflectance=np.full((T, 3), RHO / 2))
    a, sol_a = bake(full)
    b, sol_b = bake(half)
    np.testing.assert_allclose(b, a / 2, rtol=1e-9)
    np.testing.assert_allclose(sol_b.radiosity, sol_a.radiosity)
    with pytest.raises(ValueError, match="display_reflectance"):
        PatchScene(v, t, np.full((T, 3), RHO), np.zeros((T, 3)), display_reflectance=np.ones((T - 1, 3)))
    with pytest.raises(ValueError, match="display_reflectance"):
        PatchScene(v, t, np.full((T, 3), RHO), np.zeros((T, 3)), display_reflectance=np.full((T, 3), 1.5))


def _floor_under_ceiling(n, panel):
    """Mean floor color (2 seeds, two gather passes) under a ceiling of n x n quads 0.2
    above a point light (``panel`` False) or a glowing 0.2 m quad facing up."""
    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 8, 8)
    cv, ct = scenes.grid([-1, -1, 1], [0, 2, 0], [2, 0, 0], n, n)                # faces down
    parts = [(fv, ft), (cv, ct)]
    if panel:
        parts.append(scenes.grid([0.2, 0.1, 0.8], [0.2, 0, 0], [0, 0.2, 0], 1, 1))  # faces up
    V, T, part = scenes.merge(parts)
    em = np.zeros((len(T), 3))
    em[part == 2] = 50.0
    lights = [] if panel else [PointLight([0.3, 0.2, 0.8], [100, 100, 100])]
    sc = PatchScene(V, T, np.full((len(T), 3), 0.8), em, lights=lights, two_sided_emission=True)
    vals = []
    for seed in range(2):
        sol = solve(sc, tolerance=0.001, seed=seed)
        vals.append(corner_radiance(sc, sol, samples=64, final_gather=2, seed=seed)[part == 0].mean())
    return np.mean(vals)


def test_one_quad_ceiling_next_to_a_lamp_bounces_like_a_fine_one():
    """The final gather takes the lamp's light at its hit points on a face whose corners
    miss the hot spot the lamp makes on it: a 1-quad ceiling 0.2 above a lamp bounces the
    same light onto the floor as the same ceiling in 32 x 32 quads (corner interpolation
    alone: 43 % less).  Measured over 3 seeds: 2.530 against 2.572."""
    coarse, fine = _floor_under_ceiling(1, False), _floor_under_ceiling(32, False)
    assert abs(coarse / fine - 1) < 0.04, (coarse, fine)


def test_one_quad_ceiling_next_to_a_glowing_panel_bounces_like_a_fine_one():
    """The same with an emissive quad for the lamp (its light at the hit points is
    sampled like a light's).  Measured over 3 seeds: 0.425 against 0.437 (interpolated
    corners alone: 0.270 against 0.411)."""
    coarse, fine = _floor_under_ceiling(1, True), _floor_under_ceiling(32, True)
    assert abs(coarse / fine - 1) < 0.05, (coarse, fine)


@pytest.mark.parametrize("size", [4.0, 4e4])
def test_lamp_over_huge_faces_lights_their_corner(size):
    """A lamp 2 m above the shared corner of an 8 x 8 quad floor: the corner's light is the
    inverse-square law's, however large the floor.  (At 40 km the ray offset was 1e-5 of
    the scene's size, 0.56 m, and the corner point moved 3 m into its faces: 0.16 of the
    light.)"""
    v, t = scenes.grid([-size / 2, -size / 2, 0], [size, 0, 0], [0, size, 0], 8, 8)
    sc = PatchScene(v, t, np.full((len(t), 3), 0.8), np.zeros((len(t), 3)),
                    lights=[PointLight([0, 0, 2], [1000, 1000, 1000])])
    sol = solve(sc, tolerance=0.01, seed=1)
    L = corner_radiance(sc, sol, samples=16, final_gather=1, gather_samples=64, seed=1)
    at = np.abs(sc.vertices[sc.triangles]).sum(axis=2) < 1e-9
    want = 0.8 / np.pi * 1000 / (4 * np.pi) / 4
    np.testing.assert_allclose(L[at][:, 0], want, rtol=0.02)


def test_square_light_close_to_a_surface_is_sampled_quietly():
    """Samples uniform in the solid angle of a rectangle light (as Cycles takes them): a
    point 0.12 m under a 0.5 m light gets its closed-form light with little noise at 16
    samples (uniform on the light's area: 15 % noise)."""
    from radiosity_addon.core.direct import direct_irradiance
    from radiosity_addon.core.raycast import RayCaster

    size, h, P = 0.5, 0.12, 10.0
    M = np.eye(4)
    M[:3, 3] = [0, 0, h]
    sc = scene_with([AreaLight(M, "SQUARE", size, size, [P, P, P])])
    X, N = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    want = np.pi * P / (np.pi * size * size) * 4 * _f_corner(size / 2, size / 2, h)
    with RayCaster(sc) as c:
        est = np.array([direct_irradiance(sc, c, X, N, sc.lights, samples=16, seed=s)[0, 0]
                        for s in range(40)])
    assert abs(est.mean() / want - 1) < 0.01, (est.mean(), want)
    assert est.std() / want < 0.05, est.std() / want            # measured 0.025


def test_frames_of_is_the_cross_product_frame():
    """frames_of (written out per component for speed) is the orthonormal, right-handed
    frame t = a x n / |a x n|, b = n x t, bit for bit, axis-aligned normals included."""
    from radiosity_addon.core.sampling import frames_of

    rng = np.random.default_rng(5)
    n = rng.normal(size=(5000, 3))
    n[:6] = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, 0, -1], [0.9, 0.43588989, 0], [0.91, 0, 0.41]]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    f = frames_of(n)
    a = np.where(np.abs(n[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(a, n)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ref = np.stack([t, np.cross(n, t), n], axis=1).astype(np.float32)
    assert np.array_equal(f, ref)
    ff = f.astype(np.float64)
    assert np.allclose(ff @ ff.transpose(0, 2, 1), np.eye(3), atol=1e-6)
    assert np.allclose(np.linalg.det(ff), 1.0, atol=1e-5)


def _polygon_irradiance(P, n, poly, L=1.0):
    """Lambert's closed form: irradiance at P (normal n) from a uniform polygon of
    radiance L, unoccluded."""
    R = poly - P
    R = R / np.linalg.norm(R, axis=1, keepdims=True)
    s = 0.0
    for i in range(len(R)):
        a, b = R[i], R[(i + 1) % len(R)]
        c = np.cross(a, b)
        s += np.arccos(np.clip(a @ b, -1, 1)) * (n @ c) / np.linalg.norm(c)
    return 0.5 * abs(s) * L


def test_spherical_triangle_samples_lie_in_the_triangle_and_integrate_its_light():
    from radiosity_addon.core.lights import spherical_triangle_sample

    rng = np.random.default_rng(3)
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    N = np.array([0.0, 0.0, -1.0])
    for X in ([0.3, 0.3, 0.0005], [0.2, 0.2, 0.01], [1.0, 1.0, 0.3], [-0.01, 0.3, 0.001]):
        X = np.asarray(X)
        n = 100_000
        A, B, C = (np.repeat(((v - X) / np.linalg.norm(v - X))[None], n, 0) for v in tri)
        P, omega = spherical_triangle_sample(A, B, C, rng.random(n), rng.random(n))
        Y = X + P * (-X[2] / P[:, 2])[:, None]                 # onto the triangle's plane
        assert np.all((Y[:, 0] > -1e-9) & (Y[:, 1] > -1e-9) & (Y[:, 0] + Y[:, 1] < 1 + 1e-9))
        est = (np.maximum(P @ N, 0.0) * omega).mean()
        assert est == pytest.approx(_polygon_irradiance(X, N, tri), rel=0.01)


def _panel_under_ceiling():
    """A 13 cm panel glowing on both sides (radiance 1), hung 0.5 mm under a ceiling
    (rho 0.8): (scene, vertices, triangles)."""
    quad = np.array([[0, 0, 1.0], [0.13, 0, 1.0], [0.13, 0.13, 1.0], [0, 0.13, 1.0]])
    ceil = np.array([[-0.5, -0.5, 1.0005], [0.6, -0.5, 1.0005], [0.6, 0.6, 1.0005], [-0.5, 0.6, 1.0005]])
    V = np.vstack([quad, ceil])
    T = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    sc = PatchScene(V, T, np.array([[0.0] * 3] * 2 + [[0.8] * 3] * 2),
                    np.array([[1.0] * 3] * 2 + [[0.0] * 3] * 2), two_sided_emission=True)
    return sc, V, T


def test_glowing_panel_lights_the_ceiling_a_hair_above_its_back():
    """A panel hung 0.5 mm under a ceiling, glowing on both sides: the ceiling right over
    it gets pi L from its back.  Light samples by area, capped at 4 pi per sample, gave
    the ceiling there 3 % of it (the solve's patch light); samples by solid angle for
    triangles seen large give the closed form, also at the panel's outline."""
    from radiosity_addon.core.direct import direct_irradiance
    from radiosity_addon.core.lights import EmitterLight
    from radiosity_addon.core.raycast import RayCaster

    sc, V, T = _panel_under_ceiling()
    pts = np.array([[0.065, 0.065, 1.0005], [0.131, 0.065, 1.0005], [0.133, 0.065, 1.0005]])
    N = np.tile([0.0, 0.0, -1.0], (len(pts), 1))
    want = np.array([sum(_polygon_irradiance(p, N[0], V[T[k]]) for k in (0, 1)) for p in pts])
    em = EmitterLight(sc)
    em.near_solid_angle = True
    with RayCaster(sc) as caster:
        e = direct_irradiance(sc, caster, pts, N, [em], samples=8192, seed=1)[:, 0]
        capped = direct_irradiance(sc, caster, pts, N, [EmitterLight(sc)], samples=1024, seed=1)[:, 0]
    print("solid angle", e, "capped", capped, "closed form", want)
    np.testing.assert_allclose(e, want, rtol=0.03)
    assert capped[0] < 0.1 * want[0]          # what the cap leaves (why the switch exists)


def test_mis_pair_beside_a_glowing_panel_matches_the_closed_form():
    """The MIS pair (light samples and cosine rays, power heuristic) at points beside a
    glowing panel: right over its back 0.5 mm away, 1 mm and 5 mm outside its outline.
    The light samples of the triangles a point sees large are taken by solid angle and
    the cosine rays weigh their hits with that density (EmitterLight.light_pdf), so the
    pair is unbiased, and its spread over seeds is small (over the back: the light
    samples by area had a long tail, std 0.19 whatever their count)."""
    from radiosity_addon.core.direct import corner_gather, direct_irradiance
    from radiosity_addon.core.lights import EmitterLight
    from radiosity_addon.core.raycast import RayCaster

    sc, V, T = _panel_under_ceiling()
    pts = np.array([[0.04, 0.065, 1.0005], [0.131, 0.065, 1.0005], [0.135, 0.065, 1.0005]])
    N = np.tile([0.0, 0.0, -1.0], (len(pts), 1))
    want = np.array([sum(_polygon_irradiance(p, N[0], V[T[k]]) for k in (0, 1)) for p in pts])
    em = EmitterLight(sc)
    em.mis, em.mis_ratio = True, 4.0
    runs = []
    with RayCaster(sc) as caster:
        for seed in range(6):
            e = direct_irradiance(sc, caster, pts, N, [em], samples=64, seed=seed)[:, 0]
            e += corner_gather(sc, caster, pts, N, None, em, samples=256, seed=50 + seed)[0][:, 0]
            runs.append(e)
    runs = np.array(runs)
    print("MIS pair", runs.mean(axis=0), "+-", runs.std(axis=0), "closed form", want)
    np.testing.assert_allclose(runs.mean(axis=0), want, rtol=0.03)
    assert runs.std(axis=0)[0] < 0.01 * want[0]


def test_sky_counts_nothing_below_the_face_for_a_leaning_shading_normal():
    """A uniform sky over a point whose shading normal leans 45 degrees off its face: as
    in Cycles (a uniform World is found only by the BSDF's rays, which are rejected below
    the face), the point sees the sky above its face only, the view factor of a tilted
    plane, (1 + cos 45) / 2 of pi L.  Without ``sky_face`` all of the shading normal's
    hemisphere counts (pi L); a lamp below the face still counts either way."""
    from radiosity_addon.core.direct import direct_irradiance
    from radiosity_addon.core.lights import SkyLight
    from radiosity_addon.core.raycast import RayCaster

    L = np.array([0.5, 0.6, 0.8])
    far = scene_with()                        # the plane lies 5 m below, outside N's hemisphere
    X = np.array([[0.0, 0.0, 5.0]])
    c45 = np.cos(np.radians(45.0))
    N = np.array([[c45, 0.0, c45]])
    G = np.array([[0.0, 0.0, 1.0]])
    lamp = PointLight([3.0, 0.0, 4.5], [100.0, 100.0, 100.0])   # below the face, above N
    with RayCaster(far) as c:
        E = direct_irradiance(far, c, X, N, [SkyLight(L)], samples=4096, seed=1, offset=G, sky_face=G)
        E_all = direct_irradiance(far, c, X, N, [SkyLight(L)], samples=4096, seed=1, offset=G)
        E_lamp = direct_irradiance(far, c, X, N, [lamp], samples=16, seed=1, offset=G, sky_face=G)
    np.testing.assert_allclose(E[0], np.pi * L * (1 + c45) / 2, rtol=0.01)
    np.testing.assert_allclose(E_all[0], np.pi * L, rtol=0.01)
    assert E_lamp[0, 0] > 0
