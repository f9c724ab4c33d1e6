"""Mesh refinement for bakes: split edges where the baked light changes (or uniformly).

Vertex colors hold light only where there are vertices: a wall of one quad bakes to four
values and shows no shadow.  Refinement adds vertices where they are seen:

    bake (the ordinary pipeline)
    repeat, at most ``refine_passes`` times:
        score every edge in display terms (after the exposure and the sRGB curve):
          - the step between the baked colors at its two ends, and
          - how far the direct light at its midpoint, and at the center of each face
            beside it, departs from the linear blend of the ends (a shadow boundary
            crossing a face between its vertices)
        candidates: score > threshold, and long enough that both halves keep the
            minimum edge length
        stop when there are none, or when the vertex budget is spent
        split the best-scoring candidates this pass may afford (largest first);
        faces left with a vertex in the middle of a side are triangulated (no
        T-junctions, no degenerate faces); UVs, attributes, materials, seams and
        sharp flags are carried over by BMesh
        bake again

``refine_method`` UNIFORM splits the longest edges until none is longer than
``refine_max_edge`` and bakes once; with ADAPTIVE a ``refine_max_edge`` > 0 is a uniform
pre-subdivision before the adaptive passes.

Output (``refine``): COPY bakes refined copies of the objects (named ``<name>.refined``)
and hides the originals, which are never modified (like Blender 2.49's "Add new
Meshes"; baking again replaces the copies); IN_PLACE refines the objects' own meshes
(like "Replace Meshes"; the operator's undo step restores them).

Vertex budget: ``refine_max_vertices`` is the number of vertices refinement may *add*,
over all refined meshes together (0: no limit).  It is never exceeded.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import bmesh
import bpy
import numpy as np

from ..core import seeds
from ..core.edges import (Probe as _Probe, Topology, choose, edge_lengths, edge_scores,
                          probe_points, quad_centers as _centers, quad_edge_pairs)
from . import export as _export
from . import pipeline as _pipeline
from . import writeback as _writeback

COPY_SUFFIX = ".refined"
SOURCE_PROP = "radiosity_refined_from"     # on a refined copy: the original's name
_STRAIGHT = math.pi - 1e-4                 # a corner this flat is a vertex inside a side
_UNIFORM_MAX_ROUNDS = 40

BakeError = _pipeline.BakeError




# ---------------------------------------------------------------- mesh arrays
def _int_attr(me, name, fallback_coll, fallback_prop, n):
    out = np.empty(n, np.int32)
    attr = me.attributes.get(name)
    if attr is not None:
        attr.data.foreach_get("value", out)
    else:  # pragma: no cover - older Blender
        fallback_coll.foreach_get(fallback_prop, out)
    return out


def topology(me):
    nl, nf, ne = len(me.loops), len(me.polygons), len(me.edges)
    cv = _int_attr(me, ".corner_vert", me.loops, "vertex_index", nl)
    ce = _int_attr(me, ".corner_edge", me.loops, "edge_index", nl)
    start = np.empty(nf, np.int32)
    size = np.empty(nf, np.int32)
    me.polygons.foreach_get("loop_start", start)
    me.polygons.foreach_get("loop_total", size)
    face = np.repeat(np.arange(nf), size)
    nxt = np.arange(1, nl + 1)
    last = start + size - 1
    nxt[last] = start
    ev = np.empty(ne * 2, np.int32)
    me.edges.foreach_get("vertices", ev)
    return Topology(cv, ce, nxt, face, size, ev.reshape(ne, 2))


def positions(me):
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.attributes["position"].data.foreach_get("vector", co)
    return co.reshape(-1, 3).astype(np.float64)


def world_positions(ob):
    M = np.array(ob.matrix_world, np.float64)
    return positions(ob.data) @ M[:3, :3].T + M[:3, 3]


def corner_colors(me, name, topo):
    """(L, 3) linear colors of the color attribute ``name`` per corner (None if absent)."""
    attr = me.color_attributes.get(name)
    if attr is None:
        return None
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get("color", buf)
    col = buf.reshape(-1, 4)[:, :3].astype(np.float64)
    return col[topo.corner_vert] if attr.domain == "POINT" else col


# ---------------------------------------------------------------- splitting
# (Scores, candidates and the budgeted choice: core/edges.py.)
def split_edges(me, edge_ids, grid_fill=True):
    """Split the mesh's edges ``edge_ids`` at their midpoints, conformingly.

    BMesh ``subdivide_edges`` (one cut) interpolates UVs and every other attribute and
    copies face/edge data (materials, smooth, seams, sharp); its quad patterns fill faces
    with two or more split sides; faces that keep a split vertex in the middle of a side
    (a T-junction seen from the neighbor) are triangulated (beauty), so no degenerate
    triangle appears.  Returns (bmesh, vertices added); the caller writes or frees it.
    """
    bm = bmesh.new()
    bm.from_mesh(me)
    n0 = len(bm.verts)
    if len(edge_ids) == 0:
        return bm, 0
    bm.edges.ensure_lookup_table()
    edges = [bm.edges[i] for i in edge_ids]
    res = bmesh.ops.subdivide_edges(bm, edges=edges, cuts=1, use_grid_fill=grid_fill,
                                    quad_corner_type="FAN", use_single_edge=False)
    new_verts = {v for v in res["geom_inner"] + res["geom_split"] if isinstance(v, bmesh.types.BMVert)}
    faces = {lp.face for v in new_verts for lp in v.link_loops if lp.calc_angle() > _STRAIGHT}
    inner = [e for e in res["geom_inner"] if isinstance(e, bmesh.types.BMEdge)]
    if faces:
        tri = bmesh.ops.triangulate(bm, faces=list(faces), quad_method="BEAUTY", ngon_method="BEAUTY")
        inner += list(tri["edges"])
    _beautify(bm, inner)
    return bm, len(bm.verts) - n0


def _beautify(bm, edges):
    """Flip new inner edges between two coplanar triangles where that widens the angles
    (the vertices, their attributes and the surface stay as they are)."""
    bm.normal_update()
    ok = []
    for e in set(edges):
        if not e.is_valid or len(e.link_faces) != 2 or e.seam or not e.smooth:
            continue
        f1, f2 = e.link_faces
        if len(f1.verts) != 3 or len(f2.verts) != 3 or f1.material_index != f2.material_index:
            continue
        if f1.normal.dot(f2.normal) < 1.0 - 1e-9:
            continue
        ok.append(e)
    if ok:
        faces = list({f for e in ok for f in e.link_faces})
        bmesh.ops.beautify_fill(bm, faces=faces, edges=ok, use_restrict_tag=False, method="ANGLE")


def apply_split(me, edge_ids, predicted):
    """Split and write the mesh; never adds more than ``predicted`` vertices."""
    bm, added = split_edges(me, edge_ids, grid_fill=True)
    if added > predicted:          # unexpected pattern: fall back to fills without centers
        bm.free()
        bm, added = split_edges(me, edge_ids, grid_fill=False)
        if added > predicted:
            bm.free()
            return 0
    bm.to_mesh(me)
    bm.free()
    me.update()
    return added


# ---------------------------------------------------------------- targets
def _editable(ob):
    return ob.library is None and ob.data is not None and ob.data.library is None


def _targets(view_layer, st):
    """Original mesh objects the bake would write (plus, for COPY with Apply Topology
    Modifiers, those skipped only because of their modifiers)."""
    dg = _pipeline._depsgraph(view_layer)
    try:
        _ps, emap = _export.export_scene(dg, view_layer=view_layer, selected_only=st.selected_only,
                                         attribute_name=st.attribute_name)
    except ValueError as exc:
        raise BakeError(str(exc)) from None
    out = []
    for o in emap.objects:
        if o.instance:
            continue
        ob = _writeback.local_object(o.name)
        if ob is None or ob.type != "MESH" or ob in out:
            continue
        if o.write:
            out.append(ob)
        elif (st.refine == "COPY" and st.apply_modifiers and o.mode == "INCLUDE" and _editable(ob)
              and len(ob.data.loops) != o.corners
              and (not st.selected_only or ob.select_get(view_layer=view_layer))):
            out.append(ob)
    return out


def _source_of(ob):
    """The original object of a refined copy (None for anything else)."""
    name = ob.get(SOURCE_PROP) if ob.type == "MESH" else None
    src = bpy.data.objects.get((name, None)) if isinstance(name, str) and name else None
    return src if src is not None and src is not ob and src.type == "MESH" else None


def _apply_modifiers(objects, view_layer):
    """Apply topology-changing modifiers of (copied) objects; returns their names."""
    return _pipeline.apply_topology_modifiers(objects, _pipeline._depsgraph(view_layer))


def _remove_object(ob):
    """Remove ``ob``, and its mesh if nothing else uses it."""
    me = ob.data
    bpy.data.objects.remove(ob)
    if me is not None and me.users == 0:
        bpy.data.meshes.remove(me)


# ---------------------------------------------------------------- one refinement session
class _Session:
    def __init__(self, scene, view_layer, st):
        self.scene, self.view_layer, self.st = scene, view_layer, st
        self.work = []            # objects baked and refined (copies, or the originals)
        self.created = []         # copies made (COPY)
        self.hidden = []          # (object, hidden before, hide_render before)
        self.stale = []           # copies of an earlier COPY bake, replaced by this one
        self.backups = {}         # IN_PLACE: mesh name -> backup mesh
        self.warnings = []

    # -- setup / teardown --------------------------------------------------
    def begin(self, targets):
        vl = self.view_layer
        if self.st.refine == "IN_PLACE":
            self.work = list(targets)
            self._back_up_meshes(targets)
            return
        sources, copies = self._sources(targets)
        self.stale = [cp for src in sources for cp in copies.get(src, [])]
        mesh_copy = {}
        active = vl.objects.active
        for src in sources:
            self._make_copy(src, mesh_copy, active)
        for ob in sources + self.stale:
            self.hidden.append((ob, ob.hide_get(view_layer=vl), ob.hide_render))
            ob.hide_set(True, view_layer=vl)
            ob.hide_render = True
        self.work = list(self.created)
        if self.st.apply_modifiers:
            applied = _apply_modifiers(self.work, vl)
            if applied:
                self.warnings.append("applied topology-changing modifiers on the refined copies: "
                                     + ", ".join(applied))

    def _back_up_meshes(self, targets):
        """IN_PLACE: a backup copy of each target's mesh (for abort)."""
        for ob in targets:
            me = ob.data
            if me.name not in self.backups:
                bk = me.copy()
                bk.name = me.name + ".radiosity_backup"
                self.backups[me.name] = bk

    def _sources(self, targets):
        """(the objects to copy, {source: its visible copies of an earlier COPY bake}).
        A visible copy of an earlier COPY bake is replaced: its original is refined afresh.
        Other users of those meshes (visible, or copied before) would be written into the
        original mesh: they get copies (sharing the copied mesh) too."""
        vl = self.view_layer
        copies = {}                                   # source object -> its visible copies
        for ob in vl.objects:
            src = _source_of(ob)
            if src is not None and ob.visible_get(view_layer=vl):
                copies.setdefault(src, []).append(ob)
        sources = []
        for ob in targets:
            src = _source_of(ob) or ob
            if src not in sources:
                sources.append(src)
        meshes = {s.data for s in sources}
        for ob in vl.objects:
            if (ob.type == "MESH" and ob.data in meshes and ob not in sources and _source_of(ob) is None
                    and (ob.visible_get(view_layer=vl) or ob in copies)):
                sources.append(ob)
        return sources, copies

    def _make_copy(self, src, mesh_copy, active):
        """The refined copy of ``src`` (sharing one copied mesh per source mesh,
        ``mesh_copy``), linked where ``src`` is, selected and active as it was."""
        vl = self.view_layer
        me = mesh_copy.get(src.data)
        if me is None:
            me = mesh_copy[src.data] = src.data.copy()
            me.name = src.data.name + COPY_SUFFIX
        cp = src.copy()
        cp.data = me
        cp.name = src.name + COPY_SUFFIX
        cp[SOURCE_PROP] = src.name
        # Renders show the copy as they showed what it replaces: the earlier copy (its
        # source was hidden from renders by that bake), else the source itself.
        prev = [s for s in self.stale if s.get(SOURCE_PROP) == src.name]
        cp.hide_render = prev[0].hide_render if prev else src.hide_render
        cols = list(src.users_collection) or [self.scene.collection]
        for col in cols:
            col.objects.link(cp)
        self.created.append(cp)
        selected = src.select_get(view_layer=vl) or any(
            s.select_get(view_layer=vl) for s in self.stale if s.get(SOURCE_PROP) == src.name)
        if selected:
            cp.select_set(True, view_layer=vl)
        if active is not None and (active == src or active.get(SOURCE_PROP) == src.name):
            vl.objects.active = cp

    def abort(self):
        """Put everything back as it was before the refinement."""
        for cp in self.created:
            _remove_object(cp)
        self.created = []
        for ob, hidden, hide_render in self.hidden:
            ob.hide_set(hidden, view_layer=self.view_layer)
            ob.hide_render = hide_render
        self.hidden = []
        for name, bk in self.backups.items():   # the untouched copies take the meshes' place
            me = bpy.data.meshes.get((name, None))
            if me is not None:
                me.user_remap(bk)
                bpy.data.meshes.remove(me)
                bk.name = name
            else:
                bpy.data.meshes.remove(bk)
        self.backups = {}

    def commit(self):
        for bk in self.backups.values():
            bpy.data.meshes.remove(bk)
        self.backups = {}
        for ob in self.stale:
            _remove_object(ob)
        self.stale = []
        for cp in self.created:    # take the plain names freed by the stale copies
            want = cp.get(SOURCE_PROP, "") + COPY_SUFFIX
            if cp.name != want and bpy.data.objects.get(want) is None:
                cp.name = want
            wantm = cp.data.name.rsplit(COPY_SUFFIX, 1)[0] + COPY_SUFFIX
            if cp.data.name != wantm and bpy.data.meshes.get(wantm) is None:
                cp.data.name = wantm

    # -- helpers -----------------------------------------------------------
    def meshes(self):
        """One work object per distinct mesh."""
        seen, out = set(), []
        for ob in self.work:
            if ob.data is not None and ob.data.name not in seen:
                seen.add(ob.data.name)
                out.append(ob)
        return out

    def vertex_count(self):
        return sum(len(ob.data.vertices) for ob in self.meshes())

    def prepare_bake(self, settings):
        """The next bake's prepared job (main thread)."""
        return _pipeline.BakeJob(self.scene, self.view_layer, settings).prepare()

    def bake_once(self, settings, progress):
        """One bake, synchronously: (job, solution, report)."""
        job = self.prepare_bake(settings)
        report = _pipeline.run(job, progress)
        return job, job.solution, report

    def split(self, per_mesh, allowance):
        """per_mesh: [(object, scores, edge ids, topology)] -> vertices added."""
        cands = [(s, e, quad_edge_pairs(t)) for _ob, s, e, t in per_mesh]
        chosen, predicted = choose(cands, allowance)
        added = 0
        for (ob, _s, _e, t), ids in zip(per_mesh, chosen):
            if len(ids) == 0:
                continue
            pred = len(ids) + _centers(t, ids)
            added += apply_split(ob.data, ids, pred)
        return added

    # -- uniform -----------------------------------------------------------
    def uniform(self, max_edge, budget_left):
        """Split the longest edges until none exceeds ``max_edge``; (added, stop reason)."""
        added = 0
        for _ in range(_UNIFORM_MAX_ROUNDS):
            per_mesh = []
            for ob in self.meshes():
                t = topology(ob.data)
                length = edge_lengths(t, world_positions(ob))
                ids = np.flatnonzero(length > max_edge * (1 + 1e-9))
                if len(ids):
                    per_mesh.append((ob, length[ids], ids, t))
            if not per_mesh:
                return added, "max_edge"
            allowance = None if budget_left is None else budget_left - added
            if allowance is not None and allowance <= 0:
                return added, "budget"
            n = self.split(per_mesh, allowance)
            if n == 0:
                return added, "budget"
            added += n
        return added, "max_edge"

    # -- adaptive ----------------------------------------------------------
    def candidates(self, job, threshold, min_edge, samples, seed, exposure):
        """[(object, scores, edge ids, topology)] over the threshold, and how many edges
        were over it but too short to split."""
        scoring = self.scoring(job, threshold, min_edge, samples, seed, exposure)
        scoring.run()
        return scoring.candidates, scoring.short

    def scoring(self, job, threshold, min_edge, samples, seed, exposure):
        """The edge scoring of the meshes as ``job`` baked them: the meshes are read here
        (main thread), :meth:`_Scoring.run` needs no bpy."""
        ps, emap = job.patch_scene, job.emap
        by_name = {o.name: o for o in emap.objects if o.write and not o.instance}
        entries = []
        for ob in self.meshes():
            o = by_name.get(ob.name)
            if o is None:
                continue
            me = ob.data
            if o.vert_stop - o.vert_start != len(me.vertices) or o.corners != len(me.loops):
                msg = f"not refined ({ob.name}: its modifiers change the vertex count)"
                if msg not in self.warnings:
                    self.warnings.append(msg)
                continue
            t = topology(me)
            colors = corner_colors(me, self.st.attribute_name, t)
            if colors is None:
                continue
            s = slice(o.tri_start, o.tri_stop)
            polys = emap.tri_polygon[s]
            nrm = np.zeros((len(t.face_size), 3))
            rho = np.zeros((len(t.face_size), 3))
            nrm[polys] = ps.normal[s]
            rd = ps.display_reflectance[s]
            rho[polys] = rd.mean(axis=1) if rd.ndim == 3 else rd
            entries.append((ob, t, ps.vertices[o.vert_start:o.vert_stop], colors, nrm, rho))
        return _Scoring(ps, entries, samples, seed, self.st.threads, threshold, min_edge, exposure)


