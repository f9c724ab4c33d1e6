"""core.gloss: a Principled BSDF's specular lobe for the suns' light it reflects."""
import numpy as np
import pytest

from radiosity_addon.core import PatchScene, SunLight, principled
from radiosity_addon.core.gloss import HitLobe, Lobe, ggx, shoot, _half_cosines
from radiosity_addon.core.raycast import RayCaster
from radiosity_addon.core.scenes import _box_faces, grid, merge


def _cosine_dirs(n, rng):
    u1, u2 = rng.random(n), rng.random(n)
    r, p = np.sqrt(u1), 2 * np.pi * u2
    return np.stack([r * np.cos(p), r * np.sin(p), np.sqrt(1 - u1)], axis=1)


def _albedo(mu, rough, f0=0.04, n=400_000, seed=0):
    """pi x the mean of the BRDF over cosine-weighted light directions: the directional
    albedo seen from a view of cosine ``mu``, by Monte Carlo."""
    rng = np.random.default_rng(seed)
    v = np.array([np.sqrt(1 - mu * mu), 0.0, mu])
    l = _cosine_dirs(n, rng)
    z = np.array([0.0, 0.0, 1.0])
    cl, cv, ch, vh = _half_cosines(l, np.broadcast_to(v, l.shape), np.broadcast_to(z, l.shape))
    s = np.sqrt(f0)
    a2 = np.full(n, rough ** 4)
    return np.pi * ggx(cl, cv, ch, vh, a2, np.full(n, (1 + s) / (1 - s))).mean()


@pytest.mark.parametrize("rough", [0.3, 0.5, 0.7, 0.9])
def test_albedo_from_the_normal_matches_what_cycles_bake_keeps(rough):
    """The lobe's albedo seen from the normal is what the diffuse base loses under the
    layer in Cycles' own bake (principled.KEEP, measured with Cycles: 1 - KEEP at F0
    0.04), to within 0.002 -- the lobe is Cycles' layer, not a shape of our own."""
    j = list(principled.KEEP_F0).index(0.04)
    cycles = 1.0 - np.interp(rough, principled.KEEP_ROUGHNESS, principled.KEEP[:, j])
    ours = _albedo(1.0, rough)
    assert abs(ours - cycles) < 0.002, (rough, ours, cycles)


def test_the_brdf_is_reciprocal_and_grows_toward_grazing():
    rng = np.random.default_rng(1)
    l, v = _cosine_dirs(1000, rng), _cosine_dirs(1000, rng)
    z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), l.shape)
    a2, eta = np.full(1000, 0.5 ** 4), np.full(1000, 1.5)
    f_lv = ggx(*_half_cosines(l, v, z), a2, eta)
    f_vl = ggx(*_half_cosines(v, l, z), a2, eta)
    assert np.allclose(f_lv, f_vl, rtol=1e-9) and (f_lv >= 0).all()
    # Fresnel: the albedo seen from a grazing view is several times the normal one's.
    assert _albedo(0.2, 0.5) > 3 * _albedo(1.0, 0.5)


def _floor_in_a_box(rough=0.5, w=1.0, f0=0.04):
    """A 1 x 1 floor quad in the middle of a closed 10 m box seen from inside."""
    floor = grid([-0.5, -0.5, 1.0], [1, 0, 0], [0, 1, 0])
    v, t, part = merge([floor] + _box_faces([-5, -5, 0], [5, 5, 10], 2, inward=True))
    T = len(t)
    lobe = np.zeros((T, 3))
    lobe[part == 0] = (w, rough, f0)
    sc = PatchScene(v, t, np.full((T, 3), 0.5), np.zeros((T, 3)), lobe=lobe,
                    lights=[SunLight(direction=(0.0, -np.sin(0.6), -np.cos(0.6)), irradiance=(1.0, 1.0, 1.0))])
    return sc, part


def test_the_shot_carries_the_lobe_s_albedo_for_the_sun_s_direction():
    """The solve's one shot of the sun's gloss: what arrives on the box's walls is E A w
    times the directional albedo for the sun's incidence (the GGX integral above), and
    it lands around the mirror direction."""
    sc, part = _floor_in_a_box()
    lobe = Lobe.of(sc)
    tris = np.flatnonzero(part == 0)
    E = np.zeros((len(sc.triangles), 3))
    E[tris] = 1.0 * np.cos(0.6)
    with RayCaster(sc) as c:
        power = shoot(sc, c, lobe, np.arange(len(sc.triangles)), [E], sc.lights, seed=3, rays=20000)
    expect = np.cos(0.6) * 1.0 * _albedo(np.cos(0.6), 0.5)
    got = power.sum(axis=0) / 1.0
    assert np.allclose(got, expect, rtol=0.03), (got, expect)
    assert power[tris].sum() == 0.0                      # (not on itself)
    # Toward the mirror direction (up and toward -y): the top and the -y wall get most.
    top, front = (part == 2), (part == 3)
    assert power[top | front, 0].sum() > 0.7 * got[0]


def test_hit_lobe_takes_the_diffuse_share_of_the_sun_off_the_table_and_reads_the_rest():
    sc, part = _floor_in_a_box()
    lobe = Lobe.of(sc)
    T = len(sc.triangles)
    table = np.zeros((T, 3, 3))
    table[part == 0] = 2.0
    hl = HitLobe(lobe, sc.lights, [table])
    refl = np.full((T, 3, 3), 0.5 / np.pi * 2.0)
    hl.subtract(refl)
    g = lobe.g[np.flatnonzero(part == 0)[0]]
    assert 0.03 < g < 0.06                                  # w x GLOSS at roughness 0.5
    assert np.allclose(refl[part == 0], (0.5 - g) / np.pi * 2.0)
    assert np.allclose(refl[part != 0], 0.5 / np.pi * 2.0)  # (no lobe, no sun there)
    # Seen from the mirror direction the lobe is bright; from the other side, dark.
    t0 = np.flatnonzero(part == 0)[:1]
    n = np.array([[0.0, 0.0, 1.0]])
    l = -np.asarray(sc.lights[0].direction)
    mirror = np.array([[-l[0], -l[1], l[2]]])
    E = [np.full((1, 3), 2.0)]
    assert hl.at(t0, mirror, n, E)[0, 0] > 20 * hl.at(t0, l[None], n, E)[0, 0]


def test_cycles_filter_glossy_widens_every_lobe_after_a_diffuse_bounce():
    """Cycles raises a microfacet alpha after a bounce of pdf p to 0.5 sqrt(1 - p / blur)
    (Render > Light Paths > Filter Glossy, 1.0 by default): its bake sees a mirror floor's
    sunlit reflection reach the wall beside it (0.19 in Cycles, 0 with it off)."""
    from radiosity_addon.core.gloss import blur_alpha

    assert blur_alpha(0.0) == 0.0
    assert 0.43 < blur_alpha(1.0) < 0.45 and blur_alpha(10.0) > blur_alpha(1.0)
    sc, _ = _floor_in_a_box(rough=0.1)
    assert np.allclose(Lobe.of(sc).alpha[0], 0.01)                 # no blur: the material's
    sc.glossy_blur = 1.0
    lobe = Lobe.of(sc)
    assert np.isclose(lobe.alpha[0], blur_alpha(1.0)) and np.isclose(lobe.alpha_true[0], 0.01)
