"""Principled BSDF base-color factors (core/principled.py, no bpy)."""
import numpy as np
import pytest

from radiosity_addon.core import principled as P

DEFAULTS = [0.0, 0.0, 0.5, 1.5, 0.5, 0.0, 0.03, 1.5]   # Blender's Principled BSDF defaults


def test_f0_of_glass_and_its_limits():
    assert P.f0(1.5) == pytest.approx(0.04)
    assert P.f0(1.5, 1.0) == pytest.approx(0.08)
    assert P.f0(0.5, 0.5) == 0.0            # IOR below 1 counts as 1
    assert P.f0(100.0, 10.0) == 1.0         # at most 1
    np.testing.assert_allclose(P.f0_array(np.array([1.5, 0.5, 100.0]), np.array([0.5, 0.5, 10.0])),
                               [P.f0(1.5), 0.0, 1.0])


def test_specular_keep_table_nodes_and_edges():
    for i, r in enumerate(P.KEEP_ROUGHNESS):
        for j, f in enumerate(P.KEEP_F0):
            assert P.specular_keep(r, f) == pytest.approx(P.KEEP[i, j])
    assert P.specular_keep(0.3, 0.0) == 1.0 and P.specular_keep(0.3, 1.0) == 0.0
    assert P.specular_keep(-1.0, 0.04) == P.specular_keep(0.0, 0.04)     # clipped
    # Bilinear between nodes.
    mid = P.specular_keep(0.35, 0.06)
    corners = P.KEEP[4:6, 2:4]
    assert corners.min() <= mid <= corners.max()
    assert mid == pytest.approx(corners.mean())


def test_factors_of_the_default_a_metal_and_glass():
    t, plain, g = P.factors(DEFAULTS)
    assert plain == pytest.approx(P.KEEP[6, 2])                # roughness 0.5, F0 0.04
    # Passed on: the base under the layer, plus the layer's own (white) reflection.
    assert (t, g) == (pytest.approx(P.GLOSS_KEEP[6, 2]), pytest.approx(P.GLOSS[6, 2]))
    assert P.factors(DEFAULTS[:4] + [0.0] + DEFAULTS[5:]) == (1.0, 1.0, 0.0)   # no layer
    t, d, g = P.factors([1.0] + DEFAULTS[1:])                  # metal: passed on, not shown
    assert (t, d, g) == (1.0, 0.0, 0.0)
    t, d, g = P.factors([0.0, 1.0] + DEFAULTS[2:])             # glass: nothing
    assert (t, d, g) == (0.0, 0.0, 0.0)
    tc, coated, gc = P.factors(DEFAULTS[:5] + [1.0] + DEFAULTS[6:])    # a coat keeps less
    assert coated == pytest.approx(plain * P.specular_keep(0.03, 0.04))
    ck, cg = P.transport_layer(0.03, 0.04)
    assert tc == pytest.approx(P.GLOSS_KEEP[6, 2] * ck)
    assert gc == pytest.approx(P.GLOSS[6, 2] * ck + cg)


def test_a_white_principled_passes_on_at_most_what_it_receives():
    import itertools
    for m, tr, r, ior, lv, c, cr, ci in itertools.product(
            [0, 0.5, 1], [0, 1], [0, 0.35, 0.7, 1], [1.0, 1.5, 3.0, 10.0], [0, 0.5, 1, 5],
            [0, 1], [0, 0.7], [1.5, 10.0]):
        t, d, g = P.factors([m, tr, r, ior, lv, c, cr, ci])
        assert 0 <= d <= 1 and 0 <= g and t + g <= 1 + 1e-12, (m, tr, r, ior, lv, c, cr, ci, t, g)


def test_a_dark_principled_passes_on_its_gloss_as_cycles_measures_it():
    """Cycles' closed furnace (walls emit 1, reflect; R = 1 - 1 / L) measured
    0.1876 for base 0.15 and 0.5160 for base 0.5 at the defaults (roughness 0.5, F0 0.04),
    0.1709 / 0.5141 at roughness 1 (tests/benchmarks/bench_gloss.py prints them)."""
    for base, rough, cycles in ((0.15, 0.5, 0.1876), (0.5, 0.5, 0.5160), (0.15, 1.0, 0.1709),
                                (0.5, 1.0, 0.5141)):
        t, _, g = P.factors([0.0, 0.0, rough, 1.5, 0.5, 0.0, 0.03, 1.5])
        assert abs(base * t + g - cycles) < 0.004, (base, rough, base * t + g)


def test_array_factors_equal_the_float_ones():
    rng = np.random.default_rng(3)
    n = 200
    vals = [rng.uniform(-0.2, 1.2, n), rng.uniform(-0.2, 1.2, n), rng.uniform(-0.1, 1.1, n),
            rng.uniform(0.8, 3.0, n), rng.uniform(-0.2, 2.0, n), rng.uniform(-0.2, 1.2, n),
            rng.uniform(0.0, 1.0, n), rng.uniform(1.0, 2.5, n)]
    vals[0][:20] = 0.0
    vals[5][:50] = 0.0                                          # no coat (the float path skips it)
    ref = np.array([P.factors([v[k] for v in vals]) for k in range(n)])
    np.testing.assert_allclose(P.factor_array("transport", vals), ref[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(P.factor_array("display", vals), ref[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(P.factor_array("gloss", vals), ref[:, 2], rtol=0, atol=1e-12)
