"""Image texture lookup (core/textures.py, no bpy), as Cycles' Image Texture node reads."""
import numpy as np

from radiosity_addon.core.color import srgb_to_linear
from radiosity_addon.core.textures import sample_image, texel_index


def test_image_sampling_modes():
    pix = np.arange(12, dtype=np.float64).reshape(1, 4, 3)      # one row of 4 texels
    uv = np.array([[0.125, 0.5], [0.25, 0.5], [0.0, 0.5], [1.1, 0.5], [-0.1, 0.5]])
    lin = sample_image(pix, uv)[:, 0]
    np.testing.assert_allclose(lin[:2], [0.0, 1.5])              # a texel center; halfway
    np.testing.assert_allclose(lin[2], 4.5)                      # wraps: texels 3 and 0
    np.testing.assert_allclose(sample_image(pix, uv, "Closest")[:, 0], [0, 3, 0, 0, 9])
    ext = sample_image(pix, uv, "Linear", "EXTEND")[:, 0]
    np.testing.assert_allclose(ext[2:], [0.0, 9.0, 0.0])
    clip = sample_image(pix, uv, "Linear", "CLIP")[:, 0]
    np.testing.assert_allclose(clip[2:], [0.0, 0.9, 0.0])          # black beyond the edge
    mir = sample_image(pix, uv, "Linear", "MIRROR")[:, 0]
    np.testing.assert_allclose(mir[2], 0.0)


def test_texel_index_per_extension():
    i = np.array([-5, -1, 0, 3, 4, 7])
    assert texel_index(i, 4, "REPEAT")[0].tolist() == [3, 3, 0, 3, 0, 3]
    assert texel_index(i, 4, "EXTEND")[0].tolist() == [0, 0, 0, 3, 3, 3]
    assert texel_index(i, 4, "MIRROR")[0].tolist() == [3, 0, 0, 3, 3, 0]
    idx, inside = texel_index(i, 4, "CLIP")
    assert idx.tolist() == [0, 0, 0, 3, 3, 3] and inside.tolist() == [False, False, True, True, False, False]


def test_two_dimensional_bilinear_and_closest():
    pix = np.zeros((2, 2, 3))
    pix[0, 0], pix[0, 1], pix[1, 0], pix[1, 1] = 1.0, 2.0, 3.0, 4.0     # row 0 at v = 0
    uv = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.5, 0.5], [0.5, 0.25]])
    np.testing.assert_allclose(sample_image(pix, uv)[:, 0], [1.0, 2.0, 3.0, 2.5, 1.5])
    np.testing.assert_allclose(sample_image(pix, uv, "Closest")[:, 0], [1.0, 2.0, 3.0, 4.0, 2.0])
    # Cubic and Smart read as Linear.
    np.testing.assert_array_equal(sample_image(pix, uv, "Cubic"), sample_image(pix, uv))


def test_srgb_values_are_interpolated_as_stored_then_made_linear():
    pix = np.array([[[0.0] * 3, [1.0] * 3]])                           # a black and a white texel
    uv = np.array([[0.5, 0.5]])                                        # halfway between centers
    got = sample_image(pix, uv, srgb=True)[0, 0]
    assert got == srgb_to_linear(0.5) and abs(got - 0.214) < 1e-3     # not 0.5
    assert sample_image(pix, uv)[0, 0] == 0.5                          # float: linear already
    # Values outside [0, 1] are clipped before the curve.
    assert sample_image(pix * 2.0, uv, srgb=True)[0, 0] == 1.0


def test_grid_cells_number_the_grid_points_and_split_the_triangle_evenly():
    from radiosity_addon.core.textures import grid_cell, grid_points

    rng = np.random.default_rng(3)
    u, v = rng.random(200_000), rng.random(200_000)
    inside = u + v < 1
    for k in (1, 2, 4, 7):
        P = grid_points(k)
        assert P.shape == (k * k, 3) and np.allclose(P.sum(axis=1), 1) and (P > 0).all()
        assert (grid_cell(P[:, 1], P[:, 2], k) == np.arange(k * k)).all()
        share = np.bincount(grid_cell(u[inside], v[inside], k), minlength=k * k) / inside.sum()
        np.testing.assert_allclose(share, 1 / k ** 2, rtol=0.1)   # equal areas
    # On the edges and just outside: the nearest sub-triangle, never -1.
    assert (grid_cell(np.array([1.0, 0.0, 0.5, -0.1, 1.2]), np.array([0.0, 1.0, 0.5, 0.3, 0.3]), 4) >= 0).all()


