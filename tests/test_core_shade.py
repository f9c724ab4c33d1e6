"""The shade stage (core, no bpy): shading points, the filtered gather, progress and cancel."""
import numpy as np
import pytest

from radiosity_addon.core import (Cancelled, PatchScene, PointLight, StageProgress, corner_radiance,
                                  corners_to_vertices, scenes, solve)
from radiosity_addon.core.raycast import RayCaster
from radiosity_addon.core.reconstruct import ShadingPoints, neighbour_filter


def _lit_room(n=6):
    """A closed box (inward faces) with a point lamp: every vertex of a wall grid has up
    to six triangle corners."""
    sc = scenes.closed_box(n=n, rho=0.6, emission=0.0)
    return PatchScene(sc.vertices, sc.triangles, sc.reflectance, sc.emission,
                      lights=[PointLight([0.3, 0.4, 0.6], [20.0, 20.0, 20.0], radius=0.05)])


def test_shading_points_merge_the_corners_of_a_vertex_and_part_them_at_a_wall_foot():
    sc = _lit_room(4)
    tris = np.flatnonzero(sc.valid)
    with RayCaster(sc) as caster:
        sp = ShadingPoints(sc, tris, 30.0, caster)
    # One point per vertex and wall: a box of 6 faces with 5x5 vertices each.
    assert len(sp) == 6 * 25
    assert sp.count.sum() == 3 * len(tris)
    assert np.allclose(np.linalg.norm(sp.N, axis=1), 1.0)
    # A wall standing on a floor vertex line: the floor's corners on either side of it
    # keep points of their own (each side sees other light).
    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 4, 4)          # floor, lines at x=0
    wv, wt = scenes.grid([0, -1, 0], [0, 2, 0], [0, 0, 1], 4, 2)            # wall on x = 0
    T = len(ft) + len(wt)
    sc2 = PatchScene(np.vstack([fv, wv]), np.vstack([ft, wt + len(fv)]), np.full((T, 3), 0.5),
                     np.zeros((T, 3)), lights=[PointLight([0.5, 0, 0.5], [10, 10, 10])])
    tris2 = np.arange(len(ft))
    with RayCaster(sc2) as caster:
        parted = ShadingPoints(sc2, tris2, 30.0, caster)
    merged = ShadingPoints(sc2, tris2, 30.0)                              # no probe rays
    assert len(merged) == 25
    assert len(parted) > len(merged)
    on_line = np.abs(parted.X[:, 0]) < 1e-6
    assert not on_line.any()          # every point on the wall's line moved to its side


def test_neighbour_filter_keeps_a_step_and_averages_noise():
    """Neighbours that agree within their noise are averaged; a step larger than the
    noise (a contact shadow) is kept."""
    rng = np.random.default_rng(0)
    v, t = scenes.grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 30, 30)
    sc = PatchScene(v, t, np.full((len(t), 3), 0.5), np.zeros((len(t), 3)))
    sp = ShadingPoints(sc, np.arange(len(t)))
    step = np.where(sp.X[:, 0] < 0.5, 1.0, 0.2)
    E = step[:, None] + rng.normal(0, 0.02, (len(sp), 1)) * np.ones((1, 3))
    se = np.full(len(sp), 0.02)
    out = neighbour_filter(sp, neighbour_filter(sp, E, se), se)
    far = np.abs(sp.X[:, 0] - 0.5) > 0.1
    assert np.std(out[far, 0] - step[far]) < 0.5 * np.std(E[far, 0] - step[far])
    assert np.abs(out[:, 0] - step).max() < 0.1       # the step is not smeared


def test_shade_stage_reports_progress_by_step_and_phases():
    sc = _lit_room(6)
    sol = solve(sc, tolerance=0.01, seed=0)
    seen = []

    def progress(info):
        seen.append(info)

    stats = {}
    L = corner_radiance(sc, sol, samples=16, seed=0, final_gather=2, gather_samples=64,
                        progress=progress, stats=stats)
    assert np.all(np.isfinite(L)) and L.mean() > 0
    assert seen and all(isinstance(i, StageProgress) for i in seen)
    steps = [i.step for i in seen]
    assert steps[0] == "placing shading points" and steps[1] == "direct light"
    assert "gather 1/2" in steps and "gather 2/2" in steps
    fr = [i.fraction for i in seen]
    assert all(0.0 <= f <= 1.0 for f in fr)
    names = [p["name"] for p in stats["phases"]]
    assert names == ["placing shading points", "direct light", "face centres", "gather 1/2", "gather 2/2"]
    assert all(p["rays"] > 0 and p["seconds"] >= 0 for p in stats["phases"][1:])
    assert stats["rays"] == sum(p["rays"] for p in stats["phases"])
    assert stats["points"] == 6 * 49


def test_shade_stage_cancels_when_progress_returns_false():
    sc = _lit_room(6)
    sol = solve(sc, tolerance=0.01, seed=0)
    calls = []

    def progress(info):
        calls.append(info.step)
        return info.step != "gather 1/2"          # stop once the gather starts

    with pytest.raises(Cancelled):
        corner_radiance(sc, sol, samples=16, seed=0, final_gather=2, gather_samples=64,
                        progress=progress)
    assert "gather 2/2" not in calls


