"""Solvers: furnace, agreement with numpy.linalg.solve, matrix iterations, cancel, input."""
import numpy as np
import pytest

from radiosity_addon.core import (NothingEmits, PatchScene, PointLight, form_factor_matrix, scenes,
                                  solve)


def box_room(n=3):
    """A closed box with colored walls and one emissive ceiling patch (non-uniform)."""
    v, t, part = scenes.merge(scenes._box_faces([0, 0, 0], [1.0, 1.0, 1.0], n, inward=True))
    T = len(t)
    rho = np.full((T, 3), 0.7)
    rho[part == 4] = [0.6, 0.1, 0.1]     # left wall red
    rho[part == 5] = [0.1, 0.6, 0.1]     # right wall green
    em = np.zeros((T, 3))
    em[part == 1] = 1.0                 # the ceiling emits
    rho[part == 1] = 0.0
    return PatchScene(v, t, rho, em, material_index=part)


def exact(scene, F):
    rho, E = scene.reflectance, np.pi * scene.emission
    N = len(E)
    return np.stack([np.linalg.solve(np.eye(N) - rho[:, c, None] * F, E[:, c]) for c in range(3)], 1)


@pytest.fixture(scope="module")
def room_F():
    sc = box_room(3)
    return sc, form_factor_matrix(sc, "montecarlo", rays_per_patch=16384, seed=2)


@pytest.mark.parametrize("rho", [0.3, 0.6, 0.9])
@pytest.mark.parametrize("method", ["progressive", "jacobi", "gauss-seidel", "sor"])
def test_furnace(rho, method):
    sc = scenes.closed_box(n=2, rho=rho, emission=1.0)
    kw = dict(rays_per_patch=16384) if method == "progressive" else dict(rays_per_patch=1024)
    sol = solve(sc, method=method, tolerance=1e-3, seed=0, **kw)
    want = 1.0 / (1.0 - rho)           # radiance: Le / (1 - rho)
    rel = np.abs(sol.radiance / want - 1.0)
    assert rel.max() < 0.01, (method, rho, rel.max())
    assert sol.stats["residual"] <= 1e-3


def test_progressive_on_matrix_matches_linalg(room_F):
    sc, F = room_F
    ref = exact(sc, F)
    sol = solve(sc, method="progressive", form_factors=F, tolerance=1e-6)
    np.testing.assert_allclose(sol.radiosity, ref, rtol=1e-3, atol=1e-9 * ref.max())
    assert sol.stats["rays"] == 0 and sol.stats["shots"] > 0


def test_progressive_fresh_rays_matches_linalg(room_F):
    sc, F = room_F
    ref = exact(sc, F) / np.pi
    sol = solve(sc, method="progressive", tolerance=1e-4, rays_per_patch=4096, seed=5)
    w = sc.area[:, None] * np.ones(3)
    lit = sc.emission.sum(1) == 0
    err = np.abs(sol.radiance - ref)[lit]
    # Monte Carlo tolerance: area-weighted mean relative error of a few percent at this density.
    assert (err * w[lit]).sum() / (ref[lit] * w[lit]).sum() < 0.03
    # And not trivially close: with very few rays the error is clearly larger.
    coarse = solve(sc, method="progressive", tolerance=1e-4, rays_per_patch=16, min_rays=1, seed=5)
    err_c = np.abs(coarse.radiance - ref)[lit]
    assert (err_c * w[lit]).sum() > 2 * (err * w[lit]).sum()


def test_matrix_solvers_agree_and_iteration_counts(room_F):
    sc, F = room_F
    ref = exact(sc, F)
    out = {}
    for m in ("jacobi", "gauss-seidel", "sor"):
        sol = solve(sc, method=m, form_factors=F, tolerance=1e-7, omega=1.2)
        np.testing.assert_allclose(sol.radiosity, ref, rtol=1e-5, atol=1e-9)
        hist = sol.stats["residuals"]
        assert all(b <= a * (1 + 1e-12) for a, b in zip(hist, hist[1:]))
        out[m] = sol.stats["iterations"]
    assert out["jacobi"] > out["gauss-seidel"] > out["sor"], out