def test_elements_reflect_their_own_part_of_their_parent_s_texture():
    """A face whose texture is dark on one side: its elements on that side reflect the
    dark part (their reflectance), and the detail inside an element is over its own mean."""
    from radiosity_addon.core.elements import subdivide
    from radiosity_addon.core.geometry import PatchScene
    from radiosity_addon.core.textures import ReflectanceGrid, grid_points, reflectance_at, texture_detail

    V = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0.0]])
    sc = PatchScene(V, [[0, 1, 2]], [[0.5, 0.5, 0.5]], [[0, 0, 0]])
    k = 8
    P = grid_points(k)
    dark = P[:, 1] < 0.5                          # u < 1/2: x < 2
    ratio = np.where(dark, 0.2, 1.0)[:, None] * np.ones(3)
    ratio /= ratio.mean(axis=0)
    sc.reflectance_grid = ReflectanceGrid(1, [0], ratio[None], k)
    m = np.mean(np.where(dark, 0.2, 1.0))
    np.testing.assert_allclose(reflectance_at(sc, [0, 0, 0], [0.1, 0.9, 0.9], [0.05, 0.05, 0.05])[:, 0],
                               np.minimum(0.5 * np.array([0.2, 1.0, 1.0]) / m, 1.0), rtol=1e-3)
    sc.reflectance[:] = 0.3                       # (no clipping at 1 below)
    el = subdivide(sc, 0.5).scene
    x = el.centroid[:, 0]
    assert el.reflectance[x < 1.5, 0].max() < 0.5 * el.reflectance[x > 2.5, 0].min()
    np.testing.assert_allclose(np.average(el.reflectance[:, 0], weights=el.area), 0.3, rtol=0.05)
    # An element on the dark side reflects its texels: the detail over its own mean is 1.
    e = int(np.flatnonzero(x < 1.0)[0])
    np.testing.assert_allclose(texture_detail(el, [e], [1 / 3], [1 / 3]), 1.0, rtol=1e-3)


def test_hits_read_the_grid_s_texel_lookup_and_elements_its_mean_over_them():
    """With the export's texel lookup on the grid (a stripe of x < 0.5 at 0.9, else 0.1,
    finer than any of its 4 x 4 cells): texture_detail(exact=True) is the lookup over the
    face's reflectance, at a face's own points and at an element's, turned into its
    parent's; without exact, the cell's mean; an element reflects the mean of 16 reads."""
    from radiosity_addon.core.elements import subdivide
    from radiosity_addon.core.geometry import PatchScene
    from radiosity_addon.core.textures import ReflectanceGrid, texture_detail

    V = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0.0]])
    sc = PatchScene(V, [[0, 1, 2]], [[0.25, 0.25, 0.25]], [[0, 0, 0]])
    grid = ReflectanceGrid(1, [0], np.ones((1, 16, 3)), 4)
    calls = []

    def lookup(tri, u, v):                         # x = 4 u on this face
        calls.append(len(tri))
        return np.where((4 * np.asarray(u) < 0.5)[:, None], 0.9, 0.1) * np.ones(3)

    grid.lookup = lookup
    sc.reflectance_grid = grid
    d = texture_detail(sc, [0, 0], [0.1, 0.5], [0.3, 0.3], exact=True)
    np.testing.assert_allclose(d[:, 0], [0.9 / 0.25, 0.1 / 0.25])
    np.testing.assert_allclose(texture_detail(sc, [0, 0], [0.1, 0.5], [0.3, 0.3]), 1.0)
    el = subdivide(sc, 0.25).scene
    xs = el.tri_vertices[:, :, 0]
    inside, outside = xs.max(axis=1) < 0.5 - 1e-9, xs.min(axis=1) > 0.5 + 1e-9
    assert inside.any() and outside.any()
    np.testing.assert_allclose(el.reflectance[inside, 0], 0.9)
    np.testing.assert_allclose(el.reflectance[outside, 0], 0.1)
    x = el.centroid[:, 0]
    # A hit on an element reads the texel under it, over the element's own reflectance.
    e = int(np.flatnonzero(x > 0.5)[0])
    np.testing.assert_allclose(texture_detail(el, [e], [1 / 3], [1 / 3], exact=True), 1.0)
    assert calls


def test_box_means_read_the_texels_under_a_region_not_one_texel():
    """summed_area / box_mean: a UV box reads the mean of the texels it covers (at least
    the nearest one); Repeat wraps, Extend clamps; 8-bit sRGB codes are made linear
    before they are averaged (the mean light reflected)."""
    from radiosity_addon.core.textures import box_mean, summed_area

    rng = np.random.default_rng(5)
    pix = rng.random((8, 16, 3))
    sat = summed_area(pix)
    lo = np.array([[0.0, 0.0], [0.25, 0.5], [-0.25, 0.9], [0.51, 0.26], [1.51, -0.74]])
    hi = np.array([[1.0, 1.0], [0.5, 0.75], [0.25, 1.2], [0.52, 0.27], [1.52, -0.73]])
    m = box_mean(sat, lo, hi)
    np.testing.assert_allclose(m[0], pix.reshape(-1, 3).mean(axis=0))
    np.testing.assert_allclose(m[1], pix[4:6, 4:8].reshape(-1, 3).mean(axis=0))
    tiled = np.tile(pix, (3, 3, 1))                 # rows 7..9, columns -4..3, wrapped
    np.testing.assert_allclose(m[2], tiled[8 + 7:8 + 10, 16 - 4:16 + 4].reshape(-1, 3).mean(axis=0))
    np.testing.assert_allclose(m[3], pix[2, 8])     # inside one texel: that texel
    np.testing.assert_allclose(m[4], pix[2, 8])     # the same, one tile over
    ext = box_mean(sat, lo[2:3], hi[2:3], "EXTEND")
    np.testing.assert_allclose(ext[0], pix[7:8, 0:4].reshape(-1, 3).mean(axis=0))   # clamped
    codes = np.zeros((1, 2, 3))
    codes[0, 1] = 1.0                                                        # black and white
    lin = box_mean(summed_area(codes, srgb=True), np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]))
    np.testing.assert_allclose(lin[0], 0.5)                                  # not sRGB 0.5 (0.21)