class _Scoring:
    """One pass's edge scores, from the meshes' arrays: the direct light at probe points
    (shadow rays) and the color steps.  :meth:`run` needs no bpy (any thread); then
    ``candidates`` -- [(object, scores, edge ids, topology)] over the threshold -- and
    ``short``, the edges over it but too short to split."""

    def __init__(self, ps, entries, samples, seed, threads, threshold, min_edge, exposure):
        self.ps, self.entries, self.samples, self.seed, self.threads = ps, entries, samples, seed, threads
        self.threshold, self.min_edge, self.exposure = threshold, min_edge, exposure
        self.candidates, self.short = None, 0

    def run(self):
        probes = _probe_all(self.ps, self.entries, self.samples, self.seed, self.threads)
        out, short, threshold = [], 0, self.threshold
        for (ob, t, pos, colors, _nrm, rho), probe in zip(self.entries, probes):
            step, dev = edge_scores(t, colors, probe, rho, 2.0 ** self.exposure)
            score = np.maximum(step, dev)
            over = score > threshold if threshold > 0 else np.ones(len(score), bool)
            length = edge_lengths(t, pos)
            long_enough = length >= 2.0 * self.min_edge
            # Best first: the error times the length (the area it spoils).
            score = np.maximum(step, dev) * length
            ids = np.flatnonzero(over & long_enough)
            short += int(np.count_nonzero(over & ~long_enough))
            if len(ids):
                out.append((ob, score[ids], ids, t))
        self.candidates, self.short = out, short
        return self


