"""Edge scores for mesh refinement, on a mesh's corner / edge / face arrays (no bpy).

An edge is scored in display terms (after the exposure and the sRGB curve): the step
between the baked colors at its two ends, and how far the direct light at its midpoint,
and at the center of each face beside it, departs from the linear blend of the ends (a
shadow boundary crossing a face between its vertices).  :func:`choose` picks the edges
to split within a vertex budget, best first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bins import bincount_rows
from .color import to_display

__all__ = ["Topology", "Probe", "edge_lengths", "probe_points", "edge_scores",
           "quad_edge_pairs", "quad_centers", "choose"]


@dataclass
class Topology:
    """Corner/edge/face arrays of a mesh (read by ``blender/refine.topology``)."""
    corner_vert: np.ndarray    # (L,) vertex of each corner
    corner_edge: np.ndarray    # (L,) edge from this corner to the next one of its face
    next_corner: np.ndarray    # (L,) next corner of the same face
    corner_face: np.ndarray    # (L,) face of each corner
    face_size: np.ndarray      # (F,)
    edge_verts: np.ndarray     # (E, 2)


def edge_lengths(topo, pos):
    ev = topo.edge_verts
    return np.linalg.norm(pos[ev[:, 0]] - pos[ev[:, 1]], axis=1)


@dataclass
class Probe:
    """Direct irradiance at each corner, each side's midpoint and each face's center."""
    corner: np.ndarray         # (L, 3)
    side: np.ndarray           # (L, 3): side from corner l to next_corner[l]
    face: np.ndarray           # (F, 3)


def probe_points(topo, pos, face_normal):
    """Points (nudged a hair into their face, as the corner bake does) and normals."""
    cnt = np.maximum(topo.face_size, 1)[:, None]
    centroid = bincount_rows(topo.corner_face, pos[topo.corner_vert], len(topo.face_size)) / cnt
    cen_l = centroid[topo.corner_face]
    a = pos[topo.corner_vert]
    m = 0.5 * (a + pos[topo.corner_vert[topo.next_corner]])
    a = a + 1e-3 * (cen_l - a)
    m = m + 1e-3 * (cen_l - m)
    pts = np.concatenate([a, m, centroid])
    nrm = np.concatenate([face_normal[topo.corner_face], face_normal[topo.corner_face], face_normal])
    return pts, nrm


def edge_scores(topo, colors, probe=None, face_rho=None, scale=1.0):
    """(step, deviation), each (E,): the largest display-space step between the baked
    colors at an edge's ends, and the largest departure of the direct light at its
    midpoint or the centers of the faces beside it from the linear blend of the corners."""
    disp = to_display(colors)
    nxt = topo.next_corner
    step = np.zeros(len(topo.edge_verts))
    np.maximum.at(step, topo.corner_edge, np.abs(disp - disp[nxt]).max(axis=1))
    score = np.zeros(len(topo.edge_verts))
    if probe is None:
        return step, score
    k = face_rho / np.pi * scale                                   # (F, 3)
    avg = 0.5 * (colors + colors[nxt])
    act = np.maximum(avg + k[topo.corner_face] * (probe.side - 0.5 * (probe.corner + probe.corner[nxt])), 0.0)
    np.maximum.at(score, topo.corner_edge, np.abs(to_display(act) - to_display(avg)).max(axis=1))
    F = len(topo.face_size)
    cnt = np.maximum(topo.face_size, 1)[:, None]

    def face_mean(x):
        return bincount_rows(topo.corner_face, x, F) / cnt
    cmean = face_mean(colors)
    dface = probe.face - face_mean(probe.corner)
    actf = np.maximum(cmean + k * dface, 0.0)
    fscore = np.abs(to_display(actf) - to_display(cmean)).max(axis=1)
    np.maximum.at(score, topo.corner_edge, fscore[topo.corner_face])
    return step, score


def quad_edge_pairs(topo):
    """(edge, quad face) pairs: a quad whose four edges are all split gains a center vertex."""
    is_quad = topo.face_size[topo.corner_face] == 4
    return topo.corner_edge[is_quad], topo.corner_face[is_quad]


def quad_centers(topo, ids):
    """Quads all of whose edges are in ``ids`` (each gains a center vertex)."""
    qe, qf = quad_edge_pairs(topo)
    if len(qe) == 0:
        return 0
    sel = np.isin(qe, ids)
    per = np.bincount(qf[sel], minlength=len(topo.face_size))
    return int(np.count_nonzero(per == 4))


def choose(cands, allowance):
    """Pick candidate edges, best first, adding at most ``allowance`` vertices (None: all).

    ``cands``: list of (scores (K,), edge ids (K,), (quad pair edges, quad pair faces)) per
    mesh.  Splitting an edge adds one vertex, and a quad whose four edges are all split
    gets one more at its center.  Returns (list of chosen edge-id arrays, vertices added).
    """
    chosen = [[] for _ in cands]
    if not cands:
        return [np.zeros(0, np.int64)], 0
    scores = np.concatenate([c[0] for c in cands])
    mesh_of = np.concatenate([np.full(len(c[0]), i) for i, c in enumerate(cands)])
    edges = np.concatenate([np.asarray(c[1], np.int64) for c in cands])
    order = np.argsort(-scores, kind="stable")
    quads_of = []
    for c in cands:
        qe, qf = c[2]
        d = {}
        for e, f in zip(qe.tolist(), qf.tolist()):
            d.setdefault(e, []).append(f)
        quads_of.append(d)
    counts = [dict() for _ in cands]
    used = 0
    for j in order.tolist():
        i, e = int(mesh_of[j]), int(edges[j])
        qs = quads_of[i].get(e, ())
        cnt = counts[i]
        cost = 1 + sum(1 for q in qs if cnt.get(q, 0) == 3)
        if allowance is not None and used + cost > allowance:
            continue
        for q in qs:
            cnt[q] = cnt.get(q, 0) + 1
        chosen[i].append(e)
        used += cost
        if allowance is not None and used >= allowance:
            break
    return [np.asarray(sorted(c), np.int64) for c in chosen], used