def test_shade_noise_per_vertex_is_that_of_its_corners_samples():
    """Two seeds differ per vertex by no more than when every triangle corner took its
    own samples at the same settings (measured: 0.338 % then, 0.335 % with the shading
    points, which cast 0.29M rays here where the corners cast 0.70M)."""
    sc = _lit_room(8)
    sol = solve(sc, tolerance=0.01, seed=0)
    V = [corners_to_vertices(sc, corner_radiance(sc, sol, samples=32, seed=s, final_gather=2,
                                                  gather_samples=128)) for s in (0, 1)]
    noise = np.sqrt(np.mean((V[0] - V[1]) ** 2) / 2) / V[0].mean()
    assert noise < 0.004, noise


def test_coarse_face_warning_names_the_light_of_the_scene():
    """The 'faces too large for the light on them' warning says which kind of light does
    it: a scene lit by sun and sky only has no lamp to blame."""
    from radiosity_addon.core import SunLight
    from radiosity_addon.core.direct import coarse_cause

    v, t = scenes.grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 2, 2)
    rho, em = np.full((len(t), 3), 0.5), np.zeros((len(t), 3))
    outdoor = PatchScene(v, t, rho, em, lights=[SunLight([0, 0, -1], [3, 3, 3])], sky=[0.2, 0.3, 0.5])
    cause = coarse_cause(outdoor)
    assert "lamp" not in cause and "sun" in cause and "sky" in cause
    lamp = PatchScene(v, t, rho, em, lights=[PointLight([0.5, 0.5, 0.2], [10, 10, 10])])
    assert coarse_cause(lamp) == "a lamp close to a big face"


def _welded_box(lo, hi):
    """A closed box (outward faces, welded corners) with the smooth normals of a long
    welded strip along x (vertex normals leaning out of both long edges, as on a baseboard
    cut into segments) as corner normals: (vertices, triangles, corner normals (T,3,3))."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    t = np.array([[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads])
    vn = np.sign(v - 0.5 * (lo + hi))
    vn[:, 0] = 0.0
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    return v, t, vn[t]


def test_smooth_box_pressed_against_a_wall_keeps_its_top_edge_lit():
    """A welded smooth-shaded baseboard against a wall: the shading normal of its top back
    edge leans into the wall.  Its top face's corners there must see the lamp (they baked
    0: their rays started behind the wall)."""
    wv, wt = scenes.grid([-1, 0, 0], [2, 0, 0], [0, 0, 1], 4, 4)           # wall y=0, faces -y
    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 1, 0], 4, 4)           # floor, faces +z
    bv, bt, bn = _welded_box([-0.5, -0.02, 0.0], [0.5, 0.0, 0.08])          # back on the wall
    V = np.vstack([wv, fv, bv])
    T = np.vstack([wt, ft + len(wv), bt + len(wv) + len(fv)])
    n_plain = len(wt) + len(ft)
    cn = np.zeros((len(T), 3, 3))
    cn[n_plain:] = bn
    sc = PatchScene(V, T, np.full((len(T), 3), 0.7), np.zeros((len(T), 3)), corner_normal=cn,
                    lights=[PointLight([0.0, -0.6, 0.6], [30.0, 30.0, 30.0])])
    # The box's faces face out (their winding).
    out = sc.tri_vertices[n_plain:].mean(axis=1) - np.array([0.0, -0.01, 0.04])
    assert np.all(np.einsum("ij,ij->i", sc.normal[n_plain:], out) > 0)
    L = corner_radiance(sc, solve(sc, tolerance=0.01, seed=0), samples=32, final_gather=1,
                        gather_samples=64)
    box_t = np.arange(n_plain, len(T))
    top = box_t[sc.normal[box_t, 2] > 0.9]
    on_wall = np.abs(sc.vertices[sc.triangles[top], 1]) < 1e-9               # (top, 3)
    vals = L[top][on_wall].sum(axis=1)
    front = L[top][~on_wall].sum(axis=1)
    assert vals.min() > 0.3 * front.mean(), (vals, front.mean())


def _penumbra_scene():
    """A 1 x 1 floor (40 x 40 quads) half shaded by a square blocker 0.3 above it, lit by
    a soft lamp (radius 0.2) over the blocker's edge: a wide penumbra across the floor."""
    fv, ft = scenes.grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 40, 40)
    bv, bt = scenes.grid([-1, -0.5, 0.3], [0, 2, 0], [1.5, 0, 0], 1, 1)       # faces down
    T = len(ft) + len(bt)
    sc = PatchScene(np.vstack([fv, bv]), np.vstack([ft, bt + len(fv)]), np.full((T, 3), 0.5),
                    np.zeros((T, 3)), lights=[PointLight([0.5, 0.5, 0.8], [30.0] * 3, radius=0.2)])
    return sc, np.arange(len(ft))


