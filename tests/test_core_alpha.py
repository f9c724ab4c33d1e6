"""Alpha cut-outs in the RayCaster: rays pass where alpha is 0, stop where it is 1, pass
with probability 1 - alpha in between; for every query; deterministic."""

import numpy as np
import pytest

from radiosity_addon.core import PatchScene
from radiosity_addon.core.raycast import AlphaCutout, RayCaster

pytest.importorskip("embreex")


def scene_with_leaf(alpha_fn):
    """Triangle 0-1: a floor (z=0, facing up); 2-3: a 'leaf' quad at z=1 facing down,
    alpha-tested with alpha_fn(x, y) at the hit point."""
    V = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0],
                  [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    T = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    rho = np.full((4, 3), 0.5)
    sc = PatchScene(V, T, rho, np.zeros((4, 3)))
    tri_v = sc.tri_vertices

    def lookup(tri, u, v):
        p = (1 - u - v)[:, None] * tri_v[tri, 0] + u[:, None] * tri_v[tri, 1] + v[:, None] * tri_v[tri, 2]
        return alpha_fn(p[:, 0], p[:, 1])
    return PatchScene(V, T, rho, np.zeros((4, 3)), alpha=AlphaCutout([False, False, True, True], lookup))


def test_rays_pass_transparent_texels_and_stop_at_opaque_ones():
    sc = scene_with_leaf(lambda x, y: np.where(x < 0, 0.0, 1.0))
    n = 4000
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.95, 0.95, (n, 2))
    org = np.column_stack([xy, np.full(n, 0.01)])
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    with RayCaster(sc) as c:
        blocked = c.occluded(org, up, np.full(n, 10.0))
        hit = c.intersect(org, up)
        fut = c.submit(org, up).result()
        down = c.intersect(np.column_stack([xy, np.full(n, 2.0)]), -up)
    np.testing.assert_array_equal(blocked, xy[:, 0] >= 0)
    assert set(hit[xy[:, 0] < 0]) == {-1} and set(hit[xy[:, 0] >= 0]) <= {2, 3}
    np.testing.assert_array_equal(c.prim_to_tri[fut[fut >= 0]], hit[hit >= 0])
    # From above: through the hole onto the floor (triangles 0, 1).
    assert set(down[xy[:, 0] < 0]) <= {0, 1} and set(down[xy[:, 0] >= 0]) <= {2, 3}
    # A shadow ray that ends before the leaf is never blocked.
    with RayCaster(sc) as c:
        assert not c.occluded(org, up, np.full(n, 0.5)).any()


def test_partial_alpha_transmits_partially_and_deterministically():
    sc = scene_with_leaf(lambda x, y: np.full(len(x), 0.3))
    n = 200000
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.95, 0.95, (n, 2))
    org = np.column_stack([xy, np.full(n, 0.01)])
    d = np.tile([0.0, 0.0, 1.0], (n, 1)) + rng.normal(0, 0.05, (n, 3)) * [1, 1, 0]
    with RayCaster(sc, threads=2) as c:
        a = c.occluded(org, d, np.full(n, 10.0))
    with RayCaster(sc, threads=1) as c:
        b = c.occluded(org, d, np.full(n, 10.0))
        part = c.occluded(org[:1000], d[:1000], np.full(1000, 10.0))
    assert abs(a.mean() - 0.3) < 0.005
    np.testing.assert_array_equal(a, b)            # threads do not change it
    np.testing.assert_array_equal(part, a[:1000])   # nor the batch


def test_no_alpha_no_change():
    sc = scene_with_leaf(lambda x, y: np.zeros(len(x)))
    plain = PatchScene(sc.vertices, sc.triangles, sc.reflectance, sc.emission)
    n = 1000
    org = np.column_stack([np.random.default_rng(3).uniform(-0.9, 0.9, (n, 2)), np.full(n, 0.01)])
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    with RayCaster(plain) as c:
        assert c._prim_tested is None and c.occluded(org, up, np.full(n, 10.0)).all()