def test_cancel_returns_partial_solution():
    sc = box_room(3)
    # (Unfiltered: a cancelled solve is not filtered, and the filter moves patches both ways.)
    full = solve(sc, tolerance=1e-3, seed=3, batch_rays=20000, patch_filter=False)
    residuals = []

    def stop_after_3(info):
        residuals.append(info.residual)
        assert info.radiance().shape == (sc.n_triangles, 3)
        return info.iteration < 3
    part = solve(sc, tolerance=1e-3, seed=3, batch_rays=20000, progress=stop_after_3)
    assert part.stats["cancelled"] is True and part.stats["iterations"] == 3
    assert np.all(part.radiosity <= full.radiosity + 1e-12)
    assert part.stats["residual"] > full.stats["residual"]
    assert np.any(part.radiosity < full.radiosity - 1e-6)
    # Residual decreases monotonically batch after batch.
    log = []
    solve(sc, tolerance=1e-3, seed=3, batch_rays=20000, progress=lambda i: log.append(i.residual))
    assert len(log) > 5 and all(b < a for a, b in zip(log, log[1:]))
    # The ambient term brightens an early preview, never darkens it.
    assert full.stats["cancelled"] is False


def test_preview_ambient_term():
    sc = box_room(3)
    infos = []
    solve(sc, tolerance=1e-3, seed=1, batch_rays=20000, progress=lambda i: infos.append(i.solution))
    first, last = infos[0], infos[-1]
    assert np.all(first.preview_radiance() >= first.radiance)
    # Early preview with the ambient term is closer to the final answer than without.
    final = last.radiance
    assert (np.abs(first.preview_radiance() - final).mean() < np.abs(first.radiance - final).mean())


def test_deterministic():
    sc = box_room(3)
    a = solve(sc, tolerance=1e-3, seed=7)
    b = solve(sc, tolerance=1e-3, seed=7)
    c = solve(sc, tolerance=1e-3, seed=8)
    assert np.array_equal(a.radiosity, b.radiosity)
    # The shared sample table grows for long shots (here: as a huge one would); what a
    # shot draws from it must not depend on how large it has grown in this process.
    from radiosity_addon.core import sampling
    sampling.r4_windows(len(sampling._ROWS["data"][0]) + 1)
    grown = solve(sc, tolerance=1e-3, seed=7)
    assert np.array_equal(a.radiosity, grown.radiosity)
    assert not np.array_equal(a.radiosity, c.radiosity)
    for ff in ("montecarlo", "hemicube"):
        F1 = form_factor_matrix(sc, ff, rays_per_patch=2048, seed=1)
        F2 = form_factor_matrix(sc, ff, rays_per_patch=2048, seed=1)
        assert np.array_equal(F1, F2)


def test_hemicube_progressive_close_to_montecarlo():
    sc = box_room(2)
    mc = solve(sc, tolerance=1e-3, rays_per_patch=8192, seed=1)
    hc = solve(sc, form_factors="hemicube", tolerance=1e-3, rays_per_patch=8192, seed=1)
    lit = sc.emission.sum(1) == 0
    rel = np.abs(hc.radiance - mc.radiance)[lit].mean() / mc.radiance[lit].mean()
    assert rel < 0.05


def test_budgets():
    sc = box_room(3)
    s = solve(sc, tolerance=0.0, max_shots=10, batch_rays=1000)
    assert s.stats["shots"] <= 10 and s.stats["stop_reason"] == "shot limit"
    # A bigger box, so that it cannot run out of energy to shoot within the time limit.
    s = solve(box_room(10), tolerance=0.0, max_seconds=0.3)
    assert s.stats["stop_reason"] == "time limit" and s.stats["seconds"] < 3.0
    s = solve(sc, tolerance=0.05, max_shots=10 ** 6, max_seconds=60.0)   # neither budget runs out
    assert s.stats["stop_reason"] == "converged" and not s.stats["cancelled"]
    assert s.stats["residual"] <= 0.05


# ------------------------------------------------------------------ input
V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
Tri = np.array([[0, 1, 2]])
R = np.full((1, 3), 0.5)
E = np.ones((1, 3))


@pytest.mark.parametrize("kwargs, match", [
    (dict(vertices=V[:, :2]), "vertices: expected shape"),
    (dict(triangles=np.array([[0, 1]])), "triangles: expected shape"),
    (dict(reflectance=np.full((2, 3), 0.5)), "reflectance: has 2 rows"),
    (dict(emission=np.ones((1, 4))), "emission: expected shape"),
    (dict(vertices=np.where(np.eye(3, dtype=bool), np.nan, V)), "vertices: contains NaN"),
    (dict(reflectance=np.array([[0.5, np.inf, 0.5]])), "reflectance: contains NaN or inf"),
    (dict(emission=np.array([[np.nan, 0, 0]])), "emission: contains NaN"),
    (dict(reflectance=np.array([[0.5, 1.2, 0.5]])), "reflectance: values must lie in"),
    (dict(reflectance=np.array([[-0.1, 0.5, 0.5]])), "reflectance: values must lie in"),
    (dict(emission=np.array([[-1.0, 0, 0]])), "emission: values must be >= 0"),
    (dict(triangles=np.array([[0, 1, 3]])), "indices out of range"),
    (dict(triangles=np.array([[0, -1, 2]])), "indices out of range"),
    (dict(triangles=np.array([[0, 1.5, 2]])), "must be integers"),
])
def test_bad_input(kwargs, match):
    args = dict(vertices=V, triangles=Tri, reflectance=R, emission=E)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        PatchScene(**args)