def test_adaptive_shadow_samples_are_unbiased_in_a_penumbra():
    """The adaptive direct light spends the rest of a point's samples only near a
    penumbra.  Deciding that from the point's own first samples biased it: the dark end
    of a penumbra (a first round that happened to see none of the lamp stopped there) came
    out at 0.43 of its light, its bright end up to +0.5 %, a short block's top on the
    Cornell box +24 %.  Deciding from the neighbours' samples leaves it unbiased."""
    from radiosity_addon.core.direct import direct_irradiance

    sc, tris = _penumbra_scene()
    with RayCaster(sc) as caster:
        sp = ShadingPoints(sc, tris, 30.0, caster)
        full = direct_irradiance(sc, caster, sp.X, sp.N, sc.lights, samples=4096, seed=99)[:, 0]
        p = full / full.max()
        est, own = [], []
        for seed in range(16):
            kw = dict(samples=32, seed=seed, adaptive=True)
            est.append(direct_irradiance(sc, caster, sp.X, sp.N, sc.lights,
                                         neighbours=sp.corner.reshape(-1, 3), **kw)[:, 0])
            own.append(direct_irradiance(sc, caster, sp.X, sp.N, sc.lights, **kw)[:, 0])
    est, own = np.mean(est, axis=0), np.mean(own, axis=0)
    for lo, hi in ((0.001, 0.2), (0.2, 0.8), (0.8, 0.999)):
        m = (p > lo) & (p < hi)
        assert m.sum() > 30
        r, r_own = est[m].mean() / full[m].mean(), own[m].mean() / full[m].mean()
        print(f"\n[adaptive] penumbra {lo}-{hi}: {r:.4f} of the full count's light "
              f"(deciding from its own samples: {r_own:.4f})")
        assert abs(r - 1) < 0.01
    dark = (p > 0.001) & (p < 0.2)
    assert own[dark].mean() / full[dark].mean() < 0.97        # the old rule, for the record
    # Lit points far from the penumbra take only the first round, and are right.
    lit = p >= 0.999
    assert np.allclose(est[lit], full[lit], rtol=0.03)


def _room_with_shaded_lamp(n=8, lamp=(0.8, 0.8, 0.55)):
    """A closed 1 m box and, near one corner, a point lamp inside an open lamp shade (a
    tube 2.5 cm around it, 9 cm tall, facing inward): the inside of the shade is a small
    face hundreds of times as bright as the walls, which most gather rays miss."""
    room = scenes._box_faces([0, 0, 0], [1.0, 1.0, 1.0], n, inward=True)
    seg, rings, r = 20, 4, 0.025
    a = 2 * np.pi * np.arange(seg) / seg
    z = lamp[2] - 0.04 + 0.09 * np.arange(rings + 1) / rings
    V = np.array([[lamp[0] + r * np.cos(t), lamp[1] + r * np.sin(t), zz] for zz in z for t in a])
    T = []
    for i in range(rings):
        for j in range(seg):
            p, q = i * seg + j, i * seg + (j + 1) % seg
            T += [[p, p + seg, q], [q, p + seg, q + seg]]        # normals toward the axis
    v, t, part = scenes.merge(room + [(V, np.array(T))])
    rho = np.full((len(t), 3), 0.7)
    return PatchScene(v, t, rho, np.zeros((len(t), 3)), material_index=part,
                      lights=[PointLight(list(lamp), [25.0, 25.0, 25.0], radius=0.004)]), part


def _walls(sc, part, seed, gather_samples=256):
    sol = solve(sc, tolerance=0.01, seed=seed)
    L = corners_to_vertices(sc, corner_radiance(sc, sol, samples=16, seed=seed, final_gather=2,
                                                gather_samples=gather_samples))
    on_walls = np.zeros(len(sc.vertices), bool)
    on_walls[sc.triangles[part < 6].ravel()] = True
    return L[on_walls].mean(axis=1)


def test_bright_faces_are_shot_not_only_gathered(monkeypatch):
    """The walls around a lamp shade: gather rays that find the shade's inside made
    fireflies (two seeds differed by 26 % per vertex with the gather alone, 1.3 % now); shooting
    from it as well, joined by MIS, leaves the same mean as a converged gather."""
    from radiosity_addon.core import bright

    sc, part = _room_with_shaded_lamp()
    a, b = _walls(sc, part, 0), _walls(sc, part, 1)
    spread = np.sqrt(np.mean((a - b) ** 2) / 2) / np.mean(a + b) * 2
    monkeypatch.setattr(bright, "BRIGHT_FACTOR", np.inf)           # the gather alone
    a0, b0 = _walls(sc, part, 0), _walls(sc, part, 1)
    spread0 = np.sqrt(np.mean((a0 - b0) ** 2) / 2) / np.mean(a0 + b0) * 2
    ref = _walls(sc, part, 7, gather_samples=4096)                 # converged gather
    assert spread < 0.5 * spread0, (spread, spread0)
    # (the reference's own mean is about 1.5 % noisy: ~4k of its rays find the shade)
    assert abs(np.mean(a + b) / (2 * np.mean(ref)) - 1) < 0.04
    assert np.sqrt(np.mean(((a + b) / 2 - ref) ** 2)) / np.mean(ref) < 0.6 * spread0


def _cavity(inward):
    """A closed box around a point lamp, and a small box inside it: the sofa's base
    around its lamp.  ``inward``: the box's faces look inside (fronts); else outside,
    as a modelled closed object's do, and the inside is their backs (two-sided)."""
    cav = scenes._box_faces([0, 0, 0], [1.0, 0.6, 0.4], 6, inward=inward)
    probe = scenes._box_faces([0.2, 0.1, 0.05], [0.4, 0.5, 0.25], 3, inward=False)
    v, t, part = scenes.merge(cav + probe)
    sc = PatchScene(v, t, np.full((len(t), 3), 0.6), np.zeros((len(t), 3)), material_index=part,
                    two_sided=True, lights=[PointLight([0.7, 0.3, 0.2], [10.0, 10.0, 10.0], radius=0.02)])
    return sc, part >= 6