def _allowance(left, passes_left):
    """Vertices one pass may add: half of what is left (all of it in the last pass).
    Big early passes measured better than an even split on the Cornell benchmark."""
    return max(1, left if passes_left <= 1 else -(-left // 2))


def _probe_all(ps, entries, samples, seed, threads=0):
    """Direct irradiance at the probe points of every entry, in one batch of shadow rays."""
    if not entries:
        return []
    try:
        from ..core.direct import direct_irradiance, light_sources
        from ..core.raycast import RayCaster
    except ImportError:  # pragma: no cover - core without the direct-light module
        return [None] * len(entries)
    sources = light_sources(ps, emitters=True)
    if not sources:
        return [None] * len(entries)
    pts, nrm, sizes = [], [], []
    for _ob, t, pos, _c, face_normal, _rho in entries:
        p, n = probe_points(t, pos, face_normal)
        pts.append(p)
        nrm.append(n)
        sizes.append((len(t.corner_vert), len(t.face_size)))
    with RayCaster(ps, threads or None) as caster:
        E = direct_irradiance(ps, caster, np.concatenate(pts), np.concatenate(nrm), sources,
                              samples=samples, seed=seed)
    out, k = [], 0
    for L, F in sizes:
        out.append(_Probe(E[k:k + L], E[k + L:k + 2 * L], E[k + 2 * L:k + 2 * L + F]))
        k += 2 * L + F
    return out


# ---------------------------------------------------------------- the loop
def _tagged(progress, k):
    """``progress`` that marks each report with the bake (pass) it belongs to: each bake
    starts its unshot energy afresh."""
    if progress is None:
        return None

    def tagged(info):
        info.refine_bake = k
        return progress(info)
    return tagged


def bake_refined(scene, view_layer, settings, progress=None):
    """Refine (COPY or IN_PLACE, adaptive or uniform) and bake; returns the last BakeReport
    with ``report.refine`` filled in.  Raises BakeError (and changes nothing) on bad input."""
    ref = Refinement(scene, view_layer, settings)
    try:
        while not ref.done:
            job, _sol, report = ref.session.bake_once(ref.pass_settings, ref.progress(progress))
            ref.after_bake(job, report)
    except BaseException:
        ref.abort()
        raise
    return ref.result()


class Refinement:
    """A Refine Mesh bake, one step at a time: the refinement loop that the synchronous
    :func:`bake_refined` and the modal operator both drive.

        ref = Refinement(scene, view_layer, settings)   # checks; copies; uniform splits
        while not ref.done:
            job = ref.next_job()                         # main thread: a prepared BakeJob
            ... job.solve(), job.shade(), job.colors()   # any thread (no bpy)
            report = job.finish(solution, colors)        # main thread: write (or restore)
            ref.after_bake(job, report)                  # main thread: score, split or stop
        report = ref.result()                            # commit (or put back) the meshes

    ``after_bake`` is ``scoring = bake_written(job, report)`` (None: done), then
    ``scoring.run()`` (shadow rays at probe points, no bpy: the operator runs it on its
    worker thread) and ``split(scoring)``.

    On an exception between the steps, :meth:`abort` puts every mesh, object and color
    back as it was.  A cancelled bake (``report.cancelled``) does that by itself.
    """

    def __init__(self, scene, view_layer, settings):
        st = self.settings = settings
        st.validate()
        self.scene, self.view_layer = scene, view_layer
        self.t0 = time.perf_counter()
        self.warnings = []
        flushed = _pipeline._leave_edit_mode(view_layer)
        if flushed:
            self.warnings.append("left Edit Mode to bake (edits kept): " + ", ".join(flushed))
        if st.refine == "IN_PLACE" and st.apply_modifiers:
            # The ordinary bake's checks first: it applies the modifiers only once nothing
            # can fail (a failed bake leaves the meshes as they were).
            job = _pipeline.BakeJob(scene, view_layer, replace(st, refine="OFF")).prepare()
            self.warnings.extend(w for w in job.warnings if w.startswith("applied topology-changing"))
        targets = _targets(view_layer, st)
        if not targets:
            # Nothing to refine: the ordinary bake's checks give the reason when there is one.
            _pipeline.BakeJob(scene, view_layer, replace(st, refine="OFF")).prepare()
            raise BakeError("no mesh object can be refined (every object is excluded, occluder-only, "
                            "unselected or linked)")
        self.session = _Session(scene, view_layer, st)
        self.budget = int(st.refine_max_vertices) or None
        self.info = {"mode": st.refine, "method": st.refine_method, "budget": self.budget or 0,
                     "threshold": float(st.refine_threshold), "min_edge": float(st.refine_min_edge),
                     "max_edge": float(st.refine_max_edge), "passes": 0, "bakes": 0, "added": 0,
                     "stop_reason": "", "objects": []}
        self.pass_settings = replace(st, refine="OFF", apply_modifiers=False)
        #: bakes at most: one, and one after each adaptive pass
        self.max_bakes = 1 if st.refine_method == "UNIFORM" else int(st.refine_passes) + 1
        self.added, self.stop, self.done, self.report, self.job = 0, "", False, None, None
        try:
            self.session.begin(targets)
            self.before = self.session.vertex_count()
            if st.refine_method == "UNIFORM" or st.refine_max_edge > 0:
                self.added, self.stop = self.session.uniform(st.refine_max_edge, self.budget)
        except BaseException:
            self.session.abort()
            raise

    @property
    def bake_number(self):
        """1-based number of the bake that runs next (or ran last, once done)."""
        return self.info["bakes"] + (0 if self.done else 1)

    def progress(self, progress):
        """``progress`` that marks each report with the bake (pass) it belongs to."""
        return _tagged(progress, self.info["bakes"] + 1)

    def next_job(self):
        """The next bake's prepared BakeJob (main thread); None once done."""
        return None if self.done else self.session.prepare_bake(self.pass_settings)

    def after_bake(self, job, report):
        """A bake has been written (``job.finish``): score its edges and split them, or stop
        (main thread).  Sets :attr:`done` when no bake follows."""
        scoring = self.bake_written(job, report)
        if scoring is not None:
            self.split(scoring.run())

    def bake_written(self, job, report):
        """First half of :meth:`after_bake` (main thread): stop, or the pass's edge
        scoring, whose ``run()`` (shadow rays, no bpy) may go to another thread before
        :meth:`split`."""
        for w in job.warnings:
            if w not in self.session.warnings:
                self.session.warnings.append(w)
        self.info["bakes"] += 1
        self.report, self.job = report, job
        stop = self._stop_before_scoring(report)
        if stop is not None:
            self.stop, self.done = stop, True
            return None
        st = self.settings
        return self.session.scoring(job, st.refine_threshold, st.refine_min_edge, int(st.direct_samples),
                                    st.seed + seeds.REFINE_PASS * (self.info["passes"] + 1), st.exposure)

    def _stop_before_scoring(self, report):
        st = self.settings
        if report.cancelled:
            self.session.abort()
            return "cancelled"
        if st.refine_method == "UNIFORM":
            return self.stop
        if self.budget is not None and self.added >= self.budget:
            return "budget"
        if self.info["passes"] >= st.refine_passes:
            return "passes"
        return None

    def split(self, scoring):
        """Second half of :meth:`after_bake` (main thread): split the best-scoring edges
        this pass may afford; :attr:`done` when there are none."""
        st, info = self.settings, self.info
        stop = None
        if not scoring.candidates:
            stop = "min_edge" if scoring.short else "converged"
        else:
            allowance = None
            if self.budget is not None:
                allowance = _allowance(self.budget - self.added, st.refine_passes - info["passes"])
            n = self.session.split(scoring.candidates, allowance)
            if n == 0:
                stop = "budget"
            else:
                self.added += n
                info["passes"] += 1
        if stop is not None:
            self.stop, self.done = stop, True

    def cancel(self):
        """Cancelled between two bakes (main thread): the last bake's colors and the meshes
        put back; :meth:`result` then reports a cancelled bake."""
        if self.job is not None:
            self.job.restore()
        self.abort()
        self.stop = "cancelled"
        if self.report is not None:
            self.report.cancelled = True

    def abort(self):
        """Put the meshes, objects and colors back as they were before the refinement."""
        self.session.abort()
        self.done = True

    def result(self):
        """The last bake's report with ``report.refine`` filled in; the refined meshes kept
        (or, cancelled, already put back)."""
        report, session, info = self.report, self.session, self.info
        cancelled = report.cancelled
        if not cancelled:
            session.commit()
        after = self.before if cancelled else session.vertex_count()
        info.update(vertices_before=self.before, vertices_after=after, added=after - self.before,
                    stop_reason=self.stop, objects=[] if cancelled else [ob.name for ob in session.work])
        report.refine = info
        report.refine_summary = summary(info)
        report.warnings = self.warnings + [w for w in session.warnings if w not in self.warnings]
        report.seconds = time.perf_counter() - self.t0
        _store(self.scene, report)
        return report


STOP_TEXT = {"converged": "no edge over the threshold", "min_edge": "minimum edge length reached",
             "budget": "vertex budget spent", "passes": "all passes done", "max_edge": "maximum edge reached",
             "cancelled": "cancelled", "": ""}


def summary(info):
    if not info:
        return ""
    if info.get("stop_reason") == "cancelled":
        return "refinement cancelled: meshes restored"
    return (f"refined {info['vertices_before']} -> {info['vertices_after']} vertices "
            f"({info['passes']} passes, {STOP_TEXT.get(info['stop_reason'], info['stop_reason'])})")


def _store(scene, report):
    st = getattr(scene, "radiosity", None)
    if st is None or not hasattr(st, "last_vertices_before"):
        return
    info = report.refine
    st.last_vertices_before = int(info.get("vertices_before", 0))
    st.last_vertices_after = int(info.get("vertices_after", 0))
    st.last_refine_status = summary(info)
    st.last_status = report.summary()
    st.last_seconds = report.seconds


# The pipeline's bake() hands a Refine Mesh bake to this module without importing it
# (imports point down only: this module drives the pipeline's stages).
_pipeline.REFINED_BAKE = bake_refined