def test_degenerate_triangles_solve():
    sc0 = box_room(2)
    v = np.vstack([sc0.vertices, [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [0.2, 0.2, 0.2]]])
    n = len(sc0.vertices)
    t = np.vstack([sc0.triangles, [[n, n + 1, n + 2], [n, n, n], [0, 0, 1]]])
    rho = np.vstack([sc0.reflectance, np.full((3, 3), 0.5)])
    em = np.vstack([sc0.emission, np.ones((3, 3))])       # emissive degenerates emit nothing
    sc = PatchScene(v, t, rho, em)
    sol = solve(sc, tolerance=1e-3, seed=0)
    assert sol.stats["degenerate"] == 3 and sc.n_degenerate == 3
    assert np.all(np.isfinite(sol.radiance))
    assert np.all(sol.radiance[-3:] == 0)
    ref = solve(sc0, tolerance=1e-3, seed=0)
    assert np.allclose(sol.radiance[:-3].mean(), ref.radiance.mean(), rtol=0.05)


def test_all_degenerate_and_nothing_emits():
    flat = PatchScene(np.zeros((3, 3)), Tri, R, E)
    with pytest.raises(ValueError, match="degenerate|nothing emits"):
        solve(flat)
    dark = PatchScene(V, Tri, R, np.zeros((1, 3)))
    with pytest.raises(NothingEmits, match="nothing emits"):
        solve(dark)
    with pytest.raises(ValueError, match="method"):
        solve(box_room(2), method="magic")
    with pytest.raises(ValueError, match="form_factors"):
        solve(box_room(2), form_factors="guess")
    with pytest.raises(TypeError, match="unknown solve option"):
        solve(box_room(2), rays_per_pach=3)


@pytest.mark.parametrize("ff", ["montecarlo", "hemicube"])
def test_bit_identical_for_any_thread_count(ff):
    # Threads take slices of a batch as they come, so which thread sums which hits
    # varies; the exact (power-of-two unit) accumulation must make that invisible.
    from radiosity_addon.core.scenes import room_with_boxes
    sc = room_with_boxes(1500)
    opts = dict(tolerance=0.05, seed=3, form_factors=ff, rays_per_patch=512)
    one = solve(sc, threads=1, **opts)
    assert one.stats["rays"] > 8 * (1 << 15)          # many slices per batch
    for _ in range(2):
        two = solve(sc, threads=2, **opts)
        assert np.array_equal(one.radiosity, two.radiosity)


def test_embree_time_accounting_is_consistent():
    # The benchmark's two shares inside Embree: CPU time in Embree calls over cores x
    # wall, and the wall-clock time covered by at least one running Embree call.
    from radiosity_addon.core.scenes import room_with_boxes
    sc = room_with_boxes(1500)
    for threads in (1, 2):
        st = solve(sc, tolerance=0.05, seed=3, threads=threads).stats
        cpu, cover, wall = st["embree_seconds"], st["embree_wall_seconds"], st["seconds"]
        assert 0 < cover < wall
        # A call covers at least its own CPU time, and calls on different threads can
        # overlap: the cover is at least the CPU time over the threads.
        assert cover >= 0.9 * cpu / threads