@pytest.mark.parametrize("final_gather", [0, 2])
def test_lit_inside_of_a_closed_object_is_not_buried(final_gather):
    """The inside of a closed box is buried only if no light gets there.  With a lamp
    inside, the box's backs are surfaces: the small box inside bakes as if the big box's
    faces looked inward (before: its backs were taken for the inside of a solid, the
    small box baked 0.29 where it should bake 0.90, the interior's sofa 10 % dark)."""
    out = {}
    for inward in (True, False):
        sc, probe = _cavity(inward)
        sol = solve(sc, tolerance=0.001, seed=0)
        if not inward:
            assert len(sol.backs) == int((~probe).sum())       # every inside back is a patch
        L = corner_radiance(sc, sol, samples=32, seed=0, final_gather=final_gather, gather_samples=256)
        out[inward] = L[probe].mean()
    assert abs(out[False] / out[True] - 1) < 0.03, out


def test_direct_out_is_the_direct_part_of_the_colors():
    """corner_radiance(direct_out=...) hands back the direct part (bench_split's Cycles
    comparison of direct and indirect light apart): on a lone floor under a lamp, with
    nothing to reflect light back, it is the whole result; in a closed room the rest,
    the indirect light, is positive at every corner and about what the furnace-like
    closed room's reflections give (rho / (1 - rho) of the direct light on average)."""
    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 4, 4)
    T = len(ft)
    lone = PatchScene(fv, ft, np.full((T, 3), 0.5), np.zeros((T, 3)),
                      lights=[PointLight([0.2, 0.1, 0.8], [10.0, 10.0, 10.0])])
    d = {}
    L = corner_radiance(lone, solve(lone, tolerance=1e-3, seed=1), samples=16, final_gather=2,
                        gather_samples=32, seed=1, direct_out=d)
    assert d["radiance"].shape == L.shape and L.max() > 0
    np.testing.assert_allclose(d["radiance"], L, rtol=1e-12, atol=1e-12)

    room = _lit_room(4)
    d = {}
    L = corner_radiance(room, solve(room, tolerance=1e-3, seed=1), samples=32, final_gather=2,
                        gather_samples=128, seed=1, direct_out=d)
    ind = L - d["radiance"]
    assert ind.min() > 0
    # Closed room of rho = 0.6: all light that arrives is direct / (1 - rho) on the area
    # average, so the indirect part is rho / (1 - rho) = 1.5 times the direct part.
    area = room.area[:, None]
    ratio = (ind.mean(axis=1) * area).sum() / (d["radiance"].mean(axis=1) * area).sum()
    print("indirect / direct", ratio)
    assert 1.35 < ratio < 1.65, ratio


def _smooth_prism_on_floor(sides=8, r=0.3, h=1.0):
    """A welded, smooth-shaded low-poly column (radial vertex normals, 22.5 degrees off
    each side face) standing on a floor grid that does not follow it, as Sponza's columns:
    every side vertex is one position and shading normal split into a point per face
    plane."""
    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 7, 7)
    a = 2 * np.pi * (np.arange(sides) + 0.5) / sides
    ring = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    cv = np.vstack([np.c_[ring, np.zeros(sides)], np.c_[ring, np.full(sides, h)]])
    ct = []
    for i in range(sides):
        j = (i + 1) % sides
        ct += [[i, j, sides + j], [i, sides + j, sides + i]]
    ct = np.array(ct)
    vn = np.c_[ring / r, np.zeros(2 * sides)[:sides]]
    cn = np.vstack([vn, vn])[ct]
    V = np.vstack([fv, cv])
    T = np.vstack([ft, ct + len(fv)])
    corner_normal = np.zeros((len(T), 3, 3))
    corner_normal[len(ft):] = cn
    sc = PatchScene(V, T, np.full((len(T), 3), 0.6), np.zeros((len(T), 3)),
                    corner_normal=corner_normal,
                    lights=[PointLight([0.8, 0.5, 1.5], [30.0, 30.0, 30.0])])
    return sc, len(ft)


def test_points_split_by_their_faces_planes_share_gather_rays_without_bias():
    """The points of one vertex and shading normal that the face planes split (a smooth
    low-poly column's side) share one set of gather rays, each keeping those above its own
    face: fewer rays, the same estimate as rays of their own (within the noise)."""
    from radiosity_addon.core.direct import corner_gather

    sc, n_floor = _smooth_prism_on_floor()
    rc = RayCaster(sc)
    tri_ok = np.flatnonzero(sc.valid)
    sp = ShadingPoints(sc, tri_ok, 30.0, rc)
    _, size = np.unique(sp.group, return_counts=True)
    assert (size >= 2).sum() >= 8          # the top ring (the foot on the floor parts)
    rng = np.random.default_rng(3)
    refl = np.repeat(rng.uniform(0.05, 0.5, (sc.n_triangles, 1, 3)), 3, axis=1)
    out = {}
    for name, groups in (("own", None), ("shared", sp.group)):
        before = rc.rays
        _, E, m2, _ = corner_gather(sc, rc, sp.X, sp.N, refl, None, samples=2048, seed=11,
                                    moments=True, tris=sp.tri, geometric=sp.Ng, groups=groups)
        lum = E @ np.array([0.2126, 0.7152, 0.0722])
        se = np.sqrt(np.maximum(m2 - lum ** 2, 0.0) / 2048)
        out[name] = (lum, se, rc.rays - before)
    (l1, s1, r1), (l2, s2, r2) = out["own"], out["shared"]
    split = np.isin(sp.group, np.unique(sp.group)[size >= 2])
    # One set of rays per group: the split points' own sets saved.
    assert r1 - r2 == (split.sum() - (size >= 2).sum()) * 2048, (r1, r2)
    z = (l1 - l2)[split] / np.sqrt(s1[split] ** 2 + s2[split] ** 2 + 1e-30)
    assert abs(z.mean()) < 4 / np.sqrt(split.sum()) + 0.3, z.mean()
    assert np.sqrt(np.mean(z ** 2)) < 1.6, np.sqrt(np.mean(z ** 2))
    assert abs(l2[split].mean() / l1[split].mean() - 1) < 0.02


