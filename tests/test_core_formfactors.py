"""Form factors against closed forms (Howell's catalog), reciprocity and closure."""
import numpy as np
import pytest

from radiosity_addon.core import form_factor_matrix, form_factor_rows, scenes

# Howell, A Catalog of Radiation Heat Transfer Configuration Factors: B-11 (parallel
# opposed unit squares, distance 1), B-21 (perpendicular unit squares with a common
# edge), C-41 (coaxial parallel discs r1 = r2 = h = 1).
CASES = {
    "parallel": (lambda: scenes.parallel_squares(1.0), 0.19982),
    "perpendicular": (lambda: scenes.perpendicular_squares(), 0.20004),
    "discs": (lambda: scenes.coaxial_discs(1.0, 1.0, 1.0, segments=64, rings=1), 0.38197),
}
# Documented ray counts per patch at which both methods are within 1%.
RAYS = {"montecarlo": 65536, "hemicube": 262144}


def part_factor(scene, method, rays, seed=1):
    """Area-weighted F from part 0 to part 1."""
    part = scene.material_index
    i = np.flatnonzero(part == 0)
    rows = form_factor_rows(scene, i, method, rays_per_patch=rays, seed=seed)
    return float((scene.area[i] * rows[:, part == 1].sum(1)).sum() / scene.area[i].sum())


@pytest.mark.parametrize("method", ["montecarlo", "hemicube"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_closed_form(case, method):
    make, ref = CASES[case]
    f = part_factor(make(), method, RAYS[method])
    assert abs(f - ref) / ref < 0.01, (case, method, f, ref)


@pytest.mark.parametrize("method", ["montecarlo", "hemicube"])
def test_error_falls_with_rays(method):
    make, ref = CASES["perpendicular"]
    sc = make()
    lo, hi = (1024, 65536) if method == "montecarlo" else (4096, 262144)

    def err(rays):
        return np.mean([abs(part_factor(sc, method, rays, seed=s) - ref) for s in range(6)])
    e_lo, e_hi = err(lo), err(hi)
    assert e_hi < 0.5 * e_lo, (e_lo, e_hi)


def test_reciprocity_and_closure_closed_cube():
    # A closed 1 x 2 x 0.5 box seen from inside: patches of three different areas.
    v, t, part = scenes.merge(scenes._box_faces([0, 0, 0], [1.0, 2.0, 0.5], 2, inward=True))
    sc = scenes.PatchScene(v, t, np.full((len(t), 3), 0.5), np.ones((len(t), 3)))
    n = 8192
    F = form_factor_matrix(sc, "montecarlo", rays_per_patch=n, seed=4)
    A = sc.area
    # Closure: every ray from inside a closed box hits a front face.
    np.testing.assert_allclose(F.sum(1), 1.0, atol=1e-9)
    assert np.all(np.diagonal(F) == 0)
    # Reciprocity within Monte Carlo error: F_ij is a binomial estimate with variance
    # F(1-F)/n, so A_i F_ij - A_j F_ji has sigma^2 = A_i^2 F(1-F)/n + A_j^2 F'(1-F')/n.
    AF = A[:, None] * F
    diff = AF - AF.T
    Fij = 0.5 * (F + (A[None, :] * F.T) / A[:, None])   # pooled estimate of F_ij
    Fji = A[:, None] * Fij / A[None, :]                  # the F_ji reciprocity implies
    sigma = np.sqrt(A[:, None] ** 2 * Fij * (1 - Fij) / n + A[None, :] ** 2 * Fji * (1 - Fji) / n)
    seen = Fij > 0                                       # coplanar pairs are exactly 0 both ways
    assert np.all(diff[~seen] == 0)
    z = diff[seen] / sigma[seen]
    # Stratified sampling makes the spread smaller than the binomial bound, never larger.
    assert np.abs(z).max() < 5.0
    assert np.mean(z ** 2) < 1.5
    # And reciprocity is not trivially satisfied: the matrix is not symmetric.
    assert np.ptp(A) > 0.1 and np.abs(F - F.T).max() > 0.01


def test_hemicube_cells_sum_to_one():
    from radiosity_addon.core.sampling import hemicube_cells
    for R in (4, 16, 64):
        d, w, raw = hemicube_cells(R)
        assert len(d) == 3 * R * R
        assert abs(w.sum() - 1) < 1e-12
        assert abs(raw - 1) < 2.0 / R ** 2 + 1e-3     # midpoint rule converges to the exact 1
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    with pytest.raises(ValueError):
        hemicube_cells(5)


def test_matrix_refuses_huge_scene(monkeypatch):
    from radiosity_addon.core import formfactors, SceneTooLarge
    monkeypatch.setattr(formfactors, "MATRIX_MEMORY_LIMIT", 1000)
    with pytest.raises(SceneTooLarge, match="GB"):
        form_factor_matrix(scenes.closed_box(n=2))


def test_matrix_fits_is_the_limit_the_solver_applies(monkeypatch):
    """The pipeline's early refusal (blender/pipeline.check_memory) asks this: the
    (n, n) matrix of doubles and its copy within MATRIX_MEMORY_LIMIT."""
    from radiosity_addon.core import formfactors

    assert formfactors.matrix_bytes(1000) == 1000 * 1000 * 16
    n = int((formfactors.MATRIX_MEMORY_LIMIT / 16) ** 0.5)
    assert formfactors.matrix_fits(n) and not formfactors.matrix_fits(n + 1)
    monkeypatch.setattr(formfactors, "MATRIX_MEMORY_LIMIT", 1600)
    assert formfactors.matrix_fits(10) and not formfactors.matrix_fits(11)
