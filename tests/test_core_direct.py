"""Cycles' shadow-terminator offset (core/direct.py terminator_lift, no bpy)."""
import numpy as np


def test_terminator_lift_is_cycles_smooth_surface_over_the_face():
    """direct.terminator_lift (Cycles' shadow_ray_smooth_surface_offset): nothing on a
    flat face or at a vertex; on a face whose corner normals lean outward (a convex,
    smooth, low-poly surface) the shadow rays start above the face, along the
    interpolated normal; on a concave one Cycles lifts them too, by the vertices' tangent
    planes' envelope (the parabola there lies below the face), less high.  Cycles' values
    at the centroid of this face: 0.1026 and 0.0513 (its scalar code, transcribed)."""
    from radiosity_addon.core import PatchScene
    from radiosity_addon.core.direct import terminator_lift

    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    c = V.mean(axis=0)

    def scene(lean):
        n = np.array([[*(lean * (v - c))[:2], 1.0] for v in V])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return PatchScene(V, np.array([[0, 1, 2]]), reflectance=[[0.5, 0.5, 0.5]], emission=[[0.0, 0.0, 0.0]],
                          corner_normal=n[None])

    P = np.array([c, [0.5, 0.5, 0.0], [0.25, 0.1, 0.0], *V])
    t = np.zeros(len(P), np.int64)
    flat = terminator_lift(scene(0.0), t, P)
    np.testing.assert_allclose(flat, 0.0, atol=1e-12)
    convex = terminator_lift(scene(0.5), t, P)
    np.testing.assert_allclose(convex[3:], 0.0, atol=1e-12)              # at the vertices
    h = convex[:3, 2]
    assert np.all(h > 1e-3), h
    # Along the interpolated normal (leaning outward from the centre), and below each
    # vertex's tangent plane's height over the point plus the highest other vertex there.
    assert h[0] < 0.25, h
    np.testing.assert_allclose(h[0], 0.102647, rtol=1e-4)
    concave = terminator_lift(scene(-0.5), t, P)
    assert np.all(concave[:3, 2] >= 0) and concave[0, 2] < h[0], concave[:3]
    np.testing.assert_allclose(concave[0, 2], 0.051323, rtol=1e-4)


def test_terminator_lift_with_flipped_normals_follows_cycles_other_branch():
    """Corner normals facing away from the face (flipped): Cycles' second branch, the
    envelope below the face, min(-envelope, parabola / 2) along the interpolated normal;
    checked against its scalar code transcribed."""
    from radiosity_addon.core import PatchScene
    from radiosity_addon.core.direct import terminator_lift

    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    c = V.mean(axis=0)
    N = np.array([[*(0.5 * (v - c))[:2], -1.0] for v in V])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    s = PatchScene(V, np.array([[0, 1, 2]]), reflectance=[[0.5, 0.5, 0.5]],
                   emission=[[0.0, 0.0, 0.0]], corner_normal=N[None])
    P = np.array([[0.25, 0.1, 0.0], c])
    got = terminator_lift(s, np.zeros(2, np.int64), P)
    for p, g in zip(P, got):
        # Cycles' shadow_ray_smooth_surface_offset, the flipped branch, one point.
        T = np.linalg.solve(np.column_stack([V[1] - V[0], V[2] - V[0]])[:2], (p - V[0])[:2])
        u, v = 1 - T.sum(), T[0]
        w = 1 - u - v
        n = N[0] * u + N[1] * v + N[2] * w
        a = np.dot(N[2] - N[0], V[0] - V[2])
        b = np.dot(N[2] - N[1], V[1] - V[2])
        cc = np.dot(N[1] - N[0], V[1] - V[0])
        h = a * u * (u - 1) + (a + b + cc) * u * v + b * v * (v - 1)
        hs = []
        for i in range(3):
            j, k = (i + 1) % 3, (i + 2) % 3
            hi = max(max(np.dot(V[i] - V[j], N[i]), np.dot(V[i] - V[k], N[i])), 0.0)
            hs.append(max(np.dot(p - V[i], N[i]) + hi, 0.0))
        h = min(-min(hs), h * 0.5)
        np.testing.assert_allclose(g, n * h, atol=1e-12)