def test_near_hits_read_the_sky_through_their_bounce_ray_as_a_shadow_ray_would():
    """A near hit's sky light is read by its bounce ray (cosine-weighted like the sky's
    own shadow ray): the same estimate as one more shadow ray to the sky, one ray fewer.
    A box on a floor under a sun and a sky: the box's foot gathers near hits on the floor."""
    from radiosity_addon.core.direct import NearHits, corner_gather, light_sources
    from radiosity_addon.core.lights import SunLight

    fv, ft = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 3, 3)
    bv, bt, _ = _welded_box([-0.2, -0.2, 0.0], [0.2, 0.2, 0.4])
    V = np.vstack([fv, bv])
    T = np.vstack([ft, bt + len(fv)])
    sc = PatchScene(V, T, np.full((len(T), 3), 0.6), np.zeros((len(T), 3)), sky=[0.5, 0.6, 0.7],
                    lights=[SunLight([-0.4, -0.3, -0.85], [3.0, 3.0, 3.0])])
    rc = RayCaster(sc)
    # Points along the box's foot, on the floor beside it.
    x = np.linspace(-0.18, 0.18, 40)
    X = np.c_[x, np.full(40, -0.205), np.full(40, 1e-3)]
    Nrm = np.tile([0.0, 0.0, 1.0], (40, 1))
    refl = np.full((sc.n_triangles, 3, 3), 0.05)
    sources = light_sources(sc, emitters=False)
    assert any(type(s).__name__ == "SkyLight" for s in sources)
    res = []
    for through_bounce in (True, False):
        near = NearHits(sources, sc, 1.0)
        if not through_bounce:                       # the sky as one more shadow ray
            near.sky, near.shadowed = None, list(near.sources)
        before = rc.rays
        _, E, m2, _ = corner_gather(sc, rc, X, Nrm, refl, None, samples=4096, seed=5,
                                    moments=True, near=near)
        res.append((E.mean(axis=0), rc.rays - before))
    (e1, r1), (e2, r2) = res
    assert np.all(np.abs(e1 / e2 - 1) < 0.02), (e1, e2)
    assert e1[2] > e1[0] * 1.05                      # the sky's blue is in it
    assert r1 < r2


def test_a_tiny_patch_s_noisy_solve_value_does_not_light_its_surroundings():
    """One shot ray on a tiny patch: the solve's estimate there is the ray's power over
    the patch's area (Sponza: 3000 W/m^2 where the light is about 5; 25 patches held a
    fifth of the solve's indirect power), and the gather's hits, the bright faces and
    the near hits read it.  With four fifths of a lit room's indirect power moved onto a
    1 mm^2 chip (the rest scaled down: the same power), no corner comes out brighter than
    1.5 times the room's brightest corner without it, and the mean stays within 3 % (1.12
    without the bound; the power above it, reconstruct.indirect_cap, is spread as ambient light; the
    bound holds the furnace's exact L = Le / (1 - rho), test_core_lights)."""
    from test_core_solve import box_room
    import radiosity_addon.core.reconstruct as R

    room = box_room(6)
    # A 1 mm^2 chip lying 1 cm over the floor's middle (a bolt's head in a hall).
    chip = np.array([[0.5, 0.5, 0.01], [0.5014, 0.5, 0.01], [0.5, 0.5014, 0.01]])
    V = np.vstack([room.vertices, chip])
    n0 = len(room.vertices)
    Tr = np.vstack([room.triangles, [[n0, n0 + 1, n0 + 2]]])
    sc = PatchScene(V, Tr, np.vstack([room.reflectance, [[0.7, 0.7, 0.7]]]),
                    np.vstack([room.emission, [[0.0, 0.0, 0.0]]]),
                    material_index=np.r_[room.material_index, 9])
    sol = solve(sc, tolerance=1e-3, seed=2)
    ref = R.corner_radiance(sc, sol, samples=16, final_gather=2, gather_samples=64)
    E = sol.irradiance_indirect.copy()
    A = sc.area * sc.valid
    total = (E * A[:, None]).sum(axis=0)
    t = sc.n_triangles - 1                      # the chip
    others = np.ones(len(E), bool)
    others[t] = False
    E[others] *= 0.2 * total / (E[others] * A[others, None]).sum(axis=0)
    E[t] = 0.8 * total / A[t]
    sol.irradiance_indirect = E
    out = R.corner_radiance(sc, sol, samples=16, final_gather=2, gather_samples=64)
    assert np.all(np.isfinite(out))
    lit = sc.emission.sum(1) == 0
    ratio = out[lit].mean() / ref[lit].mean()
    print(f"\n[tiny patch] brightest corner {ref[lit].max():.3f} -> {out[lit].max():.3f}, mean "
          f"{ratio:.4f} of the unmoved solve's, with 4/5 of the power on a 1 mm^2 chip")
    assert out[lit].max() < 1.5 * ref[lit].max(), (out[lit].max(), ref[lit].max())
    assert abs(ratio - 1) < 0.03, ratio