def test_a_floor_cell_under_a_block_reflects_from_its_visible_part_only():
    """A closed room (one quad a wall, rho = 0.5, a lamp) with an open-bottomed block
    standing in the middle of its floor: the floor's two triangles run under the block.
    In a closed room all the light that arrives is the lamp's power over (1 - rho), so
    the light arriving on the visible surfaces is as much indirect as direct.  Before the
    solve knew the covered part of a face, the floor's shots from under the block ended
    inside it and the indirect light came out 4 % short (0.962 of the direct)."""
    from radiosity_addon.core.scenes import _box_faces, merge

    room = _box_faces([0, 0, 0], [1, 1, 1], 1, inward=True)
    block = _box_faces([0.3, 0.3, 0.0], [0.7, 0.7, 0.3], 1, inward=False)[1:]   # no bottom
    v, t, _ = merge(room + block)
    T = len(t)
    sc = PatchScene(v, t, np.full((T, 3), 0.5), np.zeros((T, 3)),
                    lights=[PointLight([0.5, 0.5, 0.8], [10.0, 10.0, 10.0])])
    ratios = []
    for seed in (1, 2):
        sol = solve(sc, tolerance=1e-4, rays_per_patch=4096, seed=seed)
        # The visible area of each front: the floor's two triangles (the first two) each
        # have half of the block's 0.4 x 0.4 footprint under them.
        a_vis = sc.area.copy()
        a_vis[:2] -= 0.5 * 0.4 * 0.4
        direct = (sol.irradiance_direct[:, 0] * a_vis).sum()
        indirect = (sol.irradiance_indirect[:, 0] * a_vis).sum()
        ratios.append(indirect / direct)
        assert sol.stats["cut_patches"] == 2
    print("indirect / direct", ratios)
    assert all(abs(r - 1.0) < 0.02 for r in ratios), ratios


@pytest.mark.parametrize("n,rho", [(8, 0.5), (16, 0.8)])
def test_furnace_noise_at_default_rays(n, rho):
    """Issue 12: a closed box with every face emitting, solved at the default rays per
    patch and tolerance 1e-3, no final gather: per-triangle relative RMSE <= 1 % against
    L = Le / (1 - rho), for two seeds.  The shot noise of a few hundred rays a patch was
    2.0-2.1 % before the patch filter (solve._patch_filter) averaged neighbours that
    agree within it; the filter must not move the mean."""
    sc = scenes.closed_box(n=n, rho=rho, emission=1.0)
    want = 1.0 / (1.0 - rho)
    for seed in (0, 1):
        sol = solve(sc, tolerance=1e-3, seed=seed)
        rel = sol.radiance[:, 0] / want - 1.0
        assert np.sqrt(np.mean(rel ** 2)) <= 0.01, (n, rho, seed, np.sqrt(np.mean(rel ** 2)))
        assert abs(rel.mean()) < 2e-3
        assert sol.stats["filtered_patches"] > 0.9 * sc.n_triangles
    raw = solve(sc, tolerance=1e-3, seed=0, patch_filter=False)
    assert np.sqrt(np.mean((raw.radiance[:, 0] / want - 1.0) ** 2)) > 0.015   # what it filters


def test_patch_filter_keeps_a_shadow_edge():
    """The filter averages only neighbours that agree within their noise: a floor half in
    a lamp's shadow keeps its edge (the patch values on either side stay apart)."""
    from radiosity_addon.core import PatchScene, PointLight

    v, t, part = scenes.merge(scenes._box_faces([0, 0, 0], [1.0, 1.0, 1.0], 8, inward=True))
    # A lamp near the floor's x < 0.5 half, a blocker plane above the other half.
    blocker_v = np.array([[0.5, 0.0, 0.3], [1.0, 0.0, 0.3], [1.0, 1.0, 0.3], [0.5, 1.0, 0.3]])
    vv = np.vstack([v, blocker_v])
    b0 = len(v)
    tt = np.vstack([t, [[b0, b0 + 2, b0 + 1], [b0, b0 + 3, b0 + 2]]])
    T2 = len(tt)
    sc = PatchScene(vv, tt, np.full((T2, 3), 0.6), np.zeros((T2, 3)),
                    lights=[PointLight(position=(0.75, 0.5, 0.6), power=(20.0, 20.0, 20.0))])
    sol = solve(sc, tolerance=1e-3, seed=0)
    raw = solve(sc, tolerance=1e-3, seed=0, patch_filter=False)
    floor = np.flatnonzero((np.abs(sc.normal[:, 2] - 1) < 1e-6) & (sc.centroid[:, 2] < 1e-6))
    x = sc.centroid[floor, 0]
    lit = floor[x < 0.45]
    shade = floor[(x > 0.55) & (np.abs(sc.centroid[floor, 1] - 0.5) < 0.4)]
    H = sol.irradiance_direct.sum(1) + sol.irradiance_indirect.sum(1)
    Hr = raw.irradiance_direct.sum(1) + raw.irradiance_indirect.sum(1)
    # The shadowed half stays as dark as unfiltered (within 5 %), the lit half as bright.
    assert abs(H[shade].mean() / Hr[shade].mean() - 1) < 0.05
    assert abs(H[lit].mean() / Hr[lit].mean() - 1) < 0.05
    assert H[lit].mean() > 3 * H[shade].mean()