def test_shadow_ray_through_a_transparent_leaf_is_blocked_by_the_next():
    """Two alpha-tested leaves stacked over a floor: the lower one transparent where
    x < 0, the upper one opaque there.  A shadow ray up from the floor at x < 0 passes
    the first and stops at the second.  (Embree writes the first hit's distance back into
    the ray lengths; the ray that passed a leaf then counted as unblocked: sunlight through
    Sponza's potted plants.)"""
    V = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0],
                  [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1],
                  [-1, -1, 1.5], [1, -1, 1.5], [1, 1, 1.5], [-1, 1, 1.5]], float)
    T = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [8, 10, 9], [8, 11, 10]])
    rho = np.full((6, 3), 0.5)
    tri_v = PatchScene(V, T, rho, np.zeros((6, 3))).tri_vertices

    def lookup(tri, u, v):
        p = (1 - u - v)[:, None] * tri_v[tri, 0] + u[:, None] * tri_v[tri, 1] + v[:, None] * tri_v[tri, 2]
        lower = p[:, 2] < 1.25
        return np.where(lower, np.where(p[:, 0] < 0, 0.0, 1.0), np.where(p[:, 0] < 0, 1.0, 0.0))
    sc = PatchScene(V, T, rho, np.zeros((6, 3)), alpha=AlphaCutout([False, False, True, True, True, True], lookup))
    n = 2000
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.95, 0.95, (n, 2))
    org = np.column_stack([xy, np.full(n, 0.01)])
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    for dists in (np.full(n, 10.0), np.full(n, 10.0, np.float32)):
        with RayCaster(sc) as c:
            blocked = c.occluded(org, up, dists)
        assert blocked.all()                           # by the lower leaf or the upper one
        np.testing.assert_array_equal(dists, 10.0)     # the caller's lengths untouched
    with RayCaster(sc) as c:
        hit = c.intersect(org, up)
    assert set(hit[xy[:, 0] < 0]) <= {4, 5} and set(hit[xy[:, 0] >= 0]) <= {2, 3}


def test_a_scene_of_cut_outs_only_and_the_nearest_hit_across_both_scenes():
    """The cut-outs are traced in an Embree scene of their own: a scene with no opaque
    triangle still hits its opaque texels, and a ray meets whichever is nearer, an
    opaque triangle or a cut-out's opaque texel."""
    sc = scene_with_leaf(lambda x, y: np.where(x < 0, 0.0, 1.0))
    n = 1000
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.95, 0.95, (n, 2))
    down = np.tile([0.0, 0.0, -1.0], (n, 1))
    org = np.column_stack([xy, np.full(n, 2.0)])
    with RayCaster(sc) as c:
        hit = c.intersect(org, down)
        blocked = c.occluded(org, down, np.full(n, 1.5))      # ends between leaf and floor
    np.testing.assert_array_equal(np.isin(hit, [2, 3]), xy[:, 0] >= 0)
    np.testing.assert_array_equal(np.isin(hit, [0, 1]), xy[:, 0] < 0)
    np.testing.assert_array_equal(blocked, xy[:, 0] >= 0)
    # Every triangle a cut-out (the floor fully opaque): the same hits.
    V, T = sc.vertices, sc.triangles
    tri_v = sc.tri_vertices

    def lookup(tri, u, v):
        p = (1 - u - v)[:, None] * tri_v[tri, 0] + u[:, None] * tri_v[tri, 1] + v[:, None] * tri_v[tri, 2]
        return np.where((p[:, 2] > 0.5) & (p[:, 0] < 0), 0.0, 1.0)
    all_cut = PatchScene(V, T, np.full((4, 3), 0.5), np.zeros((4, 3)),
                         alpha=AlphaCutout([True] * 4, lookup))
    with RayCaster(all_cut, threads=1) as c:
        np.testing.assert_array_equal(c.intersect(org, down), hit)
        np.testing.assert_array_equal(c.occluded(org, down, np.full(n, 1.5)), blocked)