def _room_with_hung_panel_and_block(n=12):
    """A closed 1 m room (inward faces), a glowing panel hung 0.5 mm under its ceiling
    (two-sided emission, as Cycles' mesh lights), a closed block standing on its floor:
    the ceiling's corners over the panel see its glowing back at 0.5 mm, the floor's
    corners under the block the block's inside."""
    room = scenes._box_faces([0, 0, 0], [1.0, 1.0, 1.0], n, inward=True)
    panel = scenes.grid([0.35, 0.35, 1.0 - 5e-4], [0, 0.3, 0], [0.3, 0, 0], 2, 2)   # facing down
    block = scenes._box_faces([0.23, 0.27, 0.0], [0.61, 0.69, 0.4], 2, inward=False)
    v, t, part = scenes.merge(room + [panel] + block)
    T = len(t)
    em = np.zeros((T, 3))
    em[part == 6] = 20.0
    rho = np.full((T, 3), 0.7)
    rho[part == 6] = 0.0
    return PatchScene(v, t, rho, em, material_index=part, two_sided_emission=True), part


def test_faces_buried_under_a_light_are_shot_and_faces_buried_in_a_solid_are_not(monkeypatch):
    """The bright faces (core.bright) are shot as well as gathered; a face with a corner
    the gather's hits may not read (buried) was never shot.  The ceiling's faces over a
    panel hung 0.5 mm under it are buried only under the panel's glowing back: very
    bright, and found by few gather rays through the gap (on the 32-quad Cornell box,
    blotches of floor and wall vertices 30 % bright; its noise 1.28 -> 0.85 % per vertex
    shot).  They are shot now; the floor cells under the block's edge, buried in a solid,
    are not (shot rays from their buried part leaked out of open solids on Sponza).
    """
    from radiosity_addon.core import bright

    sc, part = _room_with_hung_panel_and_block()
    seen = {}
    init = bright.BrightFaces.__init__

    def spy(self, *a, **kw):
        init(self, *a, **kw)
        seen.update(exclude=np.asarray(kw["exclude"]), entries=self.entries.copy())

    monkeypatch.setattr(bright.BrightFaces, "__init__", spy)
    sol = solve(sc, tolerance=0.01, seed=0)
    corner_radiance(sc, sol, samples=16, seed=0, final_gather=2, gather_samples=64)
    with RayCaster(sc) as caster:
        p2t = caster.prim_to_tri
    C = sc.tri_vertices.mean(axis=1)
    tri_of = p2t[:len(p2t)]
    ceiling = part[tri_of] == 1
    over = ceiling & (np.abs(C[tri_of, 0] - 0.5) < 0.14) & (np.abs(C[tri_of, 1] - 0.5) < 0.14)
    floor = part[tri_of] == 0
    under_edge = floor & (C[tri_of, 0] > 0.2) & (C[tri_of, 0] < 0.64) & (C[tri_of, 1] > 0.24) & (C[tri_of, 1] < 0.72)
    ex = seen["exclude"][:len(p2t)]
    assert over.any() and under_edge.any()
    assert not ex[over].any()                      # under the light: shot like any face
    # the floor cells with a corner under the block: not shot
    assert ex[under_edge].sum() >= 0.5 * under_edge.sum()
    # the ceiling's faces right over the panel are bright and shot
    shot = np.zeros(len(p2t), bool)
    e = seen["entries"]
    shot[e[e < len(p2t)]] = True
    assert shot[over].any()


def test_bright_faces_share_their_rays_by_how_many_reach_the_baked_faces():
    """Two bright panels of the same power over a floor, one covered 1 mm below by a
    plate that faces away from it: the covered one's rays end on the plate's back, and it
    takes far fewer rays per m^2 than the open one (rays by power x sqrt(landing share),
    a pilot of a few rays telling the share; by power alone they were equal)."""
    from radiosity_addon.core.bright import BrightFaces

    floor = scenes.grid([-1, -1, 0], [2, 0, 0], [0, 2, 0], 4, 4)
    open_p = scenes.grid([-0.8, -0.2, 1.0], [0, 0.4, 0], [0.4, 0, 0], 1, 1)     # facing down
    covered = scenes.grid([0.4, -0.2, 1.0], [0, 0.4, 0], [0.4, 0, 0], 1, 1)
    plate = scenes.grid([0.35, -0.25, 0.999], [0, 0.5, 0], [0.5, 0, 0], 1, 1)  # faces down too
    v, t, part = scenes.merge([floor, open_p, covered, plate])
    T = len(t)
    sc = PatchScene(v, t, np.full((T, 3), 0.5), np.zeros((T, 3)))
    refl = np.full((T, 3, 3), 0.1)
    refl[(part == 1) | (part == 2)] = 100.0
    refl[part == 3] = 0.0
    tris = np.flatnonzero(part == 0)
    sp = ShadingPoints(sc, tris)
    with RayCaster(sc) as caster:
        bf = BrightFaces(sc, caster, sp, tris, refl, None, np.full(len(sp), 64.0), seed=3)
        tri = caster.prim_to_tri[bf.entries]
    assert set(part[tri]) == {1, 2}
    per_area = bf.n / sc.area[tri]
    assert per_area[part[tri] == 2].max() < 0.3 * per_area[part[tri] == 1].min()


