"""The coarse Cornell box of the refinement tests and benchmark, and the error metric.

    from refine_scene import coarse_cornell, sample_points, sample_colors, display_error

``coarse_cornell(bpy, n)``: a closed 2 x 2 x 2 room with n x n quads per wall (red left,
green right, white elsewhere, Diffuse BSDFs), a 0.5 x 0.5 emissive quad just under the
ceiling and two white blocks of 6 quads each.  ``sample_points`` draws fixed points on the
surfaces (from the coarse geometry, so refined meshes cover them exactly);
``sample_colors`` interpolates a mesh's corner colors there, as the viewport shows them
(barycentric in the mesh's triangles); ``display_error`` compares two such samplings
after the sRGB curve (RMS over points of the mean channel difference).
"""

from __future__ import annotations

import math

import numpy as np

from conftest import diffuse, emission, grid_mesh

WALLS = ("Floor", "Ceiling", "Left", "Right", "Back", "Front")
BLOCKS = ("ShortBlock", "TallBlock")
LIGHT_CENTER = np.array([0.0, 0.0, 1.98])
LIGHT_HALF = 0.25


def _block(bpy, name, center_xy, size, height, angle_deg, material):
    import bmesh

    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    for v in bm.verts:
        x, y, z = v.co.x * size, v.co.y * size, (v.co.z + 0.5) * height
        v.co = (center_xy[0] + c * x - s * y, center_xy[1] + s * x + c * y, z)
    me = bpy.data.meshes.new(name)
    bm.to_mesh(me)
    bm.free()
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    me.materials.append(material)
    return ob


def coarse_cornell(bpy, n=2, light_strength=12.0):
    white = diffuse(bpy, "White", (0.75, 0.75, 0.75))
    red = diffuse(bpy, "Red", (0.75, 0.05, 0.05))
    green = diffuse(bpy, "Green", (0.05, 0.75, 0.05))
    light = emission(bpy, "Light", (1.0, 1.0, 1.0), light_strength)
    h = LIGHT_HALF
    obs = {
        "Floor": grid_mesh(bpy, "Floor", (-1, -1, 0), (2, 0, 0), (0, 2, 0), n, white),
        "Ceiling": grid_mesh(bpy, "Ceiling", (-1, -1, 2), (0, 2, 0), (2, 0, 0), n, white),
        "Left": grid_mesh(bpy, "Left", (-1, -1, 0), (0, 2, 0), (0, 0, 2), n, red),
        "Right": grid_mesh(bpy, "Right", (1, -1, 0), (0, 0, 2), (0, 2, 0), n, green),
        "Back": grid_mesh(bpy, "Back", (-1, 1, 0), (2, 0, 0), (0, 0, 2), n, white),
        "Front": grid_mesh(bpy, "Front", (-1, -1, 0), (0, 0, 2), (2, 0, 0), n, white),
        "Light": grid_mesh(bpy, "Light", (-h, -h, LIGHT_CENTER[2]), (0, 2 * h, 0), (2 * h, 0, 0), 1, light),
        "ShortBlock": _block(bpy, "ShortBlock", (0.4, -0.35), 0.55, 0.55, 17.0, white),
        "TallBlock": _block(bpy, "TallBlock", (-0.4, 0.35), 0.55, 1.15, -17.0, white),
    }
    return obs


def fast_settings(bpy, rays=64, tolerance=0.02, direct_samples=64):
    st = bpy.context.scene.radiosity
    # The light hangs 2 cm under the ceiling, standing for a light set into it: its back
    # must not light the ceiling (as Two-Sided Emission, Cycles' way, would).
    st.two_sided_emission = False
    st.rays_per_patch = rays
    st.tolerance = tolerance
    st.direct_samples = direct_samples
    st.show_in_viewport = False
    return st


# ---------------------------------------------------------------- mesh sampling
def _loop_tris(me):
    me.calc_loop_triangles()
    nt = len(me.loop_triangles)
    loops = np.empty(nt * 3, np.int32)
    me.loop_triangles.foreach_get("loops", loops)
    cv = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", cv)
    return loops.reshape(nt, 3), cv


def world_corner_tris(ob):
    """(T,3,3) world triangle corners and (T,3) corner (loop) indices of a mesh object."""
    me = ob.data
    loops, cv = _loop_tris(me)
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    M = np.array(ob.matrix_world, np.float64)
    P = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    return P[cv[loops]], loops


def _hidden(obs, pts, nrm):
    """True where a point can not be seen from inside the room: its ray along the normal
    escapes the scene or first meets a back face (floor under a block, block bottoms)."""
    from radiosity_addon.core import PatchScene
    from radiosity_addon.core.raycast import RayCaster

    tris = np.concatenate([world_corner_tris(ob)[0] for ob in obs.values()])
    T = len(tris)
    ps = PatchScene(tris.reshape(-1, 3), np.arange(3 * T).reshape(T, 3), np.zeros((T, 3)),
                    np.zeros((T, 3)))
    with RayCaster(ps, threads=1) as rc:
        hit = rc.intersect(pts + 1e-5 * nrm, nrm)
    back = np.einsum("ij,ij->i", ps.normal[np.maximum(hit, 0)], nrm) > 0
    return (hit < 0) | back


def sample_points(obs, names=WALLS + BLOCKS, per_area=600.0, seed=0):
    """{name: ((N,3) world points, (N,3) unit normals)}: random points on each object's
    triangles (the coarse mesh: refined meshes cover the same surface) that can be seen
    from inside the room."""
    rng = np.random.default_rng(seed)
    out = {}
    for name in names:
        tri, _ = world_corner_tris(obs[name])
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        counts = np.maximum(1, np.round(area * per_area)).astype(int)
        owner = np.repeat(np.arange(len(tri)), counts)
        u, v = rng.random(len(owner)), rng.random(len(owner))
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        t = tri[owner]
        pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
        nrm = cr[owner] / (2 * area[owner, None])
        keep = ~_hidden(obs, pts, nrm)
        out[name] = (pts[keep], nrm[keep])
    return out


