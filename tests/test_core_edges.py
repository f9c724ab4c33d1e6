"""Edge scores and the budgeted choice of edges to split (core/edges.py, no bpy)."""
import numpy as np

from radiosity_addon.core.color import to_display
from radiosity_addon.core.edges import (Probe, Topology, choose, edge_lengths, edge_scores,
                                        probe_points, quad_centers, quad_edge_pairs)


def topology_of(faces):
    """Topology of polygons given as vertex lists, edges numbered as first met."""
    cv, cf, nxt, ce, edges = [], [], [], [], {}
    for f, face in enumerate(faces):
        start = len(cv)
        for k, v in enumerate(face):
            w = face[(k + 1) % len(face)]
            cv.append(v)
            cf.append(f)
            nxt.append(start + (k + 1) % len(face))
            ce.append(edges.setdefault(tuple(sorted((v, w))), len(edges)))
    ev = np.array(sorted(edges, key=edges.get), np.int64)
    return Topology(np.array(cv), np.array(ce), np.array(nxt), np.array(cf),
                    np.array([len(f) for f in faces]), ev)


# Two unit quads side by side: vertices 0 1 2 along y = 0, 3 4 5 along y = 1.
POS = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
FACES = [[0, 1, 4, 3], [1, 2, 5, 4]]


def test_steps_are_display_differences_at_the_ends_of_each_edge():
    t = topology_of(FACES)
    assert len(t.edge_verts) == 7
    np.testing.assert_allclose(sorted(edge_lengths(t, POS)), [1.0] * 7)
    colors = np.full((len(t.corner_vert), 3), 0.2)
    step, dev = edge_scores(t, colors)
    assert np.all(step == 0) and np.all(dev == 0)
    colors[t.corner_vert == 2] = 0.8                  # vertex 2 brighter
    step, _ = edge_scores(t, colors)
    jump = float(to_display(0.8) - to_display(0.2))
    touching = np.any(t.edge_verts == 2, axis=1)
    np.testing.assert_allclose(step[touching], jump)
    assert np.all(step[~touching] == 0)


def test_deviation_sees_a_shadow_between_the_vertices():
    t = topology_of(FACES)
    L, F = len(t.corner_vert), len(t.face_size)
    colors = np.full((L, 3), 0.1)
    flat = Probe(np.full((L, 3), 1.0), np.full((L, 3), 1.0), np.full((F, 3), 1.0))
    rho = np.full((F, 3), 0.5)
    assert np.all(edge_scores(t, colors, flat, rho)[1] == 0)     # direct light linear: no deviation
    dark = Probe(flat.corner, flat.side, flat.face.copy())
    dark.face[1] = 0.9                                           # a soft shadow over face 1's middle
    _, dev = edge_scores(t, colors, dark, rho)
    in_face1 = np.zeros(len(t.edge_verts), bool)
    in_face1[t.corner_edge[t.corner_face == 1]] = True
    assert np.all(dev[in_face1] > 0) and np.all(dev[~in_face1] == 0)
    # The exposure scale makes the same shadow a bigger display step.
    assert np.all(edge_scores(t, colors, dark, rho, scale=4.0)[1][in_face1] > dev[in_face1])


def test_probe_points_lie_inside_their_faces():
    t = topology_of(FACES)
    nrm = np.tile([0.0, 0.0, 1.0], (len(t.face_size), 1))
    pts, n = probe_points(t, POS, nrm)
    L, F = len(t.corner_vert), len(t.face_size)
    assert pts.shape == (2 * L + F, 3) and n.shape == pts.shape
    np.testing.assert_allclose(pts[2 * L:], [[0.5, 0.5, 0], [1.5, 0.5, 0]])
    # Corners nudged a hair towards their face's center.
    assert np.all(np.abs(pts[:L] - POS[t.corner_vert]) < 1e-3)
    assert np.all((pts[:, 0] > 0) & (pts[:, 0] < 2) & (pts[:, 1] > 0) & (pts[:, 1] < 1))


def test_choose_takes_the_best_edges_within_the_budget():
    t = topology_of(FACES)
    pairs = quad_edge_pairs(t)
    scores = np.array([0.1, 0.9, 0.5, 0.7])
    ids = np.array([0, 1, 2, 3])
    chosen, used = choose([(scores, ids, pairs)], 2)
    assert used == 2 and chosen[0].tolist() == [1, 3]
    chosen, used = choose([(scores, ids, pairs)], None)
    assert chosen[0].tolist() == [0, 1, 2, 3]
    # Edges 0..3 are all of quad 0's: splitting them all adds its center too.
    assert used == 5 and quad_centers(t, chosen[0]) == 1
    # With a budget of 4, the last edge would cost 2 (itself and the quad's center): left.
    chosen, used = choose([(scores, ids, pairs)], 4)
    assert used == 3 and chosen[0].tolist() == [1, 2, 3]


def test_choose_ranks_over_meshes_and_handles_none():
    t = topology_of(FACES)
    pairs = quad_edge_pairs(t)
    a = (np.array([0.2, 0.4]), np.array([5, 6]), pairs)
    b = (np.array([0.3]), np.array([2]), pairs)
    chosen, used = choose([a, b], 2)
    assert used == 2 and chosen[0].tolist() == [6] and chosen[1].tolist() == [2]
    chosen, used = choose([], 10)
    assert used == 0 and len(chosen) == 1 and len(chosen[0]) == 0