def test_shot_light_at_a_point_is_bounded_by_the_rays_that_reach_it():
    """No point receives more than pi times the radiance of the shot rays that land on
    it: a fine floor under a dim panel (radiance 1), in a scene whose other bright panel is
    100 times as bright, read spikes up to 100 pi (one ray on a tiny hat) while the
    bound was the brightest face of the scene."""
    from radiosity_addon.core.bright import BrightFaces

    fa = scenes.grid([-3, -0.5, 0], [1, 0, 0], [0, 1, 0], 4, 4)
    pa = scenes.grid([-2.7, -0.2, 0.5], [0, 0.4, 0], [0.4, 0, 0], 1, 1)        # radiance 100
    fb = scenes.grid([0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], 40, 40)
    pb = scenes.grid([0.05, 0.05, 0.01], [0, 0.1, 0], [0.1, 0, 0], 1, 1)       # radiance 1
    wall = scenes.grid([-1, -1, -0.1], [0, 2, 0], [0, 0, 2], 1, 1)             # between them
    v, t, part = scenes.merge([fa, pa, fb, pb, wall])
    T = len(t)
    sc = PatchScene(v, t, np.full((T, 3), 0.5), np.zeros((T, 3)))
    refl = np.full((T, 3, 3), 0.01)
    refl[part == 1] = 100.0
    refl[part == 3] = 1.0
    tris = np.flatnonzero((part == 0) | (part == 2))
    sp = ShadingPoints(sc, tris)
    near_b = sp.X[:, 0] > -0.5
    with RayCaster(sc) as caster:
        bf = BrightFaces(sc, caster, sp, tris, refl, None, np.full(len(sp), 16.0), seed=0)
        E = bf.irradiance(refl, None, merged=False)
    assert set(part[caster.prim_to_tri[bf.entries]]) == {1, 3}
    assert E[near_b].max() <= np.pi * (1.0 + 1e-6)
    assert E[~near_b].max() > np.pi * 1.0          # (the bright room's floor is not held to it)


def test_a_lone_corner_is_shaded_at_its_point_in_cycles_bake():
    """A corner that is its vertex's only corner is shaded where Cycles' vertex bake shades
    it, 1e-4 of its coordinates toward its triangle's centroid (1.4 mm here), not on the
    vertex: a sliver of another surface 30 um over the vertex, 0.3 mm across, shadows the
    vertex but not that point (Sponza's roof ridges, whose slopes overlap: such corners got
    no sun and no sky)."""
    from radiosity_addon.core.reconstruct import _cycles_corners

    V0 = np.array([10.0, 10.0, 0.0])
    floor = np.array([V0, V0 + [-4.0, 0.5, 0.0], V0 + [0.5, -4.0, 0.0]])
    h, r = 3e-5, 3e-4                                    # the sliver: 30 um up, 0.3 mm around
    cover = np.array([V0 + [-r, -r, h], V0 + [2 * r, -r, h], V0 + [-r, 2 * r, h]])
    V = np.vstack([floor, cover])
    T = np.array([[0, 1, 2], [3, 4, 5]])                 # both face up
    lamp = PointLight(V0 + [-1.0, -1.0, 2.0], [400.0, 400.0, 400.0])
    sc = PatchScene(V, T, np.array([[0.5] * 3, [0.0] * 3]), np.zeros((2, 3)), lights=[lamp])
    with RayCaster(sc) as caster:
        sp = ShadingPoints(sc, np.array([0]), 30.0, caster)
        sol = solve(sc, tolerance=1e-3, seed=0)
        L = corner_radiance(sc, sol, samples=16, caster=caster, final_gather=False)
    qc = _cycles_corners(sc, np.array([0]))[0]
    np.testing.assert_allclose(sp.X[sp.corner[:3]], qc, atol=1e-9)
    # The lamp's closed form at that point: E = P / (4 pi) cos / d^2, radiance rho E / pi.
    d = lamp.position - qc[0]
    E = 400.0 / (4 * np.pi) * d[2] / np.linalg.norm(d) ** 3
    assert abs(L[0, 0, 0] / (0.5 * E / np.pi) - 1) < 0.01, (L[0, 0], 0.5 * E / np.pi)


def test_a_light_only_bake_spends_its_gather_rays_on_dark_surfaces_too():
    """A light-only bake shows every surface white: a dark floor's light is shown as much
    as a white one's, and its noise must be no larger.  (The gather once weighed each
    point's error by its reflectance: the dark half of this floor, rho 0.05 beside 0.7,
    took the fewest rays and was 3.9-4.8x as noisy as the white half, seed to seed.)"""
    sc = scenes.closed_box(n=10, rho=0.7, emission=0.0)
    c = sc.vertices[sc.triangles].mean(axis=1)
    rho = np.full((len(c), 3), 0.7)
    rho[(c[:, 2] < 1e-6) & (c[:, 0] < 0.5)] = 0.05
    room = PatchScene(sc.vertices, sc.triangles, rho, np.zeros((len(c), 3)),
                      lights=[PointLight([0.5, 0.5, 0.8], [10.0, 10.0, 10.0], radius=0.05)],
                      display_reflectance=np.ones((len(c), 3)))      # light-only
    sol = solve(room, tolerance=0.01, seed=0)
    V = [corners_to_vertices(room, corner_radiance(room, sol, samples=32, seed=s, final_gather=2,
                                                    gather_samples=64)) for s in range(4)]
    v = room.vertices
    inner = (v[:, 2] < 1e-6) & (v[:, 1] > 0.05) & (v[:, 1] < 0.95)
    dark = inner & (v[:, 0] > 0.05) & (v[:, 0] < 0.45)
    white = inner & (v[:, 0] > 0.55) & (v[:, 0] < 0.95)
    d2 = np.mean([(V[a] - V[b]) ** 2 / 2 for a, b in ((0, 1), (2, 3))], axis=0)
    ratio = np.sqrt(d2[dark].mean() / d2[white].mean())
    assert ratio < 1.6, ratio