def sample_colors(ob, points, attribute="Radiosity"):
    """(N,3) the mesh's corner colors interpolated (barycentric) at ``points`` = (P, N)
    on it, as the viewport shows them.  Each point is found by a ray along -N (Embree)."""
    from radiosity_addon.core import PatchScene
    from radiosity_addon.core.raycast import RayCaster

    pts, nrm = points
    tri, loops = world_corner_tris(ob)
    attr = ob.data.color_attributes[attribute]
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", buf)
    col = buf.reshape(-1, 4)[:, :3].astype(np.float64)
    if attr.domain == "POINT":
        _, cv = _loop_tris(ob.data)
        col = col[cv]
    ccol = col[loops]                                     # (T,3,3)
    T = len(tri)
    ps = PatchScene(tri.reshape(-1, 3), np.arange(3 * T).reshape(T, 3), np.zeros((T, 3)),
                    np.zeros((T, 3)))
    with RayCaster(ps, threads=1) as rc:
        k = rc.intersect(pts + 1e-4 * nrm, -nrm)
    if np.any(k < 0):
        raise AssertionError(f"{ob.name}: {int(np.sum(k < 0))} sample points off the mesh")
    a, e1, e2 = tri[k, 0], tri[k, 1] - tri[k, 0], tri[k, 2] - tri[k, 0]
    n = np.cross(e1, e2)
    nn = np.einsum("ij,ij->i", n, n)
    d = pts - a
    w1 = np.einsum("ij,ij->i", np.cross(d, e2), n) / nn
    w2 = np.einsum("ij,ij->i", np.cross(e1, d), n) / nn
    W = np.clip(np.stack([1 - w1 - w2, w1, w2], 1), 0.0, 1.0)
    W /= W.sum(axis=1, keepdims=True)
    return np.einsum("pc,pcj->pj", W, ccol[k])


def srgb(x):
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def display_error(values, reference):
    """RMS over all points of the mean |sRGB difference| over RGB (0..1 display units)."""
    a = np.concatenate([values[k] for k in sorted(reference)])
    b = np.concatenate([reference[k] for k in sorted(reference)])
    return float(np.sqrt(np.mean(np.abs(srgb(a) - srgb(b)).mean(axis=1) ** 2)))


def sample_scene(bpy, points, suffix=""):
    """{name: (N,3)} colors of the objects (``name + suffix``) at the sample points."""
    return {k: sample_colors(bpy.data.objects[k + suffix], p) for k, p in points.items()}


def subdivide_uniform(obs, max_edge):
    """Split the objects' meshes (in place, no bake) until no edge is longer than max_edge."""
    from radiosity_addon.blender import refine as _refine

    for ob in obs:
        while True:
            t = _refine.topology(ob.data)
            ids = np.flatnonzero(_refine.edge_lengths(t, _refine.world_positions(ob)) > max_edge)
            if not len(ids):
                break
            _refine.apply_split(ob.data, ids, len(ids) + _refine._centers(t, ids))


def reference_at_points(bpy, points, *, n=2, max_edge=0.0625, rays=256, samples=256, seed=11):
    """{name: (N,3)} radiance at the sample points themselves, by our own solver: direct
    light evaluated at each point (``samples`` shadow rays per source) plus the indirect
    irradiance of a converged solve on a fine uniform mesh (edges <= ``max_edge``),
    interpolated there; L = Le + rho / pi * (E_direct + E_indirect).  Shadows are exact at
    the points, so the reference does not favor meshes whose vertices it shares."""
    from radiosity_addon.blender import pipeline
    from radiosity_addon.core import corner_values
    from radiosity_addon.core.direct import direct_irradiance, light_sources
    from radiosity_addon.core.raycast import RayCaster

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    obs = coarse_cornell(bpy, n)
    st = fast_settings(bpy, rays=rays, tolerance=0.002)
    subdivide_uniform(list(obs.values()), max_edge)
    job = pipeline.BakeJob(bpy.context.scene, bpy.context.view_layer,
                           pipeline.BakeSettings.from_scene(bpy.context.scene, seed=seed)).prepare()
    sol = job.solve()
    ps = job.patch_scene
    ind = corner_values(ps, sol.irradiance_indirect, float(np.degrees(st.smoothing_angle)))
    names = sorted(points)
    P = np.concatenate([points[k][0] for k in names])
    N = np.concatenate([points[k][1] for k in names])
    with RayCaster(ps) as rc:
        tri = rc.intersect(P + 1e-4 * N, -N)
        assert np.all(tri >= 0)
        E = direct_irradiance(ps, rc, P + 1e-6 * N, N, light_sources(ps), samples=samples, seed=seed)
    v = ps.tri_vertices[tri]
    e1, e2, d = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], P - v[:, 0]
    nn_ = np.cross(e1, e2)
    q = np.einsum("ij,ij->i", nn_, nn_)
    w1 = np.einsum("ij,ij->i", np.cross(d, e2), nn_) / q
    w2 = np.einsum("ij,ij->i", np.cross(e1, d), nn_) / q
    W = np.clip(np.stack([1 - w1 - w2, w1, w2], 1), 0, 1)
    W /= W.sum(1, keepdims=True)
    E_ind = np.einsum("pc,pcj->pj", W, ind[tri])
    L = ps.emission[tri] + ps.reflectance[tri] / np.pi * (E + E_ind)
    out, k = {}, 0
    for name in names:
        m = len(points[name][0])
        out[name] = L[k:k + m]
        k += m
    return out