def _box_on_a_floor_under_the_sky():
    fv, ft = scenes.grid([-2, -2, 0], [4, 0, 0], [0, 4, 0], 16, 16)
    v, t, _ = scenes.merge([(fv, ft)] + list(scenes._box_faces([-0.5, -0.5, 0], [0.5, 0.5, 1], 4, inward=False)))
    T = len(t)
    return PatchScene(v, t, np.full((T, 3), 0.5), np.zeros((T, 3)), sky=[1.0, 1.0, 1.0]), len(fv)


def test_the_gather_s_rays_that_leave_the_scene_sample_the_sky_too(monkeypatch):
    """A gather ray that leaves the scene is a cosine-weighted sample of the sky, as the
    direct light's sky samples are; the sky's light takes both (reconstruct
    _SKY_FROM_GATHER): per-vertex noise seed to seed 2.0 % -> 1.0 % here, the mean the same as
    with 32 times the light samples."""
    from radiosity_addon.core import reconstruct as R

    sc, n_floor = _box_on_a_floor_under_the_sky()
    sol = solve(sc, tolerance=0.01, seed=0)

    def bake(seed, samples=32):
        return corners_to_vertices(sc, corner_radiance(sc, sol, samples=samples, seed=seed,
                                                       final_gather=2, gather_samples=64))

    V = [bake(s) for s in range(4)]
    d2 = np.mean([(V[a] - V[b]) ** 2 / 2 for a, b in ((0, 1), (2, 3))], axis=0)
    noise = np.sqrt(d2.mean()) / np.mean(V)
    assert noise < 0.013, noise
    # Unbiased: the mean of the four seeds against the sky's light from 32x the samples.
    monkeypatch.setattr(R, "_SKY_FROM_GATHER", False)
    ref = np.mean([bake(s, samples=1024) for s in (10, 11)], axis=0)
    floor = slice(0, n_floor)
    for sel in (slice(None), floor):
        assert abs(np.mean([x[sel].mean() for x in V]) / ref[sel].mean() - 1) < 0.005
    # Per vertex (the box's foot, its shadowed sides): no bias above the seeds' noise
    # (measured 0.72 %, the references' own gather noise included; noise 0.98 %).
    err = np.sqrt(np.mean((np.mean(V, axis=0) - ref) ** 2)) / ref.mean()
    assert err < noise, (err, noise)


def test_bright_faces_that_carry_little_of_the_light_are_shot_with_fewer_rays():
    """The shot's share of the gather's rays follows the bright faces' share of the light
    that lands (up to bright.SHOT_FULL_SHARE): a bright panel over a dark floor carries
    nearly all of it and takes SHOT_SHARE of the gather's rays; the same panel over a floor
    whose own light is twenty times the panel's takes far fewer (the Cornell box's
    ceiling over its light, 5 % of the light: 4.4x fewer rays, 0.02 % of its error, a
    fifth of its bake's time).  Before, both took the same."""
    from radiosity_addon.core import bright

    floor = scenes.grid([-4, -4, 0], [8, 0, 0], [0, 8, 0], 8, 8)
    panel = scenes.grid([-0.2, -0.2, 1.0], [0, 0.4, 0], [0.4, 0, 0], 1, 1)       # facing down
    v, t, part = scenes.merge([floor, panel])
    T = len(t)
    sc = PatchScene(v, t, np.full((T, 3), 0.5), np.zeros((T, 3)))
    tris = np.flatnonzero(part == 0)
    sp = ShadingPoints(sc, tris)
    gather = np.full(len(sp), 20000.0)
    shot = {}
    for floor_light in (0.1, 5.0):
        refl = np.full((T, 3, 3), floor_light)
        refl[part == 1] = 100.0
        with RayCaster(sc) as caster:
            bf = bright.BrightFaces(sc, caster, sp, tris, refl, None, gather, seed=0)
            assert set(part[caster.prim_to_tri[bf.entries]]) == {1}
        shot[floor_light] = (int(bf.n.sum()), getattr(bf, "light_share", None))
    (n_dark, b_dark), (n_lit, b_lit) = shot[0.1], shot[5.0]
    full = bright.SHOT_SHARE * gather.sum()
    assert abs(n_dark / full - 1) < 0.05, shot                # (under SHOT_RAYS here)
    assert n_lit < 0.5 * n_dark, shot
    assert n_lit >= 0.9 * bright.SHOT_MIN_RAYS, shot         # the floor for what lands
    assert b_dark > 0.6 and b_lit < 0.06, shot
